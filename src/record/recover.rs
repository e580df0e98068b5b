//! `recover`: turn a `.partial` file left by a crash (or any damaged recording) into a valid
//! `.mcap` holding every complete, CRC-valid chunk and every metadata record. Works on a file cut
//! at any byte offset; the source is never modified.

use super::RecordError;
use super::fsutil::sync_dir;
use super::index::{FileState, SessionIndex, update_index};
use super::meta::{EPISODE_END_METADATA, EPISODE_METADATA, EpisodeEnd, EpisodeMeta, RECOVERY_METADATA};
use super::reader::read_file;
use super::scan::{Item, ScanMode, scan};
use super::schema::TOPIC_MODE;
use mcap::records::{MessageHeader, Metadata};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::fs::OpenOptions;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// What `recover` kept and lost.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RecoverReport {
    pub source: PathBuf,
    pub output: PathBuf,
    pub source_bytes: u64,
    pub output_bytes: u64,
    /// Bytes of the source that could not be used: the cut-off tail and any corrupt chunks.
    pub bytes_lost: u64,
    pub chunks_kept: u64,
    /// Corrupt chunks that were skipped, with the reason.
    pub chunks_skipped: Vec<String>,
    pub messages_kept: u64,
    /// Messages whose channel record was lost with a corrupt chunk.
    pub messages_orphaned: u64,
    pub frames_kept: u64,
    pub metadata_kept: u64,
    /// Our metadata records that no longer parse (damaged), with the reason; not copied.
    pub metadata_dropped: Vec<String>,
    /// Highest log time among kept messages.
    pub last_good_log_time_ns: Option<u64>,
    /// The source reached its data-end record (it was finished after all).
    pub source_was_complete: bool,
    /// Where and why reading stopped early.
    pub stopped: Option<String>,
    /// The session index entry of this episode was updated to `recovered`.
    pub index_updated: bool,
}

/// The output path: `X.mcap.partial` becomes `X.mcap`, anything else `X.recovered.mcap`.
pub(crate) fn recovered_path(source: &Path) -> PathBuf {
    let name = source.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let out = match name.strip_suffix(".partial") {
        Some(stem) if stem.ends_with(".mcap") => stem.to_string(),
        _ => {
            let stem = name.strip_suffix(".mcap").unwrap_or(&name);
            format!("{stem}.recovered.mcap")
        }
    };
    source.with_file_name(out)
}

/// Recover `source` into [`recovered_path`]; refuses to overwrite an existing file.
pub fn recover(source: &Path) -> Result<RecoverReport, RecordError> {
    let output = recovered_path(source);
    if output.exists() {
        return Err(RecordError::AlreadyExists { path: output });
    }
    let bytes = read_file(source)?;
    let mut tmp_name = output.file_name().unwrap_or_default().to_os_string();
    tmp_name.push(".recovering");
    let tmp = output.with_file_name(tmp_name);
    let file = OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .open(&tmp)
        .map_err(|e| RecordError::io(&tmp, "create", e))?;
    let result = write_recovered(source, &bytes, &tmp, file);
    let mut report = match result {
        Ok(r) => r,
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            return Err(e);
        }
    };
    std::fs::rename(&tmp, &output).map_err(|e| RecordError::io(&tmp, format!("rename to {}", output.display()), e))?;
    if let Some(dir) = output.parent() {
        sync_dir(dir)?;
    }
    report.output = output.clone();
    report.index_updated = update_session_index(&output, &report)?;
    Ok(report)
}

struct Rewriter {
    mcap: mcap::Writer<BufWriter<std::fs::File>>,
    schema_ids: HashMap<u16, u16>,
    /// Old channel id -> (new id, topic).
    channel_ids: HashMap<u16, (u16, String)>,
    messages_kept: u64,
    messages_orphaned: u64,
    frames_kept: u64,
    metadata_kept: u64,
    metadata_dropped: Vec<String>,
    last_log_ns: Option<u64>,
}

