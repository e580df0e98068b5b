//! What the logging thread is handed: owned snapshots, so the sender never waits on Rerun.

use crate::control::{Frame, TickLatency};
use crate::devices::{Image, TrackerPose};
use crate::layout::Side;
use crate::record::messages::LogMsg;

/// A camera frame: raw from a live camera (encoded on the logging thread) or as recorded.
#[derive(Clone, Debug)]
pub enum VizImage {
    Raw(Image),
    Jpeg(Vec<u8>),
}

/// Everything one control tick shows.
#[derive(Clone, Debug)]
pub struct TickSnapshot {
    pub frame: Frame,
    /// Events of the tick as text (mode changes, alarms, rollback, takeover, blend).
    pub logs: Vec<LogMsg>,
    /// Camera frames that are new since the previous tick, by camera name.
    pub images: Vec<(String, VizImage)>,
    /// Tracker poses that are new since the previous tick.
    pub trackers: Vec<(Side, TrackerPose)>,
    /// Where the time went (absent when replaying a recording made before it was recorded).
    pub latency: Option<TickLatency>,
}

/// RL progress: a critic value and/or a success rate at a tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RlMetrics {
    pub tick: u64,
    pub time_ns: u64,
    pub critic_value: Option<f64>,
    pub success_rate: Option<f64>,
}

/// One message to the logging thread.
#[derive(Clone, Debug)]
pub enum VizMessage {
    Tick(Box<TickSnapshot>),
    Rl(RlMetrics),
}
