//! What `dexloop inspect` says of an episode's `/control/latency`: median, 95th percentile and
//! maximum of every per-tick latency figure, and how many ticks the robot held in policy mode.

use crate::control::TickLatency;
use serde::{Deserialize, Serialize};
use std::fmt;

/// One figure over the ticks that have it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Spread {
    pub count: usize,
    pub median: f64,
    pub p95: f64,
    pub max: f64,
}

impl Spread {
    fn of(mut values: Vec<f64>) -> Option<Spread> {
        values.retain(|v| v.is_finite());
        values.sort_by(f64::total_cmp);
        let last = values.len().checked_sub(1)?;
        let at = |q: f64| values[((last as f64) * q).round() as usize];
        Some(Spread { count: values.len(), median: at(0.5), p95: at(0.95), max: values[last] })
    }
}

/// The latency budget of one episode.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub(crate) struct LatencySummary {
    pub ticks: usize,
    /// Policy-mode ticks without a chunk frame.
    pub hold_ticks: usize,
    /// Figure name (the `dexloop.TickLatency` field, ms or frames) and its spread.
    pub figures: Vec<(String, Spread)>,
}

impl LatencySummary {
    pub(crate) fn of(ticks: &[TickLatency]) -> Option<LatencySummary> {
        if ticks.is_empty() {
            return None;
        }
        let column = |f: &dyn Fn(&TickLatency) -> Option<f64>| ticks.iter().filter_map(f).collect::<Vec<f64>>();
        let side = |i: usize| move |t: &TickLatency| t.glove_age_ms[i];
        let tracker = |i: usize| move |t: &TickLatency| t.tracker_age_ms[i];
        let frames = |v: Option<u32>| v.map(f64::from);
        let figures: [(&str, Vec<f64>); 12] = [
            ("glove_left_age_ms", column(&side(0))),
            ("glove_right_age_ms", column(&side(1))),
            ("tracker_left_age_ms", column(&tracker(0))),
            ("tracker_right_age_ms", column(&tracker(1))),
            ("robot_age_ms", column(&|t| t.robot_age_ms)),
            ("camera_age_ms", column(&|t| t.camera_age_ms)),
            ("turnaround_ms", column(&|t| t.policy.turnaround_ms)),
            ("server_infer_ms", column(&|t| t.policy.server_infer_ms)),
            ("server_prev_total_ms", column(&|t| t.policy.server_prev_total_ms)),
            ("frames_while_waiting", column(&|t| frames(t.policy.frames_while_waiting))),
            ("dropped_frames", column(&|t| frames(t.policy.dropped_frames))),
            ("estimated_delay_frames", column(&|t| frames(t.policy.estimated_delay_frames))),
        ];
        Some(LatencySummary {
            ticks: ticks.len(),
            hold_ticks: ticks.iter().filter(|t| t.policy.hold).count(),
            figures: figures
                .into_iter()
                .filter_map(|(name, values)| Spread::of(values).map(|s| (name.to_string(), s)))
                .collect(),
        })
    }
}

impl fmt::Display for LatencySummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "  latency over {} ticks, {} policy hold ticks (median / p95 / max):",
            self.ticks, self.hold_ticks
        )?;
        for (name, s) in &self.figures {
            writeln!(f, "    {name:<24} {:>9.2} {:>9.2} {:>9.2}  ({} ticks)", s.median, s.p95, s.max, s.count)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spreads_are_taken_over_the_ticks_that_have_the_figure() {
        let mut ticks: Vec<TickLatency> =
            (0..100).map(|i| TickLatency { robot_age_ms: Some(f64::from(i)), ..Default::default() }).collect();
        ticks[3].policy.turnaround_ms = Some(300.0);
        ticks[4].policy.hold = true;
        let s = LatencySummary::of(&ticks).unwrap_or_default();
        assert_eq!((s.ticks, s.hold_ticks), (100, 1));
        let robot = s.figures.iter().find(|(n, _)| n == "robot_age_ms").map(|(_, s)| *s);
        assert_eq!(robot, Some(Spread { count: 100, median: 50.0, p95: 94.0, max: 99.0 }));
        let turnaround = s.figures.iter().find(|(n, _)| n == "turnaround_ms").map(|(_, s)| s.count);
        assert_eq!(turnaround, Some(1));
        assert!(!s.figures.iter().any(|(n, _)| n == "camera_age_ms"), "absent figures are left out");
    }
}
