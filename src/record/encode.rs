//! What callers hand the recorder ([`RecordMessage`]) and how each becomes one or more MCAP
//! messages. A control frame fans out into the four per-frame topics; a camera frame is JPEG
//! encoded here, on the recorder thread.

use super::jpeg::encode_jpeg;
use super::messages::*;
use super::schema::*;
use crate::control::{ControlEvent, Frame, PolicyChunk, TickLatency};
use crate::devices::{GloveSample, Image, Stamped, TrackerPose};
use crate::layout::{JointVector, Side};
use serde::Serialize;

/// Key under which refused control frames are counted (a frame feeds all of
/// [`PER_FRAME_TOPICS`], so it has no single topic).
pub const FRAMES_KEY: &str = "frames";

/// One thing to record. Times are capture times on the session clock.
// Frames are the common case; boxing them would allocate on the control thread every tick.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
pub enum RecordMessage {
    /// A control frame; becomes one message on each of [`PER_FRAME_TOPICS`].
    Frame(Frame),
    /// A raw camera frame; the recorder encodes it to JPEG.
    Camera { name: String, image: Stamped<Image> },
    /// A wrist tracker sample; also feeds `/tf` while the tracker is valid.
    Tracker { side: Side, pose: Stamped<TrackerPose> },
    /// A glove sample.
    Glove { side: Side, sample: Stamped<GloveSample> },
    /// A chunk the control core received.
    PolicyChunk { received_ns: u64, q0: JointVector, chunk: PolicyChunk, latency_ms: f64 },
    /// A control frame with its latency budget, which also goes to `/control/latency` (written
    /// with the frame, so a cut-off file never has one without the other).
    Tick { frame: Frame, latency: TickLatency },
    /// A control event.
    Event(ControlEvent),
    /// A free-text note from the session or the operator.
    Note { time_ns: u64, level: LogLevel, text: String },
}

impl RecordMessage {
    /// The topic this message is written to (or [`FRAMES_KEY`] for a frame), used to count
    /// refusals.
    pub fn topic(&self) -> String {
        match self {
            RecordMessage::Frame(_) | RecordMessage::Tick { .. } => FRAMES_KEY.to_string(),
            RecordMessage::Camera { name, .. } => camera_topic(name),
            RecordMessage::Tracker { side, .. } => tracker_topic(*side),
            RecordMessage::Glove { side, .. } => glove_topic(*side),
            RecordMessage::PolicyChunk { .. } => TOPIC_POLICY_CHUNK.to_string(),
            RecordMessage::Event(_) | RecordMessage::Note { .. } => TOPIC_EVENTS.to_string(),
        }
    }

    /// Bytes this message holds while it waits in the queue: its own size plus what it owns on
    /// the heap. Shared image buffers count in full, since the queue keeps them alive.
    pub(crate) fn queued_bytes(&self) -> usize {
        let own = std::mem::size_of::<RecordMessage>();
        own + match self {
            RecordMessage::Frame(_) | RecordMessage::Tick { .. } => 0,
            RecordMessage::Camera { name, image } => name.len() + image.value.rgb.len(),
            RecordMessage::Tracker { .. } | RecordMessage::Glove { .. } => 0,
            RecordMessage::PolicyChunk { chunk, .. } => {
                chunk.frames.len() * std::mem::size_of::<JointVector>()
                    + chunk.latent.as_ref().map_or(0, |l| l.iter().map(|r| r.len() * 4).sum())
                    + chunk.rl_token.as_ref().map_or(0, |t| t.len() * 4)
            }
            RecordMessage::Event(e) => match &e.kind {
                crate::control::EventKind::ModeChanged { reason, .. } => reason.len(),
                crate::control::EventKind::Alarm { message, .. }
                | crate::control::EventKind::PolicyFault { message, .. } => message.len(),
                crate::control::EventKind::Refused { request, reason } => request.len() + reason.len(),
                _ => 0,
            },
            RecordMessage::Note { text, .. } => text.len(),
        }
    }
}

