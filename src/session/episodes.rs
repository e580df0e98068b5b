//! Episodes: start, stop (keep), discard, re-record and label, recorded through the MCAP
//! [`Recorder`]. The same [`EpisodeRecorder`] serves the GUI and headless scenarios.
//!
//! Every tick it hands frames, events, device samples, camera frames and policy chunks to the
//! recorder, which never blocks. Episode actions that touch the disk (opening, finishing, fsync)
//! run inline on the virtual clock, where simulated time simply waits, and on a named worker thread
//! on the real clock, so the control loop never waits on the disk. While that worker is still
//! opening an episode's file, the tick's messages travel to the recorder through the worker, behind
//! the opening, so an episode keeps its first frames however slow the disk is.

use super::observer::{TickObserver, TickReport};
use crate::control::{AlarmSource, ChunkReply, EventKind};
use crate::layout::JointVector;
use crate::record::{
    Backpressure, Disposition, EpisodeKind, EpisodeMeta, EpisodeSummary, Outcome, RecordMessage, Recorder, label,
    reclassify,
};
use crossbeam_channel::{Receiver, Sender};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

/// An operator action on episodes (a key in the GUI, an event in a headless scenario).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeAction {
    Start {
        kind: EpisodeKind,
        task: String,
        prompt: String,
        dagger_round: u32,
    },
    /// Finish and keep the open episode, optionally labelled at once.
    Stop {
        outcome: Option<Outcome>,
    },
    Discard,
    /// Discard the open episode and start a new one with the same settings.
    Rerecord,
    /// Label the last closed episode (writes only the session index).
    Label {
        outcome: Outcome,
    },
}

impl EpisodeAction {
    /// Whether the action opens an episode file (a start, or the new file of a re-record).
    fn begins(&self) -> bool {
        matches!(self, EpisodeAction::Start { .. } | EpisodeAction::Rerecord)
    }
}

/// What every episode's metadata starts from: the station's provenance (rig, calibration,
/// policy, codec, control rate). An episode fills in its own kind, task, prompt, round and start.
#[derive(Clone, Debug)]
pub(crate) struct EpisodeDefaults(EpisodeMeta);

impl Default for EpisodeDefaults {
    fn default() -> Self {
        EpisodeDefaults(EpisodeMeta::new(EpisodeKind::Demonstration, "", "", 0))
    }
}

impl EpisodeDefaults {
    /// The provenance of a station on the rig loaded from `rig_file` (relative paths inside are
    /// `rig_dir`'s) at `rate_hz`: its files by content hash, so a merged dataset can tell which
    /// episodes shared a rig and a glove calibration.
    pub(crate) fn for_station(
        (rig, rig_file, rig_dir): (&crate::config::RigConfig, &std::path::Path, &std::path::Path),
        rate_hz: f64,
        (policy_id, policy_version): (String, String),
        codec_id: String,
    ) -> Self {
        let file_hash = |path: &std::path::Path| {
            std::fs::read(path).map_or_else(|_| "none".to_string(), |bytes| crate::record::sha256_hex(&bytes))
        };
        let calibration = rig_dir.join(&rig.calibration.gloves);
        let station_id = if rig.station_id.is_empty() { rig.name.clone() } else { rig.station_id.clone() };
        EpisodeDefaults(EpisodeMeta {
            rig: rig.name.clone(),
            calibration_id: rig.calibration.gloves.display().to_string(),
            policy_id,
            policy_version,
            codec_id,
            station_id,
            rig_sha256: file_hash(rig_file),
            calibration_sha256: file_hash(&calibration),
            control_rate_hz: rate_hz,
            ..EpisodeDefaults::default().0
        })
    }
}

/// State shared by the control-thread side and the worker.
#[derive(Default)]
struct Book {
    open: Option<(u32, EpisodeMeta)>,
    last_closed: Option<u32>,
    summaries: Vec<EpisodeSummary>,
    /// Kind of every episode begun, by index (a policy episode with a takeover becomes a correction).
    kinds: BTreeMap<u32, EpisodeKind>,
    alarms: Vec<(AlarmSource, Option<String>)>,
}

struct Shared {
    recorder: Arc<Recorder>,
    defaults: EpisodeDefaults,
    book: Mutex<Book>,
    /// The open episode saw a DAgger takeover (a policy episode then becomes a correction).
    takeover: AtomicBool,
    /// Start and re-record actions the worker has carried out (real clock).
    begins_done: AtomicU64,
    /// Messages the worker has handed on to the recorder (or counted as refused).
    forwarded_done: AtomicU64,
    /// Bytes of the messages waiting in the worker's queue.
    forwarded_bytes: AtomicUsize,
    /// The recorder is refusing data: the operator has been told once, until it takes data again.
    refusing: AtomicBool,
}

