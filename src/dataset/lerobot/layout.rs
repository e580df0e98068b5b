//! The two LeRobotDataset layouts dexloop writes: where each file goes, and the parts of
//! `meta/info.json` that differ between them.
//!
//! - v2.1 (`CODEBASE_VERSION = "v2.1"`, lerobot 0.3.x, the LeRobot commit openpi pins): one data
//!   parquet and one mp4 per camera for every episode, in chunks of 1000 episodes; JSON-lines
//!   episode, task and per-episode stats tables.
//! - v3.0 (lerobot 0.4.x): every episode back to back in one data parquet and one mp4 per camera;
//!   parquet episode and task tables; whole-dataset stats.

use serde_json::{Value, json};

/// Episodes per chunk folder (LeRobot's `DEFAULT_CHUNK_SIZE`).
pub(crate) const CHUNK_SIZE: usize = 1000;
/// The v3.0 export writes a single file per kind.
const V30_FILE: &str = "chunk-000/file-000";

/// The LeRobot dataset format written.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub enum Format {
    /// What stock openpi reads (the default: the paper's pipeline fine-tunes pi0.5 with openpi).
    #[default]
    #[serde(rename = "v2.1")]
    V21,
    /// What lerobot 0.4.x reads.
    #[serde(rename = "v3.0")]
    V30,
}

impl Format {
    /// `codebase_version` in info.json.
    pub fn codebase_version(self) -> &'static str {
        match self {
            Format::V21 => "v2.1",
            Format::V30 => "v3.0",
        }
    }

    /// The data parquet of episode `episode` (v3.0: the one file of every episode).
    pub(crate) fn data_file(self, episode: usize) -> String {
        match self {
            Format::V21 => format!("data/chunk-{:03}/episode_{episode:06}.parquet", episode / CHUNK_SIZE),
            Format::V30 => format!("data/{V30_FILE}.parquet"),
        }
    }

    /// The mp4 of camera feature `key` holding episode `episode`.
    pub(crate) fn video_file(self, key: &str, episode: usize) -> String {
        match self {
            Format::V21 => format!("videos/chunk-{:03}/{key}/episode_{episode:06}.mp4", episode / CHUNK_SIZE),
            Format::V30 => format!("videos/{key}/{V30_FILE}.mp4"),
        }
    }

    /// The episode table of the v3.0 layout.
    pub(crate) fn v30_episodes_file() -> String {
        format!("meta/episodes/{V30_FILE}.parquet")
    }

    /// The layout's own part of info.json, for `episodes` episodes of `cameras` video streams.
    pub(crate) fn info_fields(self, episodes: usize, videos: usize) -> Value {
        match self {
            Format::V21 => json!({
                "total_videos": episodes * videos,
                "total_chunks": episodes.div_ceil(CHUNK_SIZE),
                "chunks_size": CHUNK_SIZE,
                "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
                "video_path": if videos > 0 {
                    json!("videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4")
                } else {
                    Value::Null
                },
            }),
            Format::V30 => json!({
                "chunks_size": CHUNK_SIZE,
                "data_files_size_in_mb": 100,
                "video_files_size_in_mb": 200,
                "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
                "video_path": if videos > 0 {
                    json!("videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4")
                } else {
                    Value::Null
                },
            }),
        }
    }
}

impl std::fmt::Display for Format {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.codebase_version())
    }
}

impl std::str::FromStr for Format {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "v2.1" | "2.1" => Ok(Format::V21),
            "v3.0" | "3.0" | "v3" => Ok(Format::V30),
            _ => Err(format!("`{s}` is not a LeRobot format: use v2.1 (openpi) or v3.0 (lerobot 0.4)")),
        }
    }
}

/// The Hugging Face `datasets` schema of the data parquet (the `huggingface` key of its Arrow
/// metadata), from the LeRobot features. lerobot 0.3.x loads the files with `load_dataset("parquet")`,
/// which takes the column types from here: without it an image column reads as a plain struct.
pub(crate) fn hf_schema_metadata(features: &Value) -> std::collections::HashMap<String, String> {
    let mut hf = serde_json::Map::new();
    for (key, f) in features.as_object().into_iter().flatten() {
        let dtype = f["dtype"].as_str().unwrap_or_default();
        let len = f["shape"][0].as_u64().unwrap_or(1);
        let feature = match dtype {
            "video" => continue,
            "image" => json!({"_type": "Image"}),
            _ if len == 1 && f["shape"].as_array().is_some_and(|s| s.len() == 1) => {
                json!({"dtype": dtype, "_type": "Value"})
            }
            _ => json!({"feature": {"dtype": dtype, "_type": "Value"}, "length": len, "_type": "Sequence"}),
        };
        hf.insert(key.clone(), feature);
    }
    let meta = json!({"info": {"features": hf}});
    std::collections::HashMap::from([("huggingface".to_string(), meta.to_string())])
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn paths_follow_each_layouts_templates() {
        assert_eq!(Format::V21.data_file(1234), "data/chunk-001/episode_001234.parquet");
        assert_eq!(
            Format::V21.video_file("observation.images.head", 7),
            "videos/chunk-000/observation.images.head/episode_000007.mp4"
        );
        assert_eq!(Format::V30.data_file(1234), "data/chunk-000/file-000.parquet");
        assert_eq!(Format::V21.info_fields(1001, 3)["total_chunks"], 2);
        assert!(Format::V21.info_fields(2, 0)["video_path"].is_null());
        assert_eq!("v3.0".parse::<Format>().unwrap(), Format::V30);
        assert!("v4".parse::<Format>().unwrap_err().contains("v2.1"));
        assert_eq!(Format::default().to_string(), "v2.1");
    }

    #[test]
    fn hf_schema_types_each_feature() {
        let features = json!({
            "action": {"dtype": "float32", "shape": [54]},
            "cam": {"dtype": "image", "shape": [2, 2, 3]},
            "vid": {"dtype": "video", "shape": [2, 2, 3]},
            "index": {"dtype": "int64", "shape": [1]},
        });
        let meta: Value = serde_json::from_str(&hf_schema_metadata(&features)["huggingface"]).unwrap();
        let f = &meta["info"]["features"];
        assert_eq!(f["action"]["length"], 54);
        assert_eq!(f["cam"]["_type"], "Image");
        assert_eq!(f["index"], json!({"dtype": "int64", "_type": "Value"}));
        assert!(f.get("vid").is_none());
    }
}