fn write_recovered(source: &Path, bytes: &[u8], tmp: &Path, file: std::fs::File) -> Result<RecoverReport, RecordError> {
    let mcap = mcap::WriteOptions::new()
        .library(format!("dexloop {} (recover)", env!("CARGO_PKG_VERSION")))
        .compression(Some(mcap::Compression::Zstd))
        .compression_level(1)
        .compression_threads(0)
        .create(BufWriter::new(file))
        .map_err(|e| RecordError::mcap(tmp, e))?;
    let mut rw = Rewriter {
        mcap,
        schema_ids: HashMap::new(),
        channel_ids: HashMap::new(),
        messages_kept: 0,
        messages_orphaned: 0,
        frames_kept: 0,
        metadata_kept: 0,
        metadata_dropped: Vec::new(),
        last_log_ns: None,
    };
    let scan_report = scan(source, bytes, ScanMode::Salvage, &mut |item| {
        let mcap_err = |e| RecordError::mcap(tmp, e);
        match item {
            Item::Schema(s) => {
                let id = rw.mcap.add_schema(&s.name, &s.encoding, &s.data).map_err(mcap_err)?;
                rw.schema_ids.insert(s.id, id);
            }
            Item::Channel(c) => {
                // A channel whose schema was lost keeps its messages, without a schema.
                let schema_id = rw.schema_ids.get(&c.schema_id).copied().unwrap_or(0);
                let id =
                    rw.mcap.add_channel(schema_id, &c.topic, &c.message_encoding, &c.metadata).map_err(mcap_err)?;
                rw.channel_ids.insert(c.id, (id, c.topic));
            }
            Item::Message(m) => match rw.channel_ids.get(&m.channel_id) {
                Some((id, topic)) => {
                    if topic == TOPIC_MODE {
                        rw.frames_kept += 1;
                    }
                    rw.mcap
                        .write_to_known_channel(
                            &MessageHeader {
                                channel_id: *id,
                                sequence: m.sequence,
                                log_time: m.log_time,
                                publish_time: m.publish_time,
                            },
                            m.data,
                        )
                        .map_err(mcap_err)?;
                    rw.messages_kept += 1;
                    rw.last_log_ns = Some(rw.last_log_ns.map_or(m.log_time, |t| t.max(m.log_time)));
                }
                None => rw.messages_orphaned += 1,
            },
            Item::Metadata { name, map } => {
                // Metadata sits outside chunks and has no CRC in a partial file: keep our own
                // records only if they still parse, so the output reads cleanly.
                let check = match name.as_str() {
                    EPISODE_METADATA => EpisodeMeta::from_map(&map).map(|_| ()),
                    EPISODE_END_METADATA => EpisodeEnd::from_map(&map).map(|_| ()),
                    _ => Ok(()),
                };
                if let Err(why) = check {
                    rw.metadata_dropped.push(format!("{name}: {why}"));
                    return Ok(());
                }
                rw.mcap.write_metadata(&Metadata { name, metadata: map }).map_err(mcap_err)?;
                rw.metadata_kept += 1;
            }
        }
        Ok(())
    })?;
    let bad_bytes: u64 = scan_report.chunks_bad.iter().map(|(_, _, n)| *n).sum();
    let tail_lost = if scan_report.complete { 0 } else { bytes.len() as u64 - scan_report.good_end };
    let stopped = scan_report.stopped.as_ref().map(|(at, why)| format!("byte {at}: {why}"));
    let mut report = RecoverReport {
        source: source.to_path_buf(),
        output: PathBuf::new(),
        source_bytes: bytes.len() as u64,
        output_bytes: 0,
        bytes_lost: tail_lost + bad_bytes,
        chunks_kept: scan_report.chunks_ok,
        chunks_skipped: scan_report.chunks_bad.iter().map(|(at, why, _)| format!("byte {at}: {why}")).collect(),
        messages_kept: rw.messages_kept,
        messages_orphaned: rw.messages_orphaned,
        frames_kept: rw.frames_kept,
        metadata_kept: rw.metadata_kept,
        metadata_dropped: rw.metadata_dropped.clone(),
        last_good_log_time_ns: rw.last_log_ns,
        source_was_complete: scan_report.complete,
        stopped,
        index_updated: false,
    };
    let mut note = BTreeMap::new();
    note.insert("source".to_string(), source.display().to_string());
    note.insert("source_bytes".to_string(), report.source_bytes.to_string());
    note.insert("bytes_lost".to_string(), report.bytes_lost.to_string());
    note.insert("messages_kept".to_string(), report.messages_kept.to_string());
    note.insert("frames_kept".to_string(), report.frames_kept.to_string());
    note.insert(
        "last_good_log_time_ns".to_string(),
        report.last_good_log_time_ns.map_or(String::new(), |t| t.to_string()),
    );
    rw.mcap
        .write_metadata(&Metadata { name: RECOVERY_METADATA.to_string(), metadata: note })
        .map_err(|e| RecordError::mcap(tmp, e))?;
    rw.mcap.finish().map_err(|e| RecordError::mcap(tmp, e))?;
    let mut out = rw.mcap.into_inner();
    out.flush().map_err(|e| RecordError::io(tmp, "write", e))?;
    let file = out.into_inner().map_err(|e| RecordError::io(tmp, "write", e.into_error()))?;
    file.sync_all().map_err(|e| RecordError::io(tmp, "sync", e))?;
    report.output_bytes = file.metadata().map_err(|e| RecordError::io(tmp, "stat", e))?.len();
    Ok(report)
}