impl Shared {
    fn book(&self) -> std::sync::MutexGuard<'_, Book> {
        self.book.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Raise the recorder alarm on the first refusal of a run of them, clear it on the next success.
    fn note_delivery(&self, result: Result<(), Backpressure>) {
        match result {
            Ok(()) => {
                if self.refusing.swap(false, Ordering::SeqCst) {
                    self.book().alarms.push((AlarmSource::Recorder, None));
                }
            }
            Err(Backpressure::NotRecording { .. }) => {}
            // Counted by the recorder; the operator is told once per run of refusals.
            Err(e) => {
                if !self.refusing.swap(true, Ordering::SeqCst) {
                    self.book().alarms.push((AlarmSource::Recorder, Some(format!("recorder refused data: {e:?}"))));
                }
            }
        }
    }

    fn fail(&self, what: &str, e: impl std::fmt::Display) {
        tracing::error!("episode {what}: {e}");
        self.book().alarms.push((AlarmSource::Recorder, Some(format!("episode {what} failed: {e}"))));
    }

    fn begin(&self, meta: EpisodeMeta) {
        self.takeover.store(false, Ordering::SeqCst);
        match self.recorder.begin_episode(meta.clone()) {
            Ok(index) => {
                let mut book = self.book();
                book.kinds.insert(index, meta.kind);
                book.open = Some((index, meta));
            }
            Err(e) => self.fail("start", e),
        }
    }

    fn finish(&self, disposition: Disposition) {
        let Some((index, meta)) = self.book().open.take() else { return };
        match self.recorder.end_episode(disposition) {
            Ok(summary) => {
                if matches!(disposition, Disposition::Keep(_)) {
                    if meta.kind == EpisodeKind::Policy && self.takeover.load(Ordering::SeqCst) {
                        match reclassify(self.recorder.session_dir(), index, EpisodeKind::Correction) {
                            Ok(_) => {
                                self.book().kinds.insert(index, EpisodeKind::Correction);
                            }
                            Err(e) => self.fail("reclassify", e),
                        }
                    }
                    self.book().last_closed = Some(index);
                }
                self.book().summaries.push(summary);
            }
            Err(e) => self.fail("finish", e),
        }
    }

    /// A DAgger takeover in the open episode: a policy episode becomes a correction now, in its
    /// file and the session index, so a crash before it closes cannot leave it a policy episode.
    fn mark_takeover(&self, now_ns: u64) {
        let open = self.book().open.as_ref().map(|(index, meta)| (*index, meta.kind));
        let Some((index, EpisodeKind::Policy)) = open else { return };
        match self.recorder.reclassify_open(EpisodeKind::Correction, now_ns) {
            Ok(_) => {
                let mut book = self.book();
                book.kinds.insert(index, EpisodeKind::Correction);
                if let Some((_, meta)) = book.open.as_mut() {
                    meta.kind = EpisodeKind::Correction;
                }
            }
            Err(e) => self.fail("reclassify", e),
        }
    }

    fn run(&self, job: Job) {
        match job {
            Job::Action(action, now_ns) => {
                let begins = action.begins();
                self.execute(action, now_ns);
                if begins {
                    self.begins_done.fetch_add(1, Ordering::Release);
                }
            }
            Job::Takeover(now_ns) => self.mark_takeover(now_ns),
            Job::Message(msg) => {
                let bytes = msg.queued_bytes();
                self.note_delivery(self.recorder.send(msg));
                self.forwarded_bytes.fetch_sub(bytes, Ordering::AcqRel);
                self.forwarded_done.fetch_add(1, Ordering::Release);
            }
            Job::Refused(topic) => {
                self.recorder.count_refused(&topic);
                self.forwarded_done.fetch_add(1, Ordering::Release);
            }
        }
    }

