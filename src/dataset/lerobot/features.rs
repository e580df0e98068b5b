//! The `features` of `meta/info.json`: dtype, shape and names of every column LeRobot loads, and
//! the per-frame rows they are built from.

use crate::layout::{JOINT_DIM, joint_names};
use serde_json::{Value, json};

/// LeRobot's key of a camera's images.
pub fn image_key(camera: &str) -> String {
    format!("observation.images.{camera}")
}

/// How the camera frames are stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImageStorage {
    /// H.264 mp4 per camera (`videos/<key>/chunk-000/file-000.mp4`).
    Video,
    /// The recorded JPEGs in the data parquet (LeRobot dtype `image`), when ffmpeg is missing.
    Images,
}

/// One camera's frame size.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct CameraShape {
    pub name: String,
    pub width: u32,
    pub height: u32,
}

fn scalar(dtype: &str) -> Value {
    json!({"dtype": dtype, "shape": [1], "names": null})
}

/// The features object for the given cameras, storage and latent horizon (`--latent`).
pub(crate) fn features_json(cameras: &[CameraShape], storage: ImageStorage, fps: u32, latent: Option<usize>) -> Value {
    let joints = joint_names();
    let mut f = serde_json::Map::new();
    f.insert("observation.state".into(), json!({"dtype": "float32", "shape": [JOINT_DIM], "names": joints}));
    f.insert("action".into(), json!({"dtype": "float32", "shape": [JOINT_DIM], "names": joints}));
    for c in cameras {
        let mut feature = json!({
            "dtype": if storage == ImageStorage::Video { "video" } else { "image" },
            "shape": [c.height, c.width, 3],
            "names": ["height", "width", "channels"],
        });
        if storage == ImageStorage::Video {
            feature["info"] = json!({
                "video.height": c.height,
                "video.width": c.width,
                "video.codec": super::video::VIDEO_CODEC,
                "video.pix_fmt": super::video::PIX_FMT,
                "video.is_depth_map": false,
                "video.fps": fps,
                "video.channels": 3,
                "has_audio": false,
            });
        }
        f.insert(image_key(&c.name), feature);
    }
    if let Some(h) = latent {
        f.insert(
            LATENT_KEY.into(),
            json!({"dtype": "float32", "shape": [h * crate::layout::LATENT_DIM], "names": null}),
        );
        f.insert(LATENT_VALID_KEY.into(), scalar("bool"));
    }
    for (key, dtype) in EXTRA_COLUMNS {
        f.insert(key.into(), scalar(dtype));
    }
    for key in ["frame_index", "episode_index", "index", "task_index"] {
        f.insert(key.into(), scalar("int64"));
    }
    f.insert("timestamp".into(), scalar("float32"));
    Value::Object(f)
}

/// The latent targets of `--latent`: the H x 32 chunk starting at this frame, row-major.
pub const LATENT_KEY: &str = "action.latent";
/// False where no full chunk starts at the frame (the last H frames); the latent is zero there.
pub const LATENT_VALID_KEY: &str = "action.latent_valid";

/// dexloop's columns beyond LeRobot's, with their dtypes (documented in devices/PROTOCOLS.md).
pub const EXTRA_COLUMNS: [(&str, &str); 8] = [
    ("log_time_ns", "int64"),
    ("intervention", "bool"),
    ("supervision", "bool"),
    ("sample_weight", "float32"),
    ("control_mode", "string"),
    ("episode_kind", "string"),
    ("outcome", "string"),
    ("dagger_round", "int64"),
];
