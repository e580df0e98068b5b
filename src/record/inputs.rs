//! Reading back what the control core saw during an episode: device samples, operator requests and
//! policy chunks, so the episode can be replayed through the core.

use super::error::RecordError;
use super::messages::{GloveSampleMsg, LogMsg, PolicyChunkMsg, TrackerPoseMsg};
use super::reader::{RecordedFrame, decode_json, for_each_message, read_frames};
use super::schema::{TOPIC_EVENTS, TOPIC_POLICY_CHUNK, glove_topic, tracker_topic};
use crate::control::{ControlRequest, PolicyChunk};
use crate::devices::{GloveSample, Stamped, TrackerPose};
use crate::layout::{HAND_DOF, Side};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use std::path::Path;

/// Everything the core was given during one recorded episode.
#[derive(Clone, Debug, Default)]
pub struct RecordedInputs {
    pub frames: Vec<RecordedFrame>,
    /// Tracker and glove samples by [`Side::index`], in capture order.
    pub trackers: [Vec<Stamped<TrackerPose>>; 2],
    pub gloves: [Vec<Stamped<GloveSample>>; 2],
    /// Operator requests with the tick time they reached the core.
    pub requests: Vec<(u64, ControlRequest)>,
    /// Policy chunks with the time they were handed to the core.
    pub chunks: Vec<(u64, PolicyChunk)>,
}

fn tracker_from(msg: &TrackerPoseMsg) -> Stamped<TrackerPose> {
    let p = &msg.pose;
    let q = Quaternion::new(p.orientation.w, p.orientation.x, p.orientation.y, p.orientation.z);
    Stamped::new(
        msg.timestamp.to_ns(),
        TrackerPose {
            position_m: Vector3::new(p.position.x, p.position.y, p.position.z),
            orientation: UnitQuaternion::new_unchecked(q),
            valid: msg.valid,
        },
    )
}

fn glove_from(msg: &GloveSampleMsg) -> Stamped<GloveSample> {
    // Non-finite readings were recorded as null; they come back as NaN, as the core saw them.
    let mut s = GloveSample {
        angles_rad: [f64::NAN; HAND_DOF],
        confidence: [0.0; HAND_DOF],
        device_time_us: msg.device_time_us,
    };
    for (j, a) in msg.angles_rad.iter().take(HAND_DOF).enumerate() {
        s.angles_rad[j] = a.unwrap_or(f64::NAN);
    }
    for (j, c) in msg.confidence.iter().take(HAND_DOF).enumerate() {
        s.confidence[j] = c.unwrap_or(f64::NAN);
    }
    Stamped::new(msg.timestamp.to_ns(), s)
}

/// Read an episode file's control inputs.
pub fn read_inputs(path: &Path) -> Result<RecordedInputs, RecordError> {
    let mut inputs = RecordedInputs { frames: read_frames(path)?, ..Default::default() };
    let tracker_topics = Side::BOTH.map(tracker_topic);
    let glove_topics = Side::BOTH.map(glove_topic);
    for_each_message(path, |msg| {
        if let Some(i) = tracker_topics.iter().position(|t| t == msg.topic) {
            inputs.trackers[i].push(tracker_from(&decode_json(path, &msg)?));
        } else if let Some(i) = glove_topics.iter().position(|t| t == msg.topic) {
            inputs.gloves[i].push(glove_from(&decode_json(path, &msg)?));
        } else if msg.topic == TOPIC_POLICY_CHUNK {
            let m: PolicyChunkMsg = decode_json(path, &msg)?;
            let chunk = PolicyChunk {
                request_id: m.request_id,
                frames: m.frames,
                latent: m.latent,
                rl_token: m.rl_token.map(std::sync::Arc::new),
                server_infer_ms: m.server_infer_ms,
                server_prev_total_ms: m.server_prev_total_ms,
            };
            inputs.chunks.push((m.timestamp.to_ns(), chunk));
        } else if msg.topic == TOPIC_EVENTS {
            let m: LogMsg = decode_json(path, &msg)?;
            if m.name == "control.requested"
                && let Ok(request) = serde_json::from_str::<ControlRequest>(&m.message)
            {
                inputs.requests.push((m.timestamp.to_ns(), request));
            }
        }
        Ok(())
    })?;
    for list in inputs.trackers.iter_mut() {
        list.sort_by_key(|s| s.capture_ns);
    }
    for list in inputs.gloves.iter_mut() {
        list.sort_by_key(|s| s.capture_ns);
    }
    inputs.requests.sort_by_key(|r| r.0);
    inputs.chunks.sort_by_key(|c| c.0);
    Ok(inputs)
}
