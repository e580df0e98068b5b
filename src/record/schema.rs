//! Topic names and the JSON schemas of every message we record. Our own messages are
//! `dexloop.*`; cameras, transforms and log lines use Foxglove's well-known schemas so Foxglove
//! shows them as they are. All messages are JSON (`message_encoding = "json"`, schema encoding
//! `jsonschema`). devices/PROTOCOLS.md documents each schema field by field.

use crate::layout::{HAND_DOF, JOINT_DIM, Side};
use serde_json::{Value, json};

/// Measured robot state, one per control frame.
pub(crate) const TOPIC_MEASURED: &str = "/robot/measured";
/// Requested and executed command plus the safety report, one per control frame.
pub(crate) const TOPIC_COMMAND: &str = "/robot/command";
/// The live operator command, one per control frame.
pub(crate) const TOPIC_OPERATOR: &str = "/operator/command";
/// Control mode, intervention flag and policy frame, one per control frame.
pub(crate) const TOPIC_MODE: &str = "/control/mode";
/// The topics that carry exactly one message per recorded control frame.
pub(crate) const PER_FRAME_TOPICS: [&str; 4] = [TOPIC_MEASURED, TOPIC_COMMAND, TOPIC_OPERATOR, TOPIC_MODE];
/// Control events and operator notes as `foxglove.Log`.
pub(crate) const TOPIC_EVENTS: &str = "/events";
/// Every policy chunk the control core received.
pub(crate) const TOPIC_POLICY_CHUNK: &str = "/policy/chunk";
/// The latency budget of each control frame (input ages, chunk turnaround, holds).
pub(crate) const TOPIC_LATENCY: &str = "/control/latency";
/// World-from-tracker transforms as `foxglove.FrameTransforms`.
pub(crate) const TOPIC_TF: &str = "/tf";
/// The frame tracker poses are expressed in.
pub(crate) const WORLD_FRAME: &str = "world";

/// `/trackers/left` or `/trackers/right`.
pub(crate) fn tracker_topic(side: Side) -> String {
    format!("/trackers/{}", side.name())
}

/// `/gloves/left` or `/gloves/right`.
pub(crate) fn glove_topic(side: Side) -> String {
    format!("/gloves/{}", side.name())
}

/// `/camera/<name>`.
pub(crate) fn camera_topic(name: &str) -> String {
    format!("/camera/{name}")
}

/// Transform frame of a wrist tracker, the child of [`WORLD_FRAME`] on `/tf`.
pub(crate) fn tracker_frame(side: Side) -> String {
    format!("{}_wrist_tracker", side.name())
}

/// Transform frame of a camera, used as `frame_id` of its images.
pub(crate) fn camera_frame(name: &str) -> String {
    format!("camera_{name}")
}

/// Every schema a recording uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum SchemaKind {
    MeasuredState,
    JointCommand,
    OperatorCommand,
    ControlMode,
    TrackerPose,
    GloveSample,
    PolicyChunk,
    Log,
    CompressedImage,
    FrameTransforms,
    TickLatency,
}

impl SchemaKind {
    /// All schemas, in a fixed order.
    pub const ALL: [SchemaKind; 11] = [
        SchemaKind::MeasuredState,
        SchemaKind::JointCommand,
        SchemaKind::OperatorCommand,
        SchemaKind::ControlMode,
        SchemaKind::TrackerPose,
        SchemaKind::GloveSample,
        SchemaKind::PolicyChunk,
        SchemaKind::Log,
        SchemaKind::CompressedImage,
        SchemaKind::FrameTransforms,
        SchemaKind::TickLatency,
    ];

