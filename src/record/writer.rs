//! One episode's MCAP file. It is written as `<episode:04>.mcap.partial`, in chunks that are
//! closed, flushed and fsynced at least once a second of log time and of wall time, so a crash
//! loses at most the last open chunk. [`EpisodeWriter::finish`] writes the summary, fsyncs, renames
//! to `.mcap` and fsyncs the directory.

use super::RecordError;
use super::encode::TopicMessage;
use super::fsutil::sync_dir;
use super::meta::{
    EPISODE_END_METADATA, EPISODE_KIND_METADATA, EPISODE_METADATA, EpisodeEnd, EpisodeKind, EpisodeMeta,
};
use super::schema::{PER_FRAME_TOPICS, SchemaKind, TOPIC_POLICY_CHUNK};
use crate::layout::joint_names;
use mcap::records::{MessageHeader, Metadata};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// Chunk compression. Camera JPEGs do not compress, but their base64 text does (it carries 6 bits
/// per byte), so zstd at level 1 pays for itself; see ARCHITECTURE.md / PROTOCOLS.md.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Compression {
    None,
    Zstd { level: u32 },
    Lz4,
}

/// How episode files are written.
#[derive(Clone, Debug, PartialEq)]
pub struct WriterOptions {
    pub compression: Compression,
    /// Message bytes after which a chunk is closed early (between inputs, not inside a frame).
    pub chunk_size_bytes: u64,
    /// A chunk never spans more than this much log time.
    pub flush_interval_log_ns: u64,
    /// A chunk is closed and synced at least this often in wall time while data arrives.
    pub flush_interval_wall: Duration,
    /// fsync after each flush; off only for benchmarks that measure the encoder alone.
    pub sync_to_disk: bool,
}

impl Default for WriterOptions {
    fn default() -> Self {
        WriterOptions {
            compression: Compression::Zstd { level: 1 },
            chunk_size_bytes: 8 * 1024 * 1024,
            flush_interval_log_ns: 1_000_000_000,
            flush_interval_wall: Duration::from_secs(1),
            sync_to_disk: true,
        }
    }
}

/// Counters of one open episode file.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct WriterStats {
    pub frames: u64,
    pub messages: u64,
    /// Bytes handed to the file so far (the open chunk is not counted until it closes).
    pub bytes_written: u64,
    /// Chunks closed by a timed or final flush.
    pub flushes: u64,
    pub first_frame_ns: Option<u64>,
    pub last_frame_ns: Option<u64>,
    pub messages_by_topic: BTreeMap<String, u64>,
}

impl WriterStats {
    /// Span between the first and the last frame.
    pub fn duration_s(&self) -> f64 {
        match (self.first_frame_ns, self.last_frame_ns) {
            (Some(a), Some(b)) => crate::clock::ns_to_secs(b.saturating_sub(a)),
            _ => 0.0,
        }
    }
}

/// File name of a finished episode.
pub(crate) fn episode_file_name(episode: u32) -> String {
    format!("{episode:04}.mcap")
}

/// File name of an episode while it is being written.
pub(crate) fn partial_file_name(episode: u32) -> String {
    format!("{episode:04}.mcap.partial")
}

/// The file handle shared between the MCAP writer's buffered sink and the writer, which needs
/// it to `sync_data` without unwrapping the MCAP writer.
struct SharedFile(Arc<File>);

impl Write for SharedFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        (&*self.0).write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        (&*self.0).flush()
    }
}

/// Buffered output that knows its own position, so the MCAP writer's position queries cost no
/// system call. Chunks are assembled in memory by the MCAP writer (`disable_seeking`), so the file
/// only ever receives whole chunks and nothing needs to seek back.
struct Sink {
    out: BufWriter<SharedFile>,
    position: Arc<AtomicU64>,
}

impl Write for Sink {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.out.write(buf)?;
        self.position.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

impl Seek for Sink {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        match pos {
            SeekFrom::Current(0) => Ok(self.position.load(Ordering::Relaxed)),
            _ => Err(std::io::Error::new(std::io::ErrorKind::Unsupported, "episode files are written front to back")),
        }
    }
}

struct ChannelSlot {
    id: u16,
    sequence: u32,
}