/// Mark the episode `recovered` in the session index beside the file, if there is one. A policy
/// episode whose frames show the operator in control (a takeover the index never heard of, from
/// a crash before it was written) becomes the correction it was.
fn update_session_index(output: &Path, report: &RecoverReport) -> Result<bool, RecordError> {
    let Some(dir) = output.parent() else {
        return Ok(false);
    };
    let name = output.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let Some(index) = SessionIndex::load(dir)? else {
        return Ok(false);
    };
    let Some(kind) = index.episodes.iter().find(|e| e.file == name).map(|e| e.kind) else {
        return Ok(false);
    };
    let took_over = kind == super::EpisodeKind::Policy
        && super::read_frames(output).is_ok_and(|frames| frames.iter().any(|f| f.intervention));
    update_index(
        dir,
        || index.clone(),
        |index| {
            let mut updated = false;
            if let Some(entry) = index.episodes.iter_mut().find(|e| e.file == name) {
                entry.state = FileState::Recovered;
                entry.frames = report.frames_kept;
                if took_over {
                    entry.kind = super::EpisodeKind::Correction;
                }
                updated = true;
            }
            Ok(updated)
        },
    )
}

impl fmt::Display for RecoverReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "recovered {} -> {}", self.source.display(), self.output.display())?;
        writeln!(
            f,
            "  kept {} messages ({} frames) in {} chunks, {} metadata records; {} orphaned",
            self.messages_kept, self.frames_kept, self.chunks_kept, self.metadata_kept, self.messages_orphaned
        )?;
        writeln!(
            f,
            "  lost {} of {} bytes; last good log time {}",
            self.bytes_lost,
            self.source_bytes,
            self.last_good_log_time_ns.map_or("none".to_string(), |t| format!("{t} ns"))
        )?;
        if let Some(s) = &self.stopped {
            writeln!(f, "  stopped at {s}")?;
        }
        for m in &self.metadata_dropped {
            writeln!(f, "  dropped damaged metadata {m}")?;
        }
        for c in &self.chunks_skipped {
            writeln!(f, "  skipped chunk at {c}")?;
        }
        if self.index_updated {
            writeln!(f, "  session index updated (state recovered)")?;
        }
        Ok(())
    }
}
