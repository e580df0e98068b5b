//! The JSON message bodies, one struct per schema in [`super::schema`]. They serialize what the
//! recorder writes and deserialize what the reader reads, so both sides share one definition.
//! Non-finite joint values are written as JSON `null` (JSON has no NaN) and read back as NaN.

use crate::clock::NS_PER_S;
use crate::control::{Alignment, ControlEvent, EventKind, Mode};
use crate::layout::{JOINT_DIM, JointVector};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// Foxglove's `time`: seconds and nanoseconds since the epoch of the clock that stamped it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    pub sec: u64,
    pub nsec: u32,
}

impl Time {
    pub(crate) fn from_ns(ns: u64) -> Self {
        Time { sec: ns / NS_PER_S, nsec: (ns % NS_PER_S) as u32 }
    }

    /// Nanoseconds, saturating at `u64::MAX` for out-of-range seconds.
    pub(crate) fn to_ns(self) -> u64 {
        self.sec.saturating_mul(NS_PER_S).saturating_add(u64::from(self.nsec))
    }
}

/// Serde adapter for a 54-D joint vector with `null` for non-finite values.
pub mod joints {
    use super::*;

    pub fn serialize<S: Serializer>(q: &JointVector, s: S) -> Result<S::Ok, S::Error> {
        // serde_json writes NaN and infinities as null already; say so explicitly for other formats.
        let values: Vec<Option<f64>> = q.0.iter().map(|v| v.is_finite().then_some(*v)).collect();
        values.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<JointVector, D::Error> {
        let values: Vec<Option<f64>> = Vec::deserialize(d)?;
        if values.len() != JOINT_DIM {
            return Err(serde::de::Error::custom(format!("expected {JOINT_DIM} joint values, got {}", values.len())));
        }
        let mut q = JointVector::zeros();
        for (slot, v) in q.0.iter_mut().zip(values) {
            *slot = v.unwrap_or(f64::NAN);
        }
        Ok(q)
    }
}

/// Serde adapter for an optional joint vector.
pub(crate) mod joints_opt {
    use super::*;

    pub fn serialize<S: Serializer>(q: &Option<JointVector>, s: S) -> Result<S::Ok, S::Error> {
        match q {
            Some(q) => joints::serialize(q, s),
            None => s.serialize_none(),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<JointVector>, D::Error> {
        #[derive(Deserialize)]
        struct Wrapped(#[serde(with = "joints")] JointVector);
        Ok(Option::<Wrapped>::deserialize(d)?.map(|w| w.0))
    }
}

/// Serde adapter for a list of joint vectors.
pub(crate) mod joints_list {
    use super::*;

    pub fn serialize<S: Serializer>(frames: &[JointVector], s: S) -> Result<S::Ok, S::Error> {
        #[derive(Serialize)]
        struct Wrapped<'a>(#[serde(with = "joints")] &'a JointVector);
        s.collect_seq(frames.iter().map(Wrapped))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<JointVector>, D::Error> {
        #[derive(Deserialize)]
        struct Wrapped(#[serde(with = "joints")] JointVector);
        Ok(Vec::<Wrapped>::deserialize(d)?.into_iter().map(|w| w.0).collect())
    }
}

/// `/robot/measured`: `dexloop.MeasuredState`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct MeasuredStateMsg {
    pub tick: u64,
    pub timestamp: Time,
    pub capture_timestamp: Option<Time>,
    #[serde(with = "joints_opt")]
    pub q: Option<JointVector>,
}

/// The safety report inside [`JointCommandMsg`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) struct SafetyMsg {
    pub rejected_non_finite: bool,
    pub clamped_joints: u32,
    pub rate_limited_joints: u32,
    /// Absent in recordings made before the tracking bound existed.
    #[serde(default)]
    pub tracking_limited_joints: u32,
}

/// `/robot/command`: `dexloop.JointCommand`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct JointCommandMsg {
    pub tick: u64,
    pub timestamp: Time,
    #[serde(with = "joints")]
    pub requested: JointVector,
    #[serde(with = "joints")]
    pub executed: JointVector,
    pub safety: SafetyMsg,
}

/// Which blocks of the operator command come from live input.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) struct LiveBlocksMsg {
    pub arm_left: bool,
    pub hand_left: bool,
    pub arm_right: bool,
    pub hand_right: bool,
}

impl LiveBlocksMsg {
    /// From `[bool; 4]` in [`crate::layout::Block::ALL`] order.
    pub(crate) fn from_array(live: [bool; 4]) -> Self {
        LiveBlocksMsg { arm_left: live[0], hand_left: live[1], arm_right: live[2], hand_right: live[3] }
    }