    /// The schema name written into the MCAP schema record.
    pub fn name(self) -> &'static str {
        match self {
            SchemaKind::MeasuredState => "dexloop.MeasuredState",
            SchemaKind::JointCommand => "dexloop.JointCommand",
            SchemaKind::OperatorCommand => "dexloop.OperatorCommand",
            SchemaKind::ControlMode => "dexloop.ControlMode",
            SchemaKind::TrackerPose => "dexloop.TrackerPose",
            SchemaKind::GloveSample => "dexloop.GloveSample",
            SchemaKind::PolicyChunk => "dexloop.PolicyChunk",
            SchemaKind::Log => "foxglove.Log",
            SchemaKind::CompressedImage => "foxglove.CompressedImage",
            SchemaKind::FrameTransforms => "foxglove.FrameTransforms",
            SchemaKind::TickLatency => "dexloop.TickLatency",
        }
    }

    /// The JSON schema document.
    pub(crate) fn json_schema(self) -> Value {
        match self {
            SchemaKind::MeasuredState => object(
                "dexloop.MeasuredState",
                "Measured robot joint state at one control frame",
                json!({
                    "tick": tick(),
                    "timestamp": time("Control frame time"),
                    "capture_timestamp": nullable(time("When the robot measured q; null if no fresh state")),
                    "q": nullable(joints("Measured joint positions (rad); null if no fresh state")),
                }),
            ),
            SchemaKind::JointCommand => object(
                "dexloop.JointCommand",
                "Command at one control frame: before and after the safety stage",
                json!({
                    "tick": tick(),
                    "timestamp": time("Control frame time"),
                    "requested": joints("Command before the safety stage (rad)"),
                    "executed": joints("Command sent to the robot (rad)"),
                    "safety": {
                        "type": "object",
                        "description": "What the safety stage did to this command",
                        "properties": {
                            "rejected_non_finite": {"type": "boolean"},
                            "clamped_joints": {"type": "integer", "minimum": 0},
                            "rate_limited_joints": {"type": "integer", "minimum": 0},
                            "tracking_limited_joints": {"type": "integer", "minimum": 0, "description": "Joints pulled back to within safety.max_tracking_error_rad of the measured state"},
                        },
                    },
                }),
            ),
            SchemaKind::OperatorCommand => object(
                "dexloop.OperatorCommand",
                "The live operator command (gloves and trackers), not the blended command",
                json!({
                    "tick": tick(),
                    "timestamp": time("Control frame time"),
                    "q": joints("Operator command (rad); blocks without live input repeat the executed command"),
                    "live": {
                        "type": "object",
                        "description": "Which blocks come from live operator input",
                        "properties": {
                            "arm_left": {"type": "boolean"},
                            "hand_left": {"type": "boolean"},
                            "arm_right": {"type": "boolean"},
                            "hand_right": {"type": "boolean"},
                        },
                    },
                }),
            ),
            SchemaKind::ControlMode => object(
                "dexloop.ControlMode",
                "Control mode and intervention flag at one control frame",
                json!({
                    "tick": tick(),
                    "timestamp": time("Control frame time"),
                    "mode": {"type": "string", "enum": ["hold", "teleop", "policy", "estop", "rollback", "blend"]},
                    "intervention": {"type": "boolean", "description": "The operator, not the policy, is in control"},
                    "policy_frame": nullable(json!({
                        "type": "object",
                        "description": "The policy chunk frame executed at this tick",
                        "properties": {
                            "request_id": {"type": "integer", "minimum": 0},
                            "frame_index": {"type": "integer", "minimum": 0},
                        },
                    })),
                    "alignment": {
                        "type": "object",
                        "description": "Operator hand command against the robot's held hand command (rad)",
                        "properties": {
                            "hands": {"type": "array", "description": "left, right: joint_error_rad[20], finger_error_rad[5], max_error_rad"},
                            "max_error_rad": {"type": "number"},
                            "threshold_rad": {"type": "number"},
                            "operator_live": {"type": "boolean"},
                            "aligned": {"type": "boolean"},
                        },
                    },
                    "blend_alpha": nullable(json!({"type": "number", "minimum": 0, "maximum": 1, "description": "Takeover blend fraction"})),
                }),
            ),
            SchemaKind::TrackerPose => object(
                "dexloop.TrackerPose",
                "A wrist tracker pose (foxglove.PoseInFrame fields plus a validity flag)",
                json!({
                    "timestamp": time("When the tracker was sampled"),
                    "frame_id": {"type": "string", "description": "Frame of the pose (world)"},
                    "pose": {
                        "type": "object",
                        "properties": {
                            "position": vector3("Position (m)"),
                            "orientation": quaternion("Orientation"),
                        },
                    },
                    "valid": {"type": "boolean", "description": "False while the tracking system has lost the tracker"},
                }),
            ),
            SchemaKind::GloveSample => object(
                "dexloop.GloveSample",
                "Raw glove readings for one hand",
                json!({
                    "timestamp": time("When the glove was sampled"),
                    "angles_rad": fixed_numbers(HAND_DOF, "Sensor angles (rad, glove scale), Wuji joint order"),
                    "confidence": fixed_numbers(HAND_DOF, "Per-sensor confidence in 0..1"),
                    "device_time_us": {"type": ["integer", "null"], "minimum": 0, "description": "The glove's own capture time (microseconds, its clock); null when it sends none"},
                }),
            ),
            SchemaKind::PolicyChunk => object(
                "dexloop.PolicyChunk",
                "An executable action chunk as the control core received it",
                json!({
                    "timestamp": time("When the chunk was received"),
                    "request_id": {"type": "integer", "minimum": 0},
                    "latency_ms": {"type": "number", "description": "Request to reply, as measured by the client"},
                    "server_infer_ms": {"type": ["number", "null"]},
                    "q0": joints("Measured state at the chunk start (rad)"),
                    "horizon": {"type": "integer", "minimum": 0},
                    "frames": {"type": "array", "items": joints("Absolute joint command (rad)")},
                    "latent": {"type": ["array", "null"], "items": {"type": "array", "items": {"type": "number"}}, "description": "Latent chunk (H x 32), if the policy acts in latent space"},
                    "rl_token": {"type": ["array", "null"], "items": {"type": "number"}},
                }),
            ),
            SchemaKind::TickLatency => object(
                "dexloop.TickLatency",
                "Where the time went at one control frame: input ages and the policy's chunk timing",
                json!({
                    "tick": tick(),
                    "timestamp": time("Control frame time"),
                    "glove_age_ms": {"type": "array", "items": {"type": ["number", "null"]}, "description": "Age of the left and right glove samples used (ms)"},
                    "tracker_age_ms": {"type": "array", "items": {"type": ["number", "null"]}, "description": "Age of the left and right tracker samples used (ms)"},
                    "robot_age_ms": {"type": ["number", "null"], "description": "Age of the robot state (ms)"},
                    "camera_age_ms": {"type": ["number", "null"], "description": "A query went out: age of the oldest camera frame it carried (ms)"},
                    "turnaround_ms": {"type": ["number", "null"], "description": "A reply arrived: request to reply (ms)"},
                    "server_infer_ms": {"type": ["number", "null"], "description": "The server's server_timing.infer_ms"},
                    "server_prev_total_ms": {"type": ["number", "null"], "description": "The server's server_timing.prev_total_ms"},
                    "frames_while_waiting": {"type": ["integer", "null"], "description": "A reply arrived: chunk frames executed while it was awaited"},
                    "dropped_frames": {"type": ["integer", "null"], "description": "A chunk was spliced in (async, rtc): its first frames already past"},
                    "estimated_delay_frames": {"type": ["integer", "null"], "description": "Async and rtc: the delay planned for (frames)"},
                    "hold": {"type": "boolean", "description": "Policy mode and no chunk frame ran: the robot held"},
                }),
            ),
            SchemaKind::Log => json!({
                "title": "foxglove.Log",
                "description": "A log message",
                "type": "object",
                "properties": {
                    "timestamp": time("Timestamp of log message"),
                    "level": {
                        "title": "foxglove.LogLevel",
                        "description": "Log level",
                        "oneOf": [
                            {"title": "UNKNOWN", "const": 0},
                            {"title": "DEBUG", "const": 1},
                            {"title": "INFO", "const": 2},
                            {"title": "WARNING", "const": 3},
                            {"title": "ERROR", "const": 4},
                            {"title": "FATAL", "const": 5},
                        ],
                    },
                    "message": {"type": "string", "description": "Log message"},
                    "name": {"type": "string", "description": "Process or node name"},
                    "file": {"type": "string", "description": "Filename"},
                    "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
                },
            }),
            SchemaKind::CompressedImage => json!({
                "title": "foxglove.CompressedImage",
                "description": "A compressed image",
                "type": "object",
                "properties": {
                    "timestamp": time("Timestamp of image"),
                    "frame_id": {"type": "string", "description": "Frame of reference for the image"},
                    "data": {"type": "string", "contentEncoding": "base64", "description": "Compressed image data"},
                    "format": {"type": "string", "description": "Image format"},
                },
            }),
            SchemaKind::FrameTransforms => json!({
                "title": "foxglove.FrameTransforms",
                "description": "An array of FrameTransform messages",
                "type": "object",
                "properties": {
                    "transforms": {
                        "type": "array",
                        "description": "Array of transforms",
                        "items": {
                            "title": "foxglove.FrameTransform",
                            "description": "A transform between two reference frames in 3D space",
                            "type": "object",
                            "properties": {
                                "timestamp": time("Timestamp of transform"),
                                "parent_frame_id": {"type": "string", "description": "Name of the parent frame"},
                                "child_frame_id": {"type": "string", "description": "Name of the child frame"},
                                "translation": vector3("Translation component of the transform"),
                                "rotation": quaternion("Rotation component of the transform"),
                            },
                        },
                    },
                },
            }),
        }
    }

    /// The schema document as bytes for the MCAP schema record.
    pub(crate) fn schema_bytes(self) -> Vec<u8> {
        // A Value built from literals always serializes.
        serde_json::to_vec(&self.json_schema()).unwrap_or_default()
    }
}

