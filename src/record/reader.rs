//! Reading finished episode files: every message with its channel, the episode metadata, and
//! the control frames joined back together for replay and dataset export. Reading is strict:
//! a file that is truncated, corrupt or not ours gives a [`RecordError`] naming the file.

use super::RecordError;
use super::messages::{ControlModeMsg, JointCommandMsg, MeasuredStateMsg, OperatorCommandMsg};
use super::meta::{
    EPISODE_END_METADATA, EPISODE_KIND_METADATA, EPISODE_METADATA, EpisodeEnd, EpisodeKind, EpisodeMeta,
};
use super::scan::{ChannelInfo, Item, ScanMode, ScanReport, SchemaInfo, scan};
use super::schema::{TOPIC_COMMAND, TOPIC_MEASURED, TOPIC_MODE, TOPIC_OPERATOR};
use crate::control::safety::SafetyReport;
use crate::control::{Alignment, Frame, Mode};
use crate::devices::Stamped;
use crate::layout::JointVector;
use serde::de::DeserializeOwned;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// A message as handed to [`for_each_message`].
#[derive(Clone, Copy, Debug)]
pub struct MessageView<'a> {
    pub topic: &'a str,
    pub schema_name: &'a str,
    pub sequence: u32,
    pub log_time_ns: u64,
    pub publish_time_ns: u64,
    pub data: &'a [u8],
}

/// What a full read of a file found besides its messages.
#[derive(Clone, Debug, Default)]
pub struct FileContents {
    pub path: PathBuf,
    pub bytes: u64,
    /// The `library` string of the MCAP header.
    pub library: String,
    pub chunks: u64,
    /// Metadata records by name, in file order.
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// Topic and schema name per channel id.
    pub channels: BTreeMap<u16, (String, String)>,
}

impl FileContents {
    /// The `dexloop.episode` metadata, if present and well-formed, with the kind of the last
    /// `dexloop.episode_kind` record (a takeover during the episode) over its own.
    pub(crate) fn episode_meta(&self) -> Result<Option<EpisodeMeta>, RecordError> {
        let Some(mut meta) = self.named_metadata(EPISODE_METADATA, EpisodeMeta::from_map)? else { return Ok(None) };
        let changed = self.metadata.iter().rev().find(|(n, _)| n == EPISODE_KIND_METADATA);
        if let Some((_, map)) = changed {
            let name = map.get("kind").map(String::as_str).unwrap_or_default();
            meta.kind = EpisodeKind::from_name(name).ok_or_else(|| RecordError::Metadata {
                path: self.path.clone(),
                what: format!("{EPISODE_KIND_METADATA}: unknown kind {name:?}"),
            })?;
        }
        Ok(Some(meta))
    }

    /// The `dexloop.episode_end` metadata (absent if the episode did not finish cleanly).
    pub(crate) fn episode_end(&self) -> Result<Option<EpisodeEnd>, RecordError> {
        self.named_metadata(EPISODE_END_METADATA, EpisodeEnd::from_map)
    }

    fn named_metadata<T>(
        &self,
        name: &str,
        parse: impl Fn(&BTreeMap<String, String>) -> Result<T, String>,
    ) -> Result<Option<T>, RecordError> {
        match self.metadata.iter().find(|(n, _)| n == name) {
            None => Ok(None),
            Some((_, map)) => parse(map)
                .map(Some)
                .map_err(|what| RecordError::Metadata { path: self.path.clone(), what: format!("{name}: {what}") }),
        }
    }
}

pub(crate) fn read_file(path: &Path) -> Result<Vec<u8>, RecordError> {
    std::fs::read(path).map_err(|e| RecordError::io(path, "read", e))
}

/// Links schema and channel records to messages during a scan.
#[derive(Default)]
pub(crate) struct Linker {
    pub schemas: HashMap<u16, SchemaInfo>,
    pub channels: HashMap<u16, ChannelInfo>,
}

impl Linker {
    /// Topic and schema name of a channel, if both are known.
    pub fn resolve(&self, channel_id: u16) -> Option<(&str, &str)> {
        let channel = self.channels.get(&channel_id)?;
        let schema = if channel.schema_id == 0 { "" } else { self.schemas.get(&channel.schema_id)?.name.as_str() };
        Some((channel.topic.as_str(), schema))
    }
}