    pub(crate) fn to_array(self) -> [bool; 4] {
        [self.arm_left, self.hand_left, self.arm_right, self.hand_right]
    }
}

/// `/operator/command`: `dexloop.OperatorCommand`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct OperatorCommandMsg {
    pub tick: u64,
    pub timestamp: Time,
    #[serde(with = "joints")]
    pub q: JointVector,
    pub live: LiveBlocksMsg,
}

/// The policy chunk frame executed at a tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) struct PolicyFrameMsg {
    pub request_id: u64,
    pub frame_index: u64,
}

/// `/control/mode`: `dexloop.ControlMode`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct ControlModeMsg {
    pub tick: u64,
    pub timestamp: Time,
    pub mode: Mode,
    pub intervention: bool,
    pub policy_frame: Option<PolicyFrameMsg>,
    /// Operator hand against the robot's held hand (DAgger alignment).
    pub alignment: Alignment,
    /// Takeover blend fraction while a blend runs.
    pub blend_alpha: Option<f64>,
}

/// Foxglove `Vector3`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Vector3Msg {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// Foxglove `Quaternion`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct QuaternionMsg {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

/// Foxglove `Pose`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct PoseMsg {
    pub position: Vector3Msg,
    pub orientation: QuaternionMsg,
}

/// `/trackers/{left,right}`: `dexloop.TrackerPose`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct TrackerPoseMsg {
    pub timestamp: Time,
    pub frame_id: String,
    pub pose: PoseMsg,
    pub valid: bool,
}

/// `/gloves/{left,right}`: `dexloop.GloveSample`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct GloveSampleMsg {
    pub timestamp: Time,
    pub angles_rad: Vec<Option<f64>>,
    pub confidence: Vec<Option<f64>>,
    /// The glove's own capture time (µs, its clock); null when it sends none, absent in older files.
    #[serde(default)]
    pub device_time_us: Option<u64>,
}

/// `/policy/chunk`: `dexloop.PolicyChunk`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct PolicyChunkMsg {
    pub timestamp: Time,
    pub request_id: u64,
    pub latency_ms: Option<f64>,
    pub server_infer_ms: Option<f64>,
    /// Absent in recordings made before it was recorded.
    #[serde(default)]
    pub server_prev_total_ms: Option<f64>,
    #[serde(with = "joints")]
    pub q0: JointVector,
    pub horizon: usize,
    #[serde(with = "joints_list")]
    pub frames: Vec<JointVector>,
    pub latent: Option<Vec<Vec<f32>>>,
    pub rl_token: Option<Vec<f32>>,
}

/// `/control/latency`: `dexloop.TickLatency`, one per control frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct TickLatencyMsg {
    pub tick: u64,
    pub timestamp: Time,
    #[serde(flatten)]
    pub latency: crate::control::TickLatency,
}

/// Foxglove log levels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LogLevel {
    Unknown = 0,
    Debug = 1,
    Info = 2,
    Warning = 3,
    Error = 4,
    Fatal = 5,
}

impl LogLevel {
    /// The numeric value Foxglove's `LogLevel` enum uses.
    pub fn value(self) -> u8 {
        self as u8
    }

    pub fn from_value(v: u8) -> LogLevel {
        match v {
            1 => LogLevel::Debug,
            2 => LogLevel::Info,
            3 => LogLevel::Warning,
            4 => LogLevel::Error,
            5 => LogLevel::Fatal,
            _ => LogLevel::Unknown,
        }
    }
}

/// `/events`: `foxglove.Log`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LogMsg {
    pub timestamp: Time,
    /// [`LogLevel::value`].
    pub level: u8,
    pub message: String,
    pub name: String,
    pub file: String,
    pub line: u32,
}

