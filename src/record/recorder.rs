//! The recorder: a named thread that owns the episode file, fed by a queue whose limit is in
//! bytes. [`Recorder::send`] never blocks: a message that would overflow the byte budget is
//! refused, counted per topic and reported to the caller, who raises the alarm. Nothing is
//! dropped silently.

use super::RecordError;
use super::encode::{RecordMessage, encode};
use super::fsutil::validate_name;
use super::index::{EpisodeEntry, FileState, SessionIndex, update_index};
use super::meta::{EpisodeEnd, EpisodeKind, EpisodeMeta, Outcome};
use super::writer::{EpisodeWriter, WriterOptions, WriterStats, episode_file_name};
use crate::clock::{Clock, RealClock};
use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, TrySendError, bounded};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How the recorder runs.
#[derive(Clone)]
pub struct RecorderOptions {
    /// Rig name stored in the session index and, unless the caller sets one, in each episode.
    pub rig: String,
    /// Most bytes that may wait in the queue (raw images count in full).
    pub queue_budget_bytes: usize,
    /// Most messages that may wait in the queue, whatever their size.
    pub queue_capacity_messages: usize,
    /// JPEG quality for camera frames, 1..=100.
    pub jpeg_quality: u8,
    pub writer: WriterOptions,
    /// Source of `publish_time` (when the recorder wrote a message). Headless runs pass their
    /// virtual clock so recordings replay byte for byte.
    pub clock: Arc<dyn Clock>,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        RecorderOptions {
            rig: String::new(),
            // About four seconds of three raw 224x224 cameras plus everything else.
            queue_budget_bytes: 64 * 1024 * 1024,
            queue_capacity_messages: 4096,
            jpeg_quality: 85,
            writer: WriterOptions::default(),
            clock: Arc::new(RealClock::default()),
        }
    }
}

impl std::fmt::Debug for RecorderOptions {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecorderOptions")
            .field("rig", &self.rig)
            .field("queue_budget_bytes", &self.queue_budget_bytes)
            .field("queue_capacity_messages", &self.queue_capacity_messages)
            .field("jpeg_quality", &self.jpeg_quality)
            .field("writer", &self.writer)
            .field("clock_is_virtual", &self.clock.is_virtual())
            .finish()
    }
}

/// What to do with the open episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Disposition {
    /// Finish the file and keep it, with this outcome in the index (`Unlabelled` if the label
    /// comes later). `Keep(Outcome::Discarded)` is the same as `Discard`.
    Keep(Outcome),
    /// Delete the file; the index keeps the entry as `discarded` so the number is never reused.
    Discard,
}

/// Why [`Recorder::send`] refused a message. Every refusal while an episode is open is counted
/// in [`RecorderStats::dropped`] and in the episode's `dropped` total.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum Backpressure {
    #[error(
        "recorder queue full: {topic} message of {message_bytes} B refused ({queued_bytes} of {budget_bytes} B queued)"
    )]
    QueueFull { topic: String, message_bytes: usize, queued_bytes: usize, budget_bytes: usize },
    /// No episode is open; the message belongs to no recording and is not counted.
    #[error("no episode is being recorded; {topic} message not recorded")]
    NotRecording { topic: String },
    /// The episode file can no longer be written.
    #[error("recorder failed ({reason}); {topic} message refused")]
    Failed { topic: String, reason: String },
}

/// What an episode turned into.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSummary {
    pub episode: u32,
    /// The finished file; `None` when the episode was discarded.
    pub file: Option<PathBuf>,
    pub outcome: Outcome,
    pub frames: u64,
    pub messages: u64,
    pub bytes: u64,
    pub duration_s: f64,
    pub dropped: u64,
    pub dropped_by_topic: BTreeMap<String, u64>,
    pub messages_by_topic: BTreeMap<String, u64>,
}

