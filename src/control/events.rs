//! What the control core reports besides the command: mode changes, alarms and policy traffic.
//! Events are recorded with the episode and shown to the operator.

use serde::{Deserialize, Serialize};

/// The control mode. Exactly one is active per tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Keep the last executed command.
    Hold,
    /// Follow the operator's gloves and trackers.
    Teleop,
    /// Play chunks from the policy source.
    Policy,
    /// Latched emergency stop: hold until released.
    EStop,
    /// Returning to a point in the rollback window.
    Rollback,
    /// DAgger takeover: hands blend from the held command to the operator's live command.
    Blend,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Mode::Hold => "hold",
            Mode::Teleop => "teleop",
            Mode::Policy => "policy",
            Mode::EStop => "estop",
            Mode::Rollback => "rollback",
            Mode::Blend => "blend",
        }
    }

    /// The operator, not the policy, drives the robot.
    pub(crate) fn operator_in_control(self) -> bool {
        matches!(self, Mode::Teleop | Mode::Blend)
    }
}

/// What raised an alarm.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum AlarmSource {
    TrackerLeft,
    TrackerRight,
    GloveLeft,
    GloveRight,
    Robot,
    Policy,
    Safety,
    Recorder,
}

impl AlarmSource {
    pub fn name(self) -> &'static str {
        match self {
            AlarmSource::TrackerLeft => "tracker_left",
            AlarmSource::TrackerRight => "tracker_right",
            AlarmSource::GloveLeft => "glove_left",
            AlarmSource::GloveRight => "glove_right",
            AlarmSource::Robot => "robot",
            AlarmSource::Policy => "policy",
            AlarmSource::Safety => "safety",
            AlarmSource::Recorder => "recorder",
        }
    }
}

/// One thing that happened in a tick.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum EventKind {
    ModeChanged {
        from: Mode,
        to: Mode,
        reason: String,
    },
    Alarm {
        source: AlarmSource,
        message: String,
    },
    AlarmCleared {
        source: AlarmSource,
    },
    PolicyRequested {
        request_id: u64,
    },
    PolicyChunkStarted {
        request_id: u64,
        latency_ms: f64,
    },
    PolicyFault {
        request_id: u64,
        message: String,
    },
    /// An operator request the core turned down, with the reason.
    Refused {
        request: String,
        reason: String,
    },
    /// The robot starts back to the point `offset_s` before now (captured at `point_ns`).
    RollbackStarted {
        offset_s: f64,
        point_ns: u64,
        frames: usize,
    },
    /// The robot is at the rollback point and holds there.
    RollbackReached {
        point_ns: u64,
    },
    /// The operator took over; the correction starts from `rollback_point_ns` when there was a rollback.
    Takeover {
        aligned: bool,
        max_error_rad: f64,
        rollback_point_ns: Option<u64>,
    },
    /// The takeover blend reached alpha = 1.
    BlendComplete,
    /// An operator request reached the core (handled or refused, see the events after it).
    Requested {
        request: super::request::ControlRequest,
    },
}

/// An event with the tick time it happened at.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControlEvent {
    pub time_ns: u64,
    #[serde(flatten)]
    pub kind: EventKind,
}

impl ControlEvent {
    pub fn is_alarm(&self) -> bool {
        matches!(self.kind, EventKind::Alarm { .. })
    }
}