impl LogMsg {
    /// A control event as a log line: the level says how much it matters, `name` says what kind of
    /// event it is (`control.<kind>`) so a log panel can filter on it.
    pub(crate) fn from_event(event: &ControlEvent) -> Self {
        let (level, kind, message) = match &event.kind {
            EventKind::ModeChanged { from, to, reason } => {
                (LogLevel::Info, "mode_changed", format!("mode {} -> {}: {reason}", from.name(), to.name()))
            }
            EventKind::Alarm { source, message } => {
                (LogLevel::Warning, "alarm", format!("alarm {}: {message}", source.name()))
            }
            EventKind::AlarmCleared { source } => {
                (LogLevel::Info, "alarm_cleared", format!("alarm {} cleared", source.name()))
            }
            EventKind::PolicyRequested { request_id } => {
                (LogLevel::Debug, "policy_requested", format!("policy chunk {request_id} requested"))
            }
            EventKind::PolicyChunkStarted { request_id, latency_ms } => (
                LogLevel::Debug,
                "policy_chunk_started",
                format!("policy chunk {request_id} started after {latency_ms:.1} ms"),
            ),
            EventKind::PolicyFault { request_id, message } => {
                (LogLevel::Error, "policy_fault", format!("policy chunk {request_id} failed: {message}"))
            }
            EventKind::Refused { request, reason } => {
                (LogLevel::Warning, "refused", format!("refused {request}: {reason}"))
            }
            EventKind::RollbackStarted { offset_s, point_ns, frames } => (
                LogLevel::Info,
                "rollback_started",
                format!("rollback {offset_s:.2} s to the point at {point_ns} ns ({frames} frames)"),
            ),
            EventKind::RollbackReached { point_ns } => {
                (LogLevel::Info, "rollback_reached", format!("rollback point {point_ns} ns reached; holding"))
            }
            EventKind::Takeover { aligned, max_error_rad, rollback_point_ns } => (
                LogLevel::Info,
                "takeover",
                format!(
                    "takeover ({}, max hand error {max_error_rad:.3} rad); correction from {}",
                    if *aligned { "aligned" } else { "NOT aligned" },
                    rollback_point_ns.map(|p| format!("rollback point {p} ns")).unwrap_or_else(|| "takeover".into())
                ),
            ),
            EventKind::BlendComplete => (LogLevel::Info, "blend_complete", "takeover blend complete".to_string()),
            EventKind::Requested { request } => (
                LogLevel::Info,
                "requested",
                // The request as JSON, so a replay can feed it back to the core.
                serde_json::to_string(request).unwrap_or_else(|_| format!("{request:?}")),
            ),
        };
        LogMsg {
            timestamp: Time::from_ns(event.time_ns),
            level: level.value(),
            message,
            name: format!("control.{kind}"),
            file: String::new(),
            line: 0,
        }
    }
}

/// Serializes bytes as a base64 string, the JSON form of a Foxglove `bytes` field.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Base64Bytes(pub Vec<u8>);

impl Serialize for Base64Bytes {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&super::base64::encode(&self.0))
    }
}

impl<'de> Deserialize<'de> for Base64Bytes {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        super::base64::decode(&text)
            .map(Base64Bytes)
            .ok_or_else(|| serde::de::Error::custom("data is not valid base64"))
    }
}

/// `/camera/<name>`: `foxglove.CompressedImage`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct CompressedImageMsg {
    pub timestamp: Time,
    pub frame_id: String,
    pub data: Base64Bytes,
    pub format: String,
}

/// One entry of `foxglove.FrameTransforms`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct FrameTransformMsg {
    pub timestamp: Time,
    pub parent_frame_id: String,
    pub child_frame_id: String,
    pub translation: Vector3Msg,
    pub rotation: QuaternionMsg,
}

/// `/tf`: `foxglove.FrameTransforms`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct FrameTransformsMsg {
    pub transforms: Vec<FrameTransformMsg>,
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn time_splits_and_joins() {
        let t = Time::from_ns(1_700_000_000_123_456_789);
        assert_eq!(t.sec, 1_700_000_000);
        assert_eq!(t.nsec, 123_456_789);
        assert_eq!(t.to_ns(), 1_700_000_000_123_456_789);
    }

    #[test]
    fn non_finite_joints_round_trip_as_null() {
        let mut q = JointVector::zeros();
        q[3] = f64::NAN;
        q[4] = 0.25;
        let msg = OperatorCommandMsg {
            tick: 7,
            timestamp: Time::from_ns(5),
            q,
            live: LiveBlocksMsg::from_array([true, false, true, false]),
        };
        let text = serde_json::to_string(&msg).unwrap();
        assert!(text.contains("null"));
        let back: OperatorCommandMsg = serde_json::from_str(&text).unwrap();
        assert!(back.q[3].is_nan());
        assert_eq!(back.q[4], 0.25);
        assert_eq!(back.live.to_array(), [true, false, true, false]);
    }

    #[test]
    fn short_joint_vector_is_refused() {
        let text = r#"{"tick":1,"timestamp":{"sec":0,"nsec":0},"q":[1.0],"live":{"arm_left":true,"hand_left":true,"arm_right":true,"hand_right":true}}"#;
        let err = serde_json::from_str::<OperatorCommandMsg>(text).unwrap_err();
        assert!(err.to_string().contains("expected 54"));
    }

    #[test]
    fn image_data_is_base64() {
        let msg = CompressedImageMsg {
            timestamp: Time::from_ns(1),
            frame_id: "camera_head".into(),
            data: Base64Bytes(vec![0xff, 0xd8, 0xff]),
            format: "jpeg".into(),
        };
        let v: serde_json::Value = serde_json::to_value(&msg).unwrap();
        assert_eq!(v["data"], "/9j/");
        let back: CompressedImageMsg = serde_json::from_value(v).unwrap();
        assert_eq!(back, msg);
    }
}