    /// Carry out one action; may block on the disk.
    fn execute(&self, action: EpisodeAction, now_ns: u64) {
        match action {
            EpisodeAction::Start { kind, task, prompt, dagger_round } => {
                self.finish(Disposition::Keep(Outcome::Unlabelled));
                let meta =
                    EpisodeMeta { kind, task, prompt, dagger_round, start_time_ns: now_ns, ..self.defaults.0.clone() };
                self.begin(meta);
            }
            EpisodeAction::Stop { outcome } => self.finish(Disposition::Keep(outcome.unwrap_or(Outcome::Unlabelled))),
            EpisodeAction::Discard => self.finish(Disposition::Discard),
            EpisodeAction::Rerecord => {
                let meta = self.book().open.as_ref().map(|(_, m)| m.clone());
                self.finish(Disposition::Discard);
                if let Some(mut meta) = meta {
                    meta.start_time_ns = now_ns;
                    self.begin(meta);
                }
            }
            EpisodeAction::Label { outcome } => {
                let last = self.book().last_closed;
                match last {
                    Some(index) => match label(self.recorder.session_dir(), index, outcome) {
                        Ok(_) => {
                            let mut book = self.book();
                            if let Some(s) = book.summaries.iter_mut().find(|s| s.episode == index) {
                                s.outcome = outcome;
                            }
                        }
                        Err(e) => self.fail("label", e),
                    },
                    None => self.fail("label", "no closed episode to label"),
                }
            }
        }
    }
}

/// Disk work for the `episodes` worker.
enum Job {
    Action(EpisodeAction, u64),
    Takeover(u64),
    /// A tick's message sent while an episode was being opened: handed on after the opening.
    Message(RecordMessage),
    /// A message refused for the worker's byte budget: counted after the opening.
    Refused(String),
}

/// Records the open episode and carries out episode actions.
pub(crate) struct EpisodeRecorder {
    shared: Arc<Shared>,
    worker: Option<Sender<Job>>,
    /// Chunk-start states of outstanding policy requests, to record with their chunks.
    request_q0: BTreeMap<u64, JointVector>,
    /// Start and re-record actions handed to the worker; more than it has done: a file is opening.
    begins_sent: u64,
    /// Messages handed to the worker; the tick's messages go the same way until it has passed
    /// them all on, so they reach the recorder in order.
    forwarded_sent: u64,
    /// Virtual clock: wait for queue room instead of refusing (see [`Recorder::wait_for_room`]).
    wait_for_room: bool,
}

/// Longest a virtual-clock run waits for the recorder before a message is refused after all.
const ROOM_WAIT: std::time::Duration = std::time::Duration::from_secs(10);

/// A handle to read what the episodes came to.
#[derive(Clone)]
pub struct EpisodeLog(Arc<Shared>);

impl EpisodeLog {
    pub(crate) fn summaries(&self) -> Vec<EpisodeSummary> {
        self.0.book().summaries.clone()
    }

    /// The episode being recorded, if any: its index and metadata.
    pub fn open_episode(&self) -> Option<(u32, EpisodeMeta)> {
        self.0.book().open.clone()
    }

    /// Every closed episode of this run with its kind, oldest first (labels given later included).
    pub(crate) fn closed_episodes(&self) -> Vec<(EpisodeSummary, Option<EpisodeKind>)> {
        let book = self.0.book();
        book.summaries.iter().map(|s| (s.clone(), book.kinds.get(&s.episode).copied())).collect()
    }

    pub fn recorder(&self) -> &Arc<Recorder> {
        &self.0.recorder
    }

    /// Finish whatever is open (kept, unlabelled), e.g. when a run ends.
    pub fn close(&self) {
        self.0.finish(Disposition::Keep(Outcome::Unlabelled));
    }
}

impl EpisodeRecorder {
    /// `threaded`: run disk work on a worker thread (real clock) instead of inline (virtual clock).
    pub fn new(recorder: Recorder, defaults: EpisodeDefaults, threaded: bool) -> std::io::Result<(Self, EpisodeLog)> {
        let shared = Arc::new(Shared {
            recorder: Arc::new(recorder),
            defaults,
            book: Mutex::new(Book::default()),
            takeover: AtomicBool::new(false),
            begins_done: AtomicU64::new(0),
            forwarded_done: AtomicU64::new(0),
            forwarded_bytes: AtomicUsize::new(0),
            refusing: AtomicBool::new(false),
        });
        let worker = if threaded {
            let (tx, rx): (Sender<Job>, Receiver<Job>) = crossbeam_channel::unbounded();
            let s = shared.clone();
            std::thread::Builder::new().name("episodes".into()).spawn(move || {
                for job in rx {
                    s.run(job);
                }
            })?;
            Some(tx)
        } else {
            None
        };
        let log = EpisodeLog(shared.clone());
        let recorder = EpisodeRecorder {
            shared,
            worker,
            request_q0: BTreeMap::new(),
            begins_sent: 0,
            forwarded_sent: 0,
            wait_for_room: !threaded,
        };
        Ok((recorder, log))
    }