/// One MCAP message ready to write.
#[derive(Clone, Debug)]
pub(crate) struct TopicMessage {
    pub topic: String,
    pub schema: SchemaKind,
    pub log_time_ns: u64,
    pub data: Vec<u8>,
}

/// The MCAP messages one [`RecordMessage`] turns into.
#[derive(Clone, Debug, Default)]
pub(crate) struct Encoded {
    pub messages: Vec<TopicMessage>,
    /// Set for a control frame: its tick time.
    pub frame_time_ns: Option<u64>,
}

fn json<T: Serialize>(topic: &str, value: &T) -> Result<Vec<u8>, String> {
    serde_json::to_vec(value).map_err(|e| format!("{topic}: JSON encoding failed: {e}"))
}

fn push<T: Serialize>(
    out: &mut Encoded,
    topic: String,
    schema: SchemaKind,
    log_time_ns: u64,
    value: &T,
) -> Result<(), String> {
    let data = json(&topic, value)?;
    out.messages.push(TopicMessage { topic, schema, log_time_ns, data });
    Ok(())
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// Turn one message into its MCAP messages; the error says why it could not be encoded.
pub(crate) fn encode(msg: &RecordMessage, jpeg_quality: u8) -> Result<Encoded, String> {
    let mut out = Encoded::default();
    match msg {
        RecordMessage::Frame(f) => encode_frame(f, &mut out)?,
        RecordMessage::Tick { frame, latency } => {
            encode_frame(frame, &mut out)?;
            let body = TickLatencyMsg { tick: frame.tick, timestamp: Time::from_ns(frame.time_ns), latency: *latency };
            push(&mut out, TOPIC_LATENCY.to_string(), SchemaKind::TickLatency, frame.time_ns, &body)?;
        }
        RecordMessage::Camera { name, image } => {
            let jpeg = encode_jpeg(&image.value, jpeg_quality).map_err(|e| format!("{}: {e}", camera_topic(name)))?;
            let body = CompressedImageMsg {
                timestamp: Time::from_ns(image.capture_ns),
                frame_id: camera_frame(name),
                data: Base64Bytes(jpeg),
                format: "jpeg".to_string(),
            };
            push(&mut out, camera_topic(name), SchemaKind::CompressedImage, image.capture_ns, &body)?;
        }
        RecordMessage::Tracker { side, pose } => {
            let p = &pose.value;
            let q = p.orientation.quaternion();
            let position = Vector3Msg { x: p.position_m.x, y: p.position_m.y, z: p.position_m.z };
            let orientation = QuaternionMsg { x: q.i, y: q.j, z: q.k, w: q.w };
            let body = TrackerPoseMsg {
                timestamp: Time::from_ns(pose.capture_ns),
                frame_id: WORLD_FRAME.to_string(),
                pose: PoseMsg { position, orientation },
                valid: p.valid,
            };
            push(&mut out, tracker_topic(*side), SchemaKind::TrackerPose, pose.capture_ns, &body)?;
            // A lost tracker has no meaningful pose; drawing it would show a jump.
            if p.valid {
                let tf = FrameTransformsMsg {
                    transforms: vec![FrameTransformMsg {
                        timestamp: Time::from_ns(pose.capture_ns),
                        parent_frame_id: WORLD_FRAME.to_string(),
                        child_frame_id: tracker_frame(*side),
                        translation: position,
                        rotation: orientation,
                    }],
                };
                push(&mut out, TOPIC_TF.to_string(), SchemaKind::FrameTransforms, pose.capture_ns, &tf)?;
            }
        }
        RecordMessage::Glove { side, sample } => {
            let body = GloveSampleMsg {
                timestamp: Time::from_ns(sample.capture_ns),
                angles_rad: sample.value.angles_rad.iter().map(|v| finite(*v)).collect(),
                confidence: sample.value.confidence.iter().map(|v| finite(*v)).collect(),
                device_time_us: sample.value.device_time_us,
            };
            push(&mut out, glove_topic(*side), SchemaKind::GloveSample, sample.capture_ns, &body)?;
        }
        RecordMessage::PolicyChunk { received_ns, q0, chunk, latency_ms } => {
            let body = PolicyChunkMsg {
                timestamp: Time::from_ns(*received_ns),
                request_id: chunk.request_id,
                latency_ms: finite(*latency_ms),
                server_infer_ms: chunk.server_infer_ms.and_then(finite),
                server_prev_total_ms: chunk.server_prev_total_ms.and_then(finite),
                q0: *q0,
                horizon: chunk.frames.len(),
                frames: chunk.frames.clone(),
                latent: chunk.latent.clone(),
                rl_token: chunk.rl_token.as_ref().map(|t| t.as_ref().clone()),
            };
            push(&mut out, TOPIC_POLICY_CHUNK.to_string(), SchemaKind::PolicyChunk, *received_ns, &body)?;
        }
        RecordMessage::Event(event) => {
            push(&mut out, TOPIC_EVENTS.to_string(), SchemaKind::Log, event.time_ns, &LogMsg::from_event(event))?;
        }
        RecordMessage::Note { time_ns, level, text } => {
            let body = LogMsg {
                timestamp: Time::from_ns(*time_ns),
                level: level.value(),
                message: text.clone(),
                name: "session.note".to_string(),
                file: String::new(),
                line: 0,
            };
            push(&mut out, TOPIC_EVENTS.to_string(), SchemaKind::Log, *time_ns, &body)?;
        }
    }
    Ok(out)
}

fn encode_frame(f: &Frame, out: &mut Encoded) -> Result<(), String> {
    let timestamp = Time::from_ns(f.time_ns);
    let measured = MeasuredStateMsg {
        tick: f.tick,
        timestamp,
        capture_timestamp: f.measured.as_ref().map(|m| Time::from_ns(m.capture_ns)),
        q: f.measured.as_ref().map(|m| m.value),
    };
    // The measured state is logged at its capture time, like every other sample.
    let measured_log_ns = f.measured.as_ref().map_or(f.time_ns, |m| m.capture_ns);
    push(out, TOPIC_MEASURED.to_string(), SchemaKind::MeasuredState, measured_log_ns, &measured)?;
    let command = JointCommandMsg {
        tick: f.tick,
        timestamp,
        requested: f.requested,
        executed: f.executed,
        safety: SafetyMsg {
            rejected_non_finite: f.safety.rejected_non_finite,
            clamped_joints: u32::try_from(f.safety.clamped_joints).unwrap_or(u32::MAX),
            rate_limited_joints: u32::try_from(f.safety.rate_limited_joints).unwrap_or(u32::MAX),
            tracking_limited_joints: u32::try_from(f.safety.tracking_limited_joints).unwrap_or(u32::MAX),
        },
    };
    push(out, TOPIC_COMMAND.to_string(), SchemaKind::JointCommand, f.time_ns, &command)?;
    let operator =
        OperatorCommandMsg { tick: f.tick, timestamp, q: f.operator, live: LiveBlocksMsg::from_array(f.operator_live) };
    push(out, TOPIC_OPERATOR.to_string(), SchemaKind::OperatorCommand, f.time_ns, &operator)?;
    let mode = ControlModeMsg {
        tick: f.tick,
        timestamp,
        mode: f.mode,
        intervention: f.intervention,
        policy_frame: f
            .policy_frame
            .map(|(request_id, frame)| PolicyFrameMsg { request_id, frame_index: frame as u64 }),
        alignment: f.alignment,
        blend_alpha: f.blend_alpha,
    };
    push(out, TOPIC_MODE.to_string(), SchemaKind::ControlMode, f.time_ns, &mode)?;
    out.frame_time_ns = Some(f.time_ns);
    Ok(())
}