/// Writes one episode file.
pub struct EpisodeWriter {
    partial_path: PathBuf,
    final_path: PathBuf,
    dir: PathBuf,
    file: Arc<File>,
    mcap: Option<mcap::Writer<Sink>>,
    position: Arc<AtomicU64>,
    options: WriterOptions,
    schemas: BTreeMap<SchemaKind, u16>,
    channels: HashMap<String, ChannelSlot>,
    /// Lowest and highest log time written since the last flush.
    unflushed_log_ns: Option<(u64, u64)>,
    /// Message bytes in the open chunk.
    open_chunk_bytes: u64,
    last_flush: Instant,
    stats: WriterStats,
}

impl EpisodeWriter {
    /// Create `<session_dir>/<episode>.mcap.partial` (never overwriting anything), write the
    /// header and the `dexloop.episode` metadata, and make that durable at once.
    pub(crate) fn create(session_dir: &Path, meta: &EpisodeMeta, options: &WriterOptions) -> Result<Self, RecordError> {
        let partial_path = session_dir.join(partial_file_name(meta.episode));
        let final_path = session_dir.join(episode_file_name(meta.episode));
        if final_path.exists() {
            return Err(RecordError::AlreadyExists { path: final_path });
        }
        let file = OpenOptions::new().write(true).create_new(true).open(&partial_path).map_err(|e| {
            if e.kind() == std::io::ErrorKind::AlreadyExists {
                RecordError::AlreadyExists { path: partial_path.clone() }
            } else {
                RecordError::io(&partial_path, "create", e)
            }
        })?;
        let file = Arc::new(file);
        let position = Arc::new(AtomicU64::new(0));
        let sink =
            Sink { out: BufWriter::with_capacity(64 * 1024, SharedFile(file.clone())), position: position.clone() };
        let (compression, level) = match options.compression {
            Compression::None => (None, 0),
            Compression::Zstd { level } => (Some(mcap::Compression::Zstd), level),
            Compression::Lz4 => (Some(mcap::Compression::Lz4), 0),
        };
        let mcap_options = mcap::WriteOptions::new()
            .profile("")
            .library(format!("dexloop {}", env!("CARGO_PKG_VERSION")))
            .compression(compression)
            .compression_level(level)
            // Worker threads would be unnamed and fight the control loop for the two cores.
            .compression_threads(0)
            // Chunks are closed here, between messages of different inputs, never by size inside
            // the MCAP writer: a control frame's four messages must land in the same chunk.
            .chunk_size(None)
            .disable_seeking(true);
        let mcap = mcap_options.create(sink).map_err(|e| RecordError::mcap(&partial_path, e))?;
        let mut writer = EpisodeWriter {
            partial_path,
            final_path,
            dir: session_dir.to_path_buf(),
            file,
            mcap: Some(mcap),
            position,
            options: options.clone(),
            schemas: BTreeMap::new(),
            channels: HashMap::new(),
            unflushed_log_ns: None,
            open_chunk_bytes: 0,
            last_flush: Instant::now(),
            stats: WriterStats::default(),
        };
        writer.write_metadata(EPISODE_METADATA, meta.to_map())?;
        writer.flush()?;
        // The new directory entry must survive a crash too, or the partial file vanishes with it.
        sync_dir(&writer.dir)?;
        Ok(writer)
    }

    /// Where the file is being written.
    pub(crate) fn partial_path(&self) -> &Path {
        &self.partial_path
    }

    pub fn stats(&self) -> &WriterStats {
        &self.stats
    }

    fn mcap(&mut self) -> Result<&mut mcap::Writer<Sink>, RecordError> {
        let path = &self.partial_path;
        self.mcap.as_mut().ok_or_else(|| RecordError::mcap(path, mcap::McapError::AttemptedWriteAfterFailure))
    }

    fn write_metadata(&mut self, name: &str, metadata: BTreeMap<String, String>) -> Result<(), RecordError> {
        let path = self.partial_path.clone();
        self.mcap()?
            .write_metadata(&Metadata { name: name.to_string(), metadata })
            .map_err(|e| RecordError::mcap(&path, e))
    }

