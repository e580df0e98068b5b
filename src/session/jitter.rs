//! Loop timing: how late each tick starts against its schedule, and how far each period strays from
//! the nominal one. Used by `dexloop bench jitter` on the real clock.

use super::control_loop::{TickObserver, TickReport};
use serde::Serialize;
use std::sync::{Arc, Mutex};

/// Collects tick start times.
pub struct JitterObserver {
    starts_ns: Arc<Mutex<Vec<u64>>>,
}

impl JitterObserver {
    pub fn new() -> (Self, Arc<Mutex<Vec<u64>>>) {
        let starts = Arc::new(Mutex::new(Vec::with_capacity(4096)));
        (JitterObserver { starts_ns: starts.clone() }, starts)
    }
}

impl TickObserver for JitterObserver {
    fn observe(&mut self, report: &TickReport) {
        self.starts_ns.lock().unwrap_or_else(|p| p.into_inner()).push(report.now_ns);
    }
}

/// Percentiles of loop timing, in microseconds.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct JitterReport {
    pub ticks: usize,
    pub period_us: f64,
    /// |actual period - nominal period|.
    pub period_jitter_p50_us: f64,
    pub period_jitter_p99_us: f64,
    pub period_jitter_max_us: f64,
    /// Tick start minus its scheduled time.
    pub lateness_p50_us: f64,
    pub lateness_p99_us: f64,
    pub lateness_max_us: f64,
}

/// The `q`-quantile (0..1) of sorted values.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let idx = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[idx.min(sorted.len() - 1)]
}

/// Summarise tick start times of a loop that started at `start_ns` with period `period_ns`.
pub fn jitter_report(starts_ns: &[u64], start_ns: u64, period_ns: u64) -> JitterReport {
    let mut periods: Vec<f64> =
        starts_ns.windows(2).map(|w| ((w[1] as f64 - w[0] as f64) - period_ns as f64).abs() / 1e3).collect();
    let mut late: Vec<f64> = starts_ns
        .iter()
        .enumerate()
        .map(|(k, t)| (*t as f64 - (start_ns + k as u64 * period_ns) as f64).max(0.0) / 1e3)
        .collect();
    periods.sort_by(f64::total_cmp);
    late.sort_by(f64::total_cmp);
    JitterReport {
        ticks: starts_ns.len(),
        period_us: period_ns as f64 / 1e3,
        period_jitter_p50_us: quantile(&periods, 0.5),
        period_jitter_p99_us: quantile(&periods, 0.99),
        period_jitter_max_us: periods.last().copied().unwrap_or(0.0),
        lateness_p50_us: quantile(&late, 0.5),
        lateness_p99_us: quantile(&late, 0.99),
        lateness_max_us: late.last().copied().unwrap_or(0.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perfect_ticks_have_no_jitter() {
        let starts: Vec<u64> = (0..100).map(|k| 1000 + k * 33_333_333).collect();
        let r = jitter_report(&starts, 1000, 33_333_333);
        assert_eq!(r.period_jitter_max_us, 0.0);
        assert_eq!(r.lateness_max_us, 0.0);
        let mut late = starts.clone();
        late[50] += 2_000_000;
        let r = jitter_report(&late, 1000, 33_333_333);
        assert!((r.lateness_max_us - 2000.0).abs() < 1e-6);
        assert!((r.period_jitter_max_us - 2000.0).abs() < 1e-6);
    }
}
