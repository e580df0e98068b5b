//! Where the time goes at one tick: how old each input was, and what the policy's chunks cost
//! (turnaround, server time, frames run while waiting, holds; [`PolicyLatency`]). Recorded per tick
//! on `/control/latency` and summarised by `dexloop inspect`.

use super::chunks::PolicyLatency;
use crate::clock::ns_to_secs;
use crate::devices::Stamped;

/// The latency budget of one tick.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TickLatency {
    /// Age of the glove samples the tick used (ms), left and right; `None` without one.
    pub glove_age_ms: [Option<f64>; 2],
    /// Age of the tracker samples the tick used (ms), left and right.
    pub tracker_age_ms: [Option<f64>; 2],
    /// Age of the robot state (ms).
    pub robot_age_ms: Option<f64>,
    /// A query went out: age of the oldest camera frame it carried (ms).
    pub camera_age_ms: Option<f64>,
    /// The policy's part (all empty outside policy mode).
    #[serde(flatten)]
    pub policy: PolicyLatency,
}

/// Milliseconds between a sample's capture and `now_ns`.
pub(crate) fn age_ms<T>(sample: Option<&Stamped<T>>, now_ns: u64) -> Option<f64> {
    sample.map(|s| ns_to_secs(s.age_ns(now_ns)) * 1e3)
}