fn object(title: &str, description: &str, properties: Value) -> Value {
    json!({
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
    })
}

fn time(description: &str) -> Value {
    json!({
        "type": "object",
        "title": "time",
        "description": description,
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
    })
}

fn tick() -> Value {
    json!({"type": "integer", "minimum": 0, "description": "Control tick number, shared by all per-frame topics"})
}

fn joints(description: &str) -> Value {
    json!({
        "type": "array",
        "description": format!("{description}; {JOINT_DIM} values in layout order arm_left[7], hand_left[20], arm_right[7], hand_right[20] (names in channel metadata joint_names); null for a non-finite value"),
        "minItems": JOINT_DIM,
        "maxItems": JOINT_DIM,
        "items": {"type": ["number", "null"]},
    })
}

fn fixed_numbers(n: usize, description: &str) -> Value {
    json!({
        "type": "array",
        "description": description,
        "minItems": n,
        "maxItems": n,
        "items": {"type": ["number", "null"]},
    })
}

fn nullable(mut schema: Value) -> Value {
    if let Some(obj) = schema.as_object_mut() {
        let ty = obj.get("type").cloned().unwrap_or(Value::Null);
        let widened = match ty {
            Value::String(s) => json!([s, "null"]),
            other => other,
        };
        obj.insert("type".to_string(), widened);
    }
    schema
}