/// Read a finished file and call `f` for every message in file order.
pub fn for_each_message(
    path: &Path,
    mut f: impl FnMut(MessageView<'_>) -> Result<(), RecordError>,
) -> Result<FileContents, RecordError> {
    let bytes = read_file(path)?;
    let mut linker = Linker::default();
    let mut metadata = Vec::new();
    let report: ScanReport = scan(path, &bytes, ScanMode::Strict, &mut |item| {
        match item {
            Item::Schema(s) => {
                linker.schemas.insert(s.id, s);
            }
            Item::Channel(c) => {
                linker.channels.insert(c.id, c);
            }
            Item::Metadata { name, map } => metadata.push((name, map)),
            Item::Message(m) => {
                let Some((topic, schema_name)) = linker.resolve(m.channel_id) else {
                    return Err(RecordError::Inconsistent {
                        path: path.to_path_buf(),
                        what: format!(
                            "message {} uses channel {} before (or without) its channel or schema record",
                            m.sequence, m.channel_id
                        ),
                    });
                };
                f(MessageView {
                    topic,
                    schema_name,
                    sequence: m.sequence,
                    log_time_ns: m.log_time,
                    publish_time_ns: m.publish_time,
                    data: m.data,
                })?;
            }
        }
        Ok(())
    })?;
    let channels = linker
        .channels
        .keys()
        .map(|id| {
            let (topic, schema) = linker.resolve(*id).unwrap_or(("", ""));
            (*id, (topic.to_string(), schema.to_string()))
        })
        .collect();
    Ok(FileContents {
        path: path.to_path_buf(),
        bytes: bytes.len() as u64,
        library: report.library,
        chunks: report.chunks_ok,
        metadata,
        channels,
    })
}

/// Decode a JSON message body, naming the file, topic and sequence on failure.
pub(crate) fn decode_json<T: DeserializeOwned>(path: &Path, msg: &MessageView<'_>) -> Result<T, RecordError> {
    serde_json::from_slice(msg.data).map_err(|e| RecordError::BadMessage {
        path: path.to_path_buf(),
        topic: msg.topic.to_string(),
        sequence: msg.sequence,
        what: e.to_string(),
    })
}

/// One control frame read back from a recording.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordedFrame {
    pub tick: u64,
    pub time_ns: u64,
    pub mode: Mode,
    pub intervention: bool,
    pub measured: Option<Stamped<JointVector>>,
    pub requested: JointVector,
    pub executed: JointVector,
    pub operator: JointVector,
    pub operator_live: [bool; 4],
    pub safety: SafetyReport,
    pub policy_frame: Option<(u64, usize)>,
    pub alignment: Alignment,
    pub blend_alpha: Option<f64>,
}

impl RecordedFrame {
    /// The control-core frame this was recorded from (for replay comparisons).
    pub(crate) fn to_frame(&self) -> Frame {
        Frame {
            tick: self.tick,
            time_ns: self.time_ns,
            mode: self.mode,
            measured: self.measured.clone(),
            requested: self.requested,
            executed: self.executed,
            operator: self.operator,
            operator_live: self.operator_live,
            intervention: self.intervention,
            safety: self.safety,
            policy_frame: self.policy_frame,
            alignment: self.alignment,
            blend_alpha: self.blend_alpha,
        }
    }
}

#[derive(Default)]
struct FrameParts {
    measured: Option<MeasuredStateMsg>,
    command: Option<JointCommandMsg>,
    operator: Option<OperatorCommandMsg>,
    mode: Option<ControlModeMsg>,
}

/// Every control frame of a finished file, in tick order. A tick that lacks one of the four
/// per-frame topics, or has one twice, is an error.
pub fn read_frames(path: &Path) -> Result<Vec<RecordedFrame>, RecordError> {
    let mut parts: BTreeMap<u64, FrameParts> = BTreeMap::new();
    let duplicate = |topic: &str, tick: u64| RecordError::Inconsistent {
        path: path.to_path_buf(),
        what: format!("tick {tick} has two {topic} messages"),
    };
    for_each_message(path, |msg| {
        match msg.topic {
            TOPIC_MEASURED => {
                let m: MeasuredStateMsg = decode_json(path, &msg)?;
                let slot = &mut parts.entry(m.tick).or_default().measured;
                if slot.is_some() {
                    return Err(duplicate(msg.topic, m.tick));
                }
                *slot = Some(m);
            }
            TOPIC_COMMAND => {
                let m: JointCommandMsg = decode_json(path, &msg)?;
                let slot = &mut parts.entry(m.tick).or_default().command;
                if slot.is_some() {
                    return Err(duplicate(msg.topic, m.tick));
                }
                *slot = Some(m);
            }
            TOPIC_OPERATOR => {
                let m: OperatorCommandMsg = decode_json(path, &msg)?;
                let slot = &mut parts.entry(m.tick).or_default().operator;
                if slot.is_some() {
                    return Err(duplicate(msg.topic, m.tick));
                }
                *slot = Some(m);
            }
            TOPIC_MODE => {
                let m: ControlModeMsg = decode_json(path, &msg)?;
                let slot = &mut parts.entry(m.tick).or_default().mode;
                if slot.is_some() {
                    return Err(duplicate(msg.topic, m.tick));
                }
                *slot = Some(m);
            }
            _ => {}
        }
        Ok(())
    })?;
    let mut frames = Vec::with_capacity(parts.len());
    for (tick, p) in parts {
        let missing = |topic: &str| RecordError::Inconsistent {
            path: path.to_path_buf(),
            what: format!("tick {tick} has no {topic} message"),
        };
        let measured = p.measured.ok_or_else(|| missing(TOPIC_MEASURED))?;
        let command = p.command.ok_or_else(|| missing(TOPIC_COMMAND))?;
        let operator = p.operator.ok_or_else(|| missing(TOPIC_OPERATOR))?;
        let mode = p.mode.ok_or_else(|| missing(TOPIC_MODE))?;
        let measured_state = match (measured.q, measured.capture_timestamp) {
            (Some(q), Some(t)) => Some(Stamped::new(t.to_ns(), q)),
            _ => None,
        };
        frames.push(RecordedFrame {
            tick,
            time_ns: mode.timestamp.to_ns(),
            mode: mode.mode,
            intervention: mode.intervention,
            measured: measured_state,
            requested: command.requested,
            executed: command.executed,
            operator: operator.q,
            operator_live: operator.live.to_array(),
            safety: SafetyReport {
                rejected_non_finite: command.safety.rejected_non_finite,
                clamped_joints: command.safety.clamped_joints as usize,
                rate_limited_joints: command.safety.rate_limited_joints as usize,
                tracking_limited_joints: command.safety.tracking_limited_joints as usize,
            },
            policy_frame: mode.policy_frame.map(|p| (p.request_id, p.frame_index as usize)),
            alignment: mode.alignment,
            blend_alpha: mode.blend_alpha,
        });
    }
    Ok(frames)
}