    fn channel_id(&mut self, topic: &str, schema: SchemaKind) -> Result<u16, RecordError> {
        if let Some(slot) = self.channels.get(topic) {
            return Ok(slot.id);
        }
        let path = self.partial_path.clone();
        let schema_id = match self.schemas.get(&schema) {
            Some(id) => *id,
            None => {
                let id = self
                    .mcap()?
                    .add_schema(schema.name(), "jsonschema", &schema.schema_bytes())
                    .map_err(|e| RecordError::mcap(&path, e))?;
                self.schemas.insert(schema, id);
                id
            }
        };
        let mut metadata = BTreeMap::new();
        if PER_FRAME_TOPICS.contains(&topic) || topic == TOPIC_POLICY_CHUNK {
            metadata.insert("joint_names".to_string(), serde_json::to_string(&joint_names()).unwrap_or_default());
        }
        let id =
            self.mcap()?.add_channel(schema_id, topic, "json", &metadata).map_err(|e| RecordError::mcap(&path, e))?;
        self.channels.insert(topic.to_string(), ChannelSlot { id, sequence: 0 });
        Ok(id)
    }

    /// Write one JSON message. See [`Self::write_group`] for when chunks close.
    pub fn write(
        &mut self,
        topic: &str,
        schema: SchemaKind,
        log_time_ns: u64,
        publish_time_ns: u64,
        data: &[u8],
    ) -> Result<(), RecordError> {
        self.before_group(log_time_ns, log_time_ns, data.len() as u64)?;
        self.write_one(topic, schema, log_time_ns, publish_time_ns, data)
    }

    /// Write messages that belong together (one control frame's topics) into the same chunk.
    /// The open chunk is closed first, and synced, if these messages would make it span a full
    /// flush interval of log time; it is closed without a sync if it has grown past the chunk size.
    pub(crate) fn write_group(&mut self, messages: &[TopicMessage], publish_time_ns: u64) -> Result<(), RecordError> {
        let Some(lo) = messages.iter().map(|m| m.log_time_ns).min() else {
            return Ok(());
        };
        let hi = messages.iter().map(|m| m.log_time_ns).max().unwrap_or(lo);
        let bytes = messages.iter().map(|m| m.data.len() as u64).sum();
        self.before_group(lo, hi, bytes)?;
        for m in messages {
            self.write_one(&m.topic, m.schema, m.log_time_ns, publish_time_ns, &m.data)?;
        }
        Ok(())
    }

    fn before_group(&mut self, lo: u64, hi: u64, bytes: u64) -> Result<(), RecordError> {
        if let Some((open_lo, open_hi)) = self.unflushed_log_ns {
            if hi.max(open_hi) - lo.min(open_lo) >= self.options.flush_interval_log_ns {
                return self.flush();
            }
            if self.open_chunk_bytes > 0 && self.open_chunk_bytes + bytes > self.options.chunk_size_bytes {
                return self.close_chunk();
            }
        }
        Ok(())
    }

    fn write_one(
        &mut self,
        topic: &str,
        schema: SchemaKind,
        log_time_ns: u64,
        publish_time_ns: u64,
        data: &[u8],
    ) -> Result<(), RecordError> {
        let channel_id = self.channel_id(topic, schema)?;
        let sequence = match self.channels.get_mut(topic) {
            Some(slot) => {
                slot.sequence = slot.sequence.wrapping_add(1);
                slot.sequence
            }
            None => 0,
        };
        let path = self.partial_path.clone();
        self.mcap()?
            .write_to_known_channel(
                &MessageHeader { channel_id, sequence, log_time: log_time_ns, publish_time: publish_time_ns },
                data,
            )
            .map_err(|e| RecordError::mcap(&path, e))?;
        self.unflushed_log_ns = Some(match self.unflushed_log_ns {
            Some((lo, hi)) => (lo.min(log_time_ns), hi.max(log_time_ns)),
            None => (log_time_ns, log_time_ns),
        });
        self.open_chunk_bytes += data.len() as u64;
        self.stats.messages += 1;
        *self.stats.messages_by_topic.entry(topic.to_string()).or_insert(0) += 1;
        self.stats.bytes_written = self.position.load(Ordering::Relaxed);
        Ok(())
    }

    /// Count one control frame (its messages are written with [`Self::write`]).
    pub(crate) fn count_frame(&mut self, time_ns: u64) {
        self.stats.frames += 1;
        self.stats.first_frame_ns.get_or_insert(time_ns);
        self.stats.last_frame_ns = Some(time_ns);
    }