fn vector3(description: &str) -> Value {
    json!({
        "title": "foxglove.Vector3",
        "description": description,
        "type": "object",
        "properties": {
            "x": {"type": "number"},
            "y": {"type": "number"},
            "z": {"type": "number"},
        },
    })
}

fn quaternion(description: &str) -> Value {
    json!({
        "title": "foxglove.Quaternion",
        "description": description,
        "type": "object",
        "properties": {
            "x": {"type": "number"},
            "y": {"type": "number"},
            "z": {"type": "number"},
            "w": {"type": "number"},
        },
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn every_schema_is_a_titled_object() {
        for kind in SchemaKind::ALL {
            let schema = kind.json_schema();
            assert_eq!(schema["title"], kind.name(), "{kind:?}");
            assert_eq!(schema["type"], "object");
            assert!(schema["properties"].is_object());
            assert!(!kind.schema_bytes().is_empty());
        }
    }

    #[test]
    fn foxglove_field_names() {
        let img = SchemaKind::CompressedImage.json_schema();
        for field in ["timestamp", "frame_id", "data", "format"] {
            assert!(img["properties"][field].is_object(), "{field}");
        }
        assert_eq!(img["properties"]["data"]["contentEncoding"], "base64");
        let tf = SchemaKind::FrameTransforms.json_schema();
        let item = &tf["properties"]["transforms"]["items"]["properties"];
        for field in ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"] {
            assert!(item[field].is_object(), "{field}");
        }
        let log = SchemaKind::Log.json_schema();
        assert_eq!(log["properties"]["level"]["oneOf"][5]["const"], 5);
    }

    #[test]
    fn nullable_widens_the_type() {
        let s = nullable(time("x"));
        assert_eq!(s["type"], json!(["object", "null"]));
    }
}