/// A snapshot of the recorder for the UI and the session engine.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RecorderStats {
    pub session: String,
    /// Open episode, if any.
    pub episode: Option<u32>,
    /// File being written, if any.
    pub file: Option<PathBuf>,
    pub bytes_written: u64,
    pub frames: u64,
    pub messages: u64,
    /// Refused messages of the open (or last) episode, per topic.
    pub dropped: BTreeMap<String, u64>,
    pub queue_bytes: usize,
    pub queue_budget_bytes: usize,
    /// Why the open episode's file can no longer be written.
    pub writer_error: Option<String>,
    /// The last message that could not be encoded (e.g. a malformed image), with the reason.
    pub last_encode_error: Option<String>,
    /// Episodes closed (kept or discarded) since the recorder started.
    pub episodes_closed: u64,
}

// Data is by far the most frequent command, so it is the one that sets the slot size.
#[allow(clippy::large_enum_variant)]
enum Command {
    Begin { meta: Box<EpisodeMeta>, reply: Sender<Result<u32, RecordError>> },
    Data { msg: RecordMessage, cost_bytes: usize },
    End { disposition: Disposition, reply: Sender<Result<EpisodeSummary, RecordError>> },
    Reclassify { kind: EpisodeKind, at_ns: u64, reply: Sender<Result<u32, RecordError>> },
    Shutdown { reply: Sender<Result<Option<EpisodeSummary>, RecordError>> },
}

struct Shared {
    session: String,
    budget_bytes: usize,
    queued_bytes: AtomicUsize,
    recording: AtomicBool,
    failed: AtomicBool,
    /// Refusals of the open episode, per topic. Locked only on a refusal and by the recorder
    /// thread at episode boundaries.
    dropped: Mutex<BTreeMap<String, u64>>,
    stats: Mutex<RecorderStats>,
}

impl Shared {
    fn count_drop(&self, topic: &str) {
        let mut dropped = self.dropped.lock().unwrap_or_else(|p| p.into_inner());
        *dropped.entry(topic.to_string()).or_insert(0) += 1;
    }
}

/// Records episodes of one session. See the module docs.
pub struct Recorder {
    shared: Arc<Shared>,
    tx: Sender<Command>,
    thread: Option<JoinHandle<()>>,
    session_dir: PathBuf,
    leftover_partials: Vec<PathBuf>,
}

impl Recorder {
    /// Open (or create) `<root>/<session>` and its index, and start the `recorder` thread.
    /// Episode numbering resumes after every number the index or the directory already uses.
    pub fn start(root: &Path, session: &str, options: RecorderOptions) -> Result<Recorder, RecordError> {
        let real_time = !options.clock.is_virtual();
        validate_name("session", session)?;
        let session_dir = root.join(session);
        std::fs::create_dir_all(&session_dir)
            .map_err(|e| RecordError::io(&session_dir, "create session directory", e))?;
        update_index(&session_dir, || SessionIndex::new(session, &options.rig), |_| Ok(()))?;
        let leftover_partials = super::index::episode_numbers_on_disk(&session_dir)
            .into_iter()
            .map(|n| session_dir.join(super::writer::partial_file_name(n)))
            .filter(|p| p.exists())
            .collect();
        let shared = Arc::new(Shared {
            session: session.to_string(),
            budget_bytes: options.queue_budget_bytes,
            queued_bytes: AtomicUsize::new(0),
            recording: AtomicBool::new(false),
            failed: AtomicBool::new(false),
            dropped: Mutex::new(BTreeMap::new()),
            stats: Mutex::new(RecorderStats {
                session: session.to_string(),
                queue_budget_bytes: options.queue_budget_bytes,
                ..RecorderStats::default()
            }),
        });
        let (tx, rx) = bounded(options.queue_capacity_messages.max(1));
        let worker = Worker {
            shared: shared.clone(),
            session_dir: session_dir.clone(),
            options,
            writer: None,
            failure: None,
            episode_meta: None,
            episodes_closed: 0,
        };
        let thread = std::thread::Builder::new()
            .name("recorder".to_string())
            .spawn(move || {
                if real_time {
                    crate::realtime::raise_current_thread(crate::realtime::RECORDER_PRIORITY);
                }
                worker.run(rx)
            })
            .map_err(|e| RecordError::io(&session_dir, "spawn the recorder thread", e))?;
        Ok(Recorder { shared, tx, thread: Some(thread), session_dir, leftover_partials })
    }

