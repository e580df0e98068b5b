//! `meta/stats.json`: per-feature min, max, mean, std, count and the quantiles LeRobot normalizes
//! with (q01, q10, q50, q90, q99), each an array shaped like the feature (per channel for images).

use serde_json::{Map, Value, json};
use std::collections::BTreeMap;

/// The quantiles LeRobot v3.0 writes, by key.
const QUANTILES: [(&str, f64); 5] = [("q01", 0.01), ("q10", 0.10), ("q50", 0.50), ("q90", 0.90), ("q99", 0.99)];

/// Every value seen of one feature, per dimension (exact quantiles need them all).
#[derive(Clone, Debug, Default)]
pub(crate) struct FeatureStats {
    dims: Vec<Vec<f64>>,
    /// Image features report per channel as `[C][1][1]`.
    per_channel: bool,
}

impl FeatureStats {
    pub fn new(dims: usize) -> Self {
        FeatureStats { dims: vec![Vec::new(); dims], per_channel: false }
    }

    pub fn image(channels: usize) -> Self {
        FeatureStats { dims: vec![Vec::new(); channels], per_channel: true }
    }

    /// One sample: `values.len()` must equal the dimension count (extra values are ignored).
    pub fn push(&mut self, values: impl IntoIterator<Item = f64>) {
        for (dim, v) in self.dims.iter_mut().zip(values) {
            dim.push(v);
        }
    }

    /// Take in every sample of `other` (stats of the same feature).
    pub fn absorb(&mut self, other: FeatureStats) {
        if self.dims.iter().all(Vec::is_empty) {
            *self = other;
            return;
        }
        for (dim, more) in self.dims.iter_mut().zip(other.dims) {
            dim.extend(more);
        }
    }

    pub fn count(&self) -> usize {
        self.dims.first().map_or(0, Vec::len)
    }

    fn shaped(&self, values: Vec<f64>) -> Value {
        if self.per_channel {
            Value::from(values.into_iter().map(|v| json!([[v]])).collect::<Vec<_>>())
        } else {
            json!(values)
        }
    }

    /// The stats object LeRobot's `load_stats` reads; `None` before any sample.
    pub(crate) fn to_json(&self) -> Option<Value> {
        if self.count() == 0 {
            return None;
        }
        let mut sorted = self.dims.clone();
        for d in sorted.iter_mut() {
            d.sort_by(f64::total_cmp);
        }
        let per_dim = |f: &dyn Fn(&[f64]) -> f64| sorted.iter().map(|d| f(d)).collect::<Vec<f64>>();
        let mean = |d: &[f64]| d.iter().sum::<f64>() / d.len() as f64;
        let std = |d: &[f64]| {
            let m = mean(d);
            (d.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / d.len() as f64).sqrt()
        };
        let mut out = Map::new();
        out.insert("min".into(), self.shaped(per_dim(&|d| d[0])));
        out.insert("max".into(), self.shaped(per_dim(&|d| d[d.len() - 1])));
        out.insert("mean".into(), self.shaped(per_dim(&mean)));
        out.insert("std".into(), self.shaped(per_dim(&std)));
        out.insert("count".into(), json!([self.count()]));
        for (key, q) in QUANTILES {
            out.insert(key.into(), self.shaped(per_dim(&|d| quantile(d, q))));
        }
        Some(Value::Object(out))
    }
}

/// Linear interpolation between closest ranks (numpy's default) of a sorted, non-empty slice.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// All features' stats, by feature key.
pub(crate) fn stats_json(stats: &BTreeMap<String, FeatureStats>) -> Value {
    Value::Object(stats.iter().filter_map(|(k, s)| s.to_json().map(|v| (k.clone(), v))).collect())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn stats_match_numpy_conventions() {
        let mut s = FeatureStats::new(2);
        for i in 0..=100 {
            s.push([i as f64, -(i as f64)]);
        }
        let v = s.to_json().unwrap();
        assert_eq!(v["count"], json!([101]));
        assert_eq!(v["min"], json!([0.0, -100.0]));
        assert_eq!(v["max"], json!([100.0, 0.0]));
        assert_eq!(v["mean"], json!([50.0, -50.0]));
        assert_eq!(v["q10"], json!([10.0, -90.0]));
        // Population std of 0..=100 is sqrt(850).
        assert!((v["std"][0].as_f64().unwrap() - 850f64.sqrt()).abs() < 1e-12);
        assert_eq!(quantile(&[1.0, 2.0], 0.5), 1.5);
    }

    #[test]
    fn image_stats_are_per_channel_c11() {
        let mut s = FeatureStats::image(3);
        s.push([0.0, 0.5, 1.0]);
        let v = s.to_json().unwrap();
        assert_eq!(v["mean"], json!([[[0.0]], [[0.5]], [[1.0]]]));
        assert!(FeatureStats::new(1).to_json().is_none());
        let mut whole = FeatureStats::default();
        whole.absorb(s);
        let mut more = FeatureStats::image(3);
        more.push([1.0, 0.5, 0.0]);
        whole.absorb(more);
        let v = whole.to_json().unwrap();
        assert_eq!((v["count"].clone(), v["mean"].clone()), (json!([2]), json!([[[0.5]], [[0.5]], [[0.5]]])));
    }
}