    /// Flush if the wall-time interval has passed and something is unflushed.
    pub(crate) fn flush_if_due(&mut self, now: Instant) -> Result<bool, RecordError> {
        if self.unflushed_log_ns.is_some() && now.duration_since(self.last_flush) >= self.options.flush_interval_wall {
            self.flush()?;
            return Ok(true);
        }
        Ok(false)
    }

    /// When the next wall-time flush is due, if anything is unflushed.
    pub(crate) fn next_flush_due(&self) -> Option<Instant> {
        self.unflushed_log_ns.map(|_| self.last_flush + self.options.flush_interval_wall)
    }

    /// Close the open chunk and hand it to the file, without waiting for the disk.
    fn close_chunk(&mut self) -> Result<(), RecordError> {
        let path = self.partial_path.clone();
        self.mcap()?.flush().map_err(|e| RecordError::mcap(&path, e))?;
        self.open_chunk_bytes = 0;
        self.stats.bytes_written = self.position.load(Ordering::Relaxed);
        Ok(())
    }

    /// Record that the episode is now of `kind` (from station time `at_ns`), durably: the record
    /// is on disk when this returns, so a crash right after still leaves the new kind in the file.
    pub(crate) fn reclassify(&mut self, kind: EpisodeKind, at_ns: u64) -> Result<(), RecordError> {
        let map =
            BTreeMap::from([("kind".to_string(), kind.name().to_string()), ("at_ns".to_string(), at_ns.to_string())]);
        self.write_metadata(EPISODE_KIND_METADATA, map)?;
        self.flush()
    }

    /// Close the open chunk, push it to the file and (unless disabled) `sync_data`.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.close_chunk()?;
        if self.options.sync_to_disk {
            self.file.sync_data().map_err(|e| RecordError::io(&self.partial_path, "sync", e))?;
        }
        self.unflushed_log_ns = None;
        self.last_flush = Instant::now();
        self.stats.flushes += 1;
        Ok(())
    }

    /// Write `dexloop.episode_end` and the summary, fsync, rename to `.mcap`, fsync the
    /// directory. Returns the final path and the file size.
    pub fn finish(mut self, end: &EpisodeEnd) -> Result<(PathBuf, u64), RecordError> {
        self.write_metadata(EPISODE_END_METADATA, end.to_map())?;
        let path = self.partial_path.clone();
        let mut mcap =
            self.mcap.take().ok_or_else(|| RecordError::mcap(&path, mcap::McapError::AttemptedWriteAfterFailure))?;
        mcap.finish().map_err(|e| RecordError::mcap(&path, e))?;
        let mut sink = mcap.into_inner();
        sink.flush().map_err(|e| RecordError::io(&path, "write", e))?;
        let bytes = sink.position.load(Ordering::Relaxed);
        drop(sink);
        self.file.sync_all().map_err(|e| RecordError::io(&path, "sync", e))?;
        std::fs::rename(&self.partial_path, &self.final_path)
            .map_err(|e| RecordError::io(&self.partial_path, format!("rename to {}", self.final_path.display()), e))?;
        sync_dir(&self.dir)?;
        Ok((self.final_path.clone(), bytes))
    }

    /// Throw the episode away: delete the partial file.
    pub fn discard(mut self) -> Result<(), RecordError> {
        // into_inner skips the summary a drop would write into a file we are about to delete.
        if let Some(mcap) = self.mcap.take() {
            drop(mcap.into_inner());
        }
        std::fs::remove_file(&self.partial_path).map_err(|e| RecordError::io(&self.partial_path, "delete", e))?;
        sync_dir(&self.dir)
    }

    /// Stop as a crash would: the file keeps what the last flush wrote and stays `.partial`.
    /// Used after a write error and by crash tests.
    pub(crate) fn abandon(mut self) -> PathBuf {
        if let Some(mcap) = self.mcap.take() {
            // Drop the unflushed tail without writing it, exactly what a crash loses.
            let sink = mcap.into_inner();
            let (_file, _unwritten) = sink.out.into_parts();
        }
        self.partial_path.clone()
    }
}

impl Drop for EpisodeWriter {
    fn drop(&mut self) {
        // Dropped without finish/discard/abandon (e.g. while unwinding): keep what was buffered
        // but do not write a summary, so the file is clearly partial and `recover` applies.
        if let Some(mcap) = self.mcap.take() {
            let mut sink = mcap.into_inner();
            let _ = sink.flush();
        }
    }
}