    /// Carry out an episode action (queued to the worker on the real clock).
    pub(crate) fn apply(&mut self, action: EpisodeAction, now_ns: u64) {
        if self.worker.is_some() && action.begins() {
            self.begins_sent += 1;
        }
        self.dispatch(Job::Action(action, now_ns));
    }

    fn dispatch(&mut self, job: Job) {
        match &self.worker {
            Some(tx) => {
                if tx.send(job).is_err() {
                    self.shared.fail("action", "the episode worker has stopped");
                }
            }
            None => self.shared.run(job),
        }
    }

    /// Alarms to raise or clear in the core this tick.
    pub(crate) fn take_alarms(&mut self) -> Vec<(AlarmSource, Option<String>)> {
        std::mem::take(&mut self.shared.book().alarms)
    }

    fn send(&mut self, msg: RecordMessage) {
        if self.opening() {
            return self.forward(msg);
        }
        if self.wait_for_room {
            self.shared.recorder.wait_for_room(msg.queued_bytes(), ROOM_WAIT);
        }
        self.shared.note_delivery(self.shared.recorder.send(msg));
    }

    /// The worker is opening an episode, or still passing on messages sent while it did.
    fn opening(&self) -> bool {
        self.shared.begins_done.load(Ordering::Acquire) < self.begins_sent
            || self.shared.forwarded_done.load(Ordering::Acquire) < self.forwarded_sent
    }

    /// Send a message through the worker, within the recorder's byte budget (never blocks).
    fn forward(&mut self, msg: RecordMessage) {
        let bytes = msg.queued_bytes();
        let waiting = self.shared.forwarded_bytes.load(Ordering::Acquire);
        let budget_bytes = self.shared.recorder.queue_budget_bytes();
        let job = if waiting + bytes > budget_bytes {
            let topic = msg.topic();
            self.shared.note_delivery(Err(Backpressure::QueueFull {
                topic: topic.clone(),
                message_bytes: bytes,
                queued_bytes: waiting,
                budget_bytes,
            }));
            Job::Refused(topic)
        } else {
            self.shared.forwarded_bytes.fetch_add(bytes, Ordering::AcqRel);
            Job::Message(msg)
        };
        self.forwarded_sent += 1;
        self.dispatch(job);
    }
}

impl TickObserver for EpisodeRecorder {
    fn observe(&mut self, report: &TickReport) {
        let out = report.output;
        if let Some(request) = &out.policy_request {
            self.request_q0.insert(request.id, request.q0);
        }
        for e in &out.events {
            if matches!(e.kind, EventKind::Takeover { .. }) && !self.shared.takeover.swap(true, Ordering::SeqCst) {
                self.dispatch(Job::Takeover(report.now_ns));
            }
        }
        if let Some(ChunkReply::Chunk(chunk)) = report.policy_reply {
            let q0 = self.request_q0.remove(&chunk.request_id).unwrap_or_default();
            let latency_ms = out
                .events
                .iter()
                .find_map(|e| match e.kind {
                    EventKind::PolicyChunkStarted { request_id, latency_ms } if request_id == chunk.request_id => {
                        Some(latency_ms)
                    }
                    _ => None,
                })
                .unwrap_or(f64::NAN);
            self.send(RecordMessage::PolicyChunk { received_ns: report.now_ns, q0, chunk: chunk.clone(), latency_ms });
        }
        // Old requests never answered must not pile up.
        while self.request_q0.len() > 16 {
            self.request_q0.pop_first();
        }
        for (side, pose) in &report.new_trackers {
            self.send(RecordMessage::Tracker { side: *side, pose: pose.clone() });
        }
        for (side, sample) in &report.new_gloves {
            self.send(RecordMessage::Glove { side: *side, sample: sample.clone() });
        }
        for (name, image) in &report.new_images {
            self.send(RecordMessage::Camera { name: name.clone(), image: image.clone() });
        }
        for e in &out.events {
            self.send(RecordMessage::Event(e.clone()));
        }
        if let Some(frame) = &out.frame {
            self.send(RecordMessage::Tick { frame: frame.clone(), latency: out.latency });
        }
    }
}

#[cfg(test)]
mod tests;