    /// The session directory, `<root>/<session>`.
    pub fn session_dir(&self) -> &Path {
        &self.session_dir
    }

    /// `.partial` files found at start: episodes a previous run did not finish. Offer `recover`.
    pub(crate) fn leftover_partials(&self) -> &[PathBuf] {
        &self.leftover_partials
    }

    fn request<T>(&self, make: impl FnOnce(Sender<Result<T, RecordError>>) -> Command) -> Result<T, RecordError> {
        let stopped = || RecordError::RecorderStopped { session: self.shared.session.clone() };
        let (reply_tx, reply_rx) = bounded(1);
        self.tx.send(make(reply_tx)).map_err(|_| stopped())?;
        reply_rx.recv().map_err(|_| stopped())?
    }

    /// Open a new episode and return its number. `meta.session`, `meta.episode` and
    /// `meta.software_version` are filled in here; an empty `meta.rig` takes the session's rig.
    /// Blocks until the file exists on disk.
    pub fn begin_episode(&self, meta: EpisodeMeta) -> Result<u32, RecordError> {
        self.request(|reply| Command::Begin { meta: Box::new(meta), reply })
    }

    /// Wait (up to `timeout`) until a message of `bytes` would fit in the queue. Only runs on the
    /// virtual clock call this: simulated time can wait for the disk, and then nothing is refused
    /// just because the simulation outran the writer. Returns whether there is room.
    pub(crate) fn wait_for_room(&self, bytes: usize, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        loop {
            let fits = self.shared.queued_bytes.load(Ordering::Acquire) + bytes <= self.shared.budget_bytes;
            let slots = self.tx.capacity().map(|c| self.tx.len() < c).unwrap_or(true);
            if (fits && slots) || Instant::now() >= deadline {
                return fits && slots;
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    /// Queue one message for the open episode. Never blocks.
    pub fn send(&self, msg: RecordMessage) -> Result<(), Backpressure> {
        let shared = &self.shared;
        if !shared.recording.load(Ordering::Acquire) {
            return Err(Backpressure::NotRecording { topic: msg.topic() });
        }
        if shared.failed.load(Ordering::Acquire) {
            let topic = msg.topic();
            shared.count_drop(&topic);
            let reason = self.stats().writer_error.unwrap_or_else(|| "write error".to_string());
            return Err(Backpressure::Failed { topic, reason });
        }
        let cost_bytes = msg.queued_bytes();
        let mut queued = shared.queued_bytes.load(Ordering::Relaxed);
        loop {
            if queued + cost_bytes > shared.budget_bytes {
                let topic = msg.topic();
                shared.count_drop(&topic);
                return Err(Backpressure::QueueFull {
                    topic,
                    message_bytes: cost_bytes,
                    queued_bytes: queued,
                    budget_bytes: shared.budget_bytes,
                });
            }
            match shared.queued_bytes.compare_exchange_weak(
                queued,
                queued + cost_bytes,
                Ordering::AcqRel,
                Ordering::Relaxed,
            ) {
                Ok(_) => break,
                Err(now) => queued = now,
            }
        }
        match self.tx.try_send(Command::Data { msg, cost_bytes }) {
            Ok(()) => Ok(()),
            Err(err) => {
                shared.queued_bytes.fetch_sub(cost_bytes, Ordering::AcqRel);
                let full = matches!(err, TrySendError::Full(_));
                let topic = match err.into_inner() {
                    Command::Data { msg, .. } => msg.topic(),
                    _ => String::new(),
                };
                shared.count_drop(&topic);
                if full {
                    Err(Backpressure::QueueFull {
                        topic,
                        message_bytes: cost_bytes,
                        queued_bytes: shared.queued_bytes.load(Ordering::Relaxed),
                        budget_bytes: shared.budget_bytes,
                    })
                } else {
                    Err(Backpressure::Failed { topic, reason: "the recorder thread has stopped".to_string() })
                }
            }
        }
    }

    /// Close the open episode after everything queued before this call is written. Blocks
    /// until the file is finished (or deleted): call it from the session engine, not the control
    /// thread.
    pub fn end_episode(&self, disposition: Disposition) -> Result<EpisodeSummary, RecordError> {
        // From here on new messages are refused as NotRecording; those already queued are written.
        self.shared.recording.store(false, Ordering::Release);
        self.request(|reply| Command::End { disposition, reply })
    }

    /// The open episode is now of `kind` (a takeover made a policy episode a correction): written
    /// into its file and the session index before this returns. Blocks on the disk; returns the
    /// episode's number.
    pub fn reclassify_open(&self, kind: EpisodeKind, at_ns: u64) -> Result<u32, RecordError> {
        self.request(|reply| Command::Reclassify { kind, at_ns, reply })
    }

    /// Re-record: discard the open episode and begin a new one (which gets a new number).
    #[cfg(test)]
    pub(crate) fn rerecord(&self, meta: EpisodeMeta) -> Result<u32, RecordError> {
        self.end_episode(Disposition::Discard)?;
        self.begin_episode(meta)
    }

    /// Count a message of the open episode that never reached the queue: its sender had to
    /// refuse it (the episode worker's hold was over the byte budget).
    pub(crate) fn count_refused(&self, topic: &str) {
        self.shared.count_drop(topic);
    }

    /// Most bytes that may wait in the queue.
    pub(crate) fn queue_budget_bytes(&self) -> usize {
        self.shared.budget_bytes
    }

    /// A snapshot of counters and the open file.
    pub fn stats(&self) -> RecorderStats {
        let mut stats = self.shared.stats.lock().unwrap_or_else(|p| p.into_inner()).clone();
        stats.queue_bytes = self.shared.queued_bytes.load(Ordering::Relaxed);
        stats.dropped = self.shared.dropped.lock().unwrap_or_else(|p| p.into_inner()).clone();
        stats
    }

    /// Stop the thread. An open episode is finished and kept as `unlabelled`.
    pub fn shutdown(mut self) -> Result<Option<EpisodeSummary>, RecordError> {
        self.shared.recording.store(false, Ordering::Release);
        let result = self.request(|reply| Command::Shutdown { reply });
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
        result
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if let Some(thread) = self.thread.take() {
            self.shared.recording.store(false, Ordering::Release);
            let (reply, _ignored) = bounded(1);
            // The thread finishes an open episode on shutdown; nobody is left to hear errors.
            if self.tx.send(Command::Shutdown { reply }).is_ok() {
                let _ = thread.join();
            }
        }
    }
}

/// State owned by the recorder thread.
struct Worker {
    shared: Arc<Shared>,
    session_dir: PathBuf,
    options: RecorderOptions,
    writer: Option<EpisodeWriter>,
    /// The write error that stopped the open episode's file.
    failure: Option<String>,
    episode_meta: Option<EpisodeMeta>,
    episodes_closed: u64,
}

impl Worker {
    fn run(mut self, rx: Receiver<Command>) {
        loop {
            let timeout = self
                .writer
                .as_ref()
                .and_then(|w| w.next_flush_due())
                .map(|due| due.saturating_duration_since(Instant::now()))
                .unwrap_or(Duration::from_secs(3600));
            match rx.recv_timeout(timeout) {
                Ok(Command::Data { msg, cost_bytes }) => {
                    self.record(&msg);
                    drop(msg);
                    self.shared.queued_bytes.fetch_sub(cost_bytes, Ordering::AcqRel);
                }
                Ok(Command::Begin { meta, reply }) => {
                    let _ = reply.send(self.begin(*meta));
                }
                Ok(Command::End { disposition, reply }) => {
                    let _ = reply.send(self.end(disposition));
                }
                Ok(Command::Reclassify { kind, at_ns, reply }) => {
                    let _ = reply.send(self.reclassify(kind, at_ns));
                }
                Ok(Command::Shutdown { reply }) => {
                    let result = if self.writer.is_some() {
                        self.end(Disposition::Keep(Outcome::Unlabelled)).map(Some)
                    } else {
                        Ok(None)
                    };
                    let _ = reply.send(result);
                    return;
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => {
                    if self.writer.is_some() {
                        let _ = self.end(Disposition::Keep(Outcome::Unlabelled));
                    }
                    return;
                }
            }
            self.flush_if_due();
        }
    }

    fn fail(&mut self, err: &RecordError) {
        self.failure = Some(err.to_string());
        self.shared.failed.store(true, Ordering::Release);
        let mut stats = self.shared.stats.lock().unwrap_or_else(|p| p.into_inner());
        stats.writer_error = self.failure.clone();
    }

    fn flush_if_due(&mut self) {
        if self.failure.is_some() {
            return;
        }
        let result = match self.writer.as_mut() {
            Some(w) => w.flush_if_due(Instant::now()),
            None => Ok(false),
        };
        match result {
            Ok(true) => self.publish_stats(),
            Ok(false) => {}
            Err(e) => self.fail(&e),
        }
    }

    fn publish_stats(&self) {
        let mut stats = self.shared.stats.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(w) = &self.writer {
            let ws: &WriterStats = w.stats();
            stats.bytes_written = ws.bytes_written;
            stats.frames = ws.frames;
            stats.messages = ws.messages;
        }
    }

    fn record(&mut self, msg: &RecordMessage) {
        if self.writer.is_none() {
            // Sent just before the episode closed and refused by nobody: belongs to no episode.
            return;
        }
        if self.failure.is_some() {
            self.shared.count_drop(&msg.topic());
            return;
        }
        let encoded = match encode(msg, self.options.jpeg_quality) {
            Ok(e) => e,
            Err(reason) => {
                self.shared.count_drop(&msg.topic());
                let mut stats = self.shared.stats.lock().unwrap_or_else(|p| p.into_inner());
                stats.last_encode_error = Some(reason);
                return;
            }
        };
        let publish_ns = self.options.clock.now_ns();
        let mut error = None;
        if let Some(writer) = self.writer.as_mut() {
            match writer.write_group(&encoded.messages, publish_ns) {
                Ok(()) => {
                    if let Some(t) = encoded.frame_time_ns {
                        writer.count_frame(t);
                    }
                }
                Err(e) => error = Some(e),
            }
        }
        match error {
            Some(e) => {
                self.shared.count_drop(&msg.topic());
                self.fail(&e);
            }
            None => self.publish_stats(),
        }
    }

    fn begin(&mut self, mut meta: EpisodeMeta) -> Result<u32, RecordError> {
        if let Some(open) = &self.episode_meta {
            return Err(RecordError::EpisodeOpen { session: self.shared.session.clone(), episode: open.episode });
        }
        let session = self.shared.session.clone();
        let rig = self.options.rig.clone();
        let dir = self.session_dir.clone();
        let writer_options = self.options.writer.clone();
        let writer = update_index(
            &dir,
            || SessionIndex::new(&session, &rig),
            |index| {
                let episode = index.next_episode(&dir);
                meta.session = session.clone();
                meta.episode = episode;
                meta.software_version = env!("CARGO_PKG_VERSION").to_string();
                if meta.rig.is_empty() {
                    meta.rig = rig.clone();
                }
                let writer = EpisodeWriter::create(&dir, &meta, &writer_options)?;
                index.episodes.push(EpisodeEntry {
                    index: episode,
                    file: episode_file_name(episode),
                    kind: meta.kind,
                    outcome: Outcome::Unlabelled,
                    state: FileState::Recording,
                    dagger_round: meta.dagger_round,
                    frames: 0,
                    duration_s: 0.0,
                    dropped: 0,
                    started_ns: meta.start_time_ns,
                    task: meta.task.clone(),
                    prompt: meta.prompt.clone(),
                });
                Ok(writer)
            },
        )?;
        let episode = meta.episode;
        let file = writer.partial_path().to_path_buf();
        self.writer = Some(writer);
        self.failure = None;
        self.episode_meta = Some(meta);
        self.shared.dropped.lock().unwrap_or_else(|p| p.into_inner()).clear();
        self.shared.failed.store(false, Ordering::Release);
        {
            let mut stats = self.shared.stats.lock().unwrap_or_else(|p| p.into_inner());
            stats.episode = Some(episode);
            stats.file = Some(file);
            stats.bytes_written = 0;
            stats.frames = 0;
            stats.messages = 0;
            stats.writer_error = None;
        }
        self.shared.recording.store(true, Ordering::Release);
        Ok(episode)
    }

    fn reclassify(&mut self, kind: EpisodeKind, at_ns: u64) -> Result<u32, RecordError> {
        let (Some(writer), Some(meta)) = (self.writer.as_mut(), self.episode_meta.as_mut()) else {
            return Err(RecordError::NoEpisodeOpen { session: self.shared.session.clone() });
        };
        // The file first: the index follows from it (recover reads the kind back from the file).
        writer.reclassify(kind, at_ns)?;
        meta.kind = kind;
        let episode = meta.episode;
        update_index(
            &self.session_dir,
            || SessionIndex::new(&self.shared.session, &self.options.rig),
            |index| {
                if let Some(entry) = index.entry_mut(episode) {
                    entry.kind = kind;
                }
                Ok(episode)
            },
        )
    }

    fn end(&mut self, disposition: Disposition) -> Result<EpisodeSummary, RecordError> {
        let (Some(writer), Some(meta)) = (self.writer.take(), self.episode_meta.take()) else {
            return Err(RecordError::NoEpisodeOpen { session: self.shared.session.clone() });
        };
        let dropped_by_topic = std::mem::take(&mut *self.shared.dropped.lock().unwrap_or_else(|p| p.into_inner()));
        let dropped: u64 = dropped_by_topic.values().sum();
        let ws = writer.stats().clone();
        let outcome = match disposition {
            Disposition::Keep(Outcome::Discarded) | Disposition::Discard => Outcome::Discarded,
            Disposition::Keep(o) => o,
        };
        let failure = self.failure.take();
        self.shared.failed.store(false, Ordering::Release);
        self.episodes_closed += 1;
        {
            let mut stats = self.shared.stats.lock().unwrap_or_else(|p| p.into_inner());
            stats.episode = None;
            stats.file = None;
            stats.episodes_closed = self.episodes_closed;
        }
        let (file, bytes, state) = if outcome == Outcome::Discarded {
            writer.discard()?;
            (None, 0, FileState::Deleted)
        } else {
            if let Some(reason) = failure {
                // The file is still a valid partial up to its last flush; `recover` can save it.
                let partial = writer.abandon();
                return Err(RecordError::Corrupt {
                    path: partial,
                    offset: ws.bytes_written,
                    what: format!("episode could not be finished after a write error: {reason}"),
                });
            }
            let end = EpisodeEnd {
                frames: ws.frames,
                dropped,
                dropped_by_topic: dropped_by_topic.clone(),
                duration_s: ws.duration_s(),
                messages: ws.messages,
                outcome_at_close: outcome,
            };
            let (path, bytes) = writer.finish(&end)?;
            (Some(path), bytes, FileState::Complete)
        };
        let session = self.shared.session.clone();
        let rig = self.options.rig.clone();
        update_index(
            &self.session_dir,
            || SessionIndex::new(&session, &rig),
            |index| {
                if let Some(entry) = index.entry_mut(meta.episode) {
                    entry.state = state;
                    entry.frames = ws.frames;
                    entry.duration_s = ws.duration_s();
                    entry.dropped = dropped;
                    // A label given while the file was still open is kept unless this one decides.
                    if outcome != Outcome::Unlabelled || entry.outcome == Outcome::Discarded {
                        entry.outcome = outcome;
                    }
                }
                Ok(())
            },
        )?;
        Ok(EpisodeSummary {
            episode: meta.episode,
            file,
            outcome,
            frames: ws.frames,
            messages: ws.messages,
            bytes,
            duration_s: ws.duration_s(),
            dropped,
            dropped_by_topic,
            messages_by_topic: ws.messages_by_topic,
        })
    }
}
