//! The live state a console shows, published by an observer on the control thread after every
//! tick into a latest-value slot. Building it only copies what the tick produced (images are
//! shared, not copied) and never touches the disk.

use super::device_health::{DeviceHealthMonitor, DeviceRow};
use crate::clock::{ns_to_secs, secs_to_ns};
use crate::config::RigConfig;
use crate::control::{AlarmSource, EventKind, Frame, Mode};
use crate::devices::slot::LatestSlot;
use crate::devices::{Image, Stamped};
use crate::record::{EpisodeKind, Outcome};
use crate::session::episodes::EpisodeLog;
use crate::session::observer::{TickObserver, TickReport};
use crate::session::station::Station;
use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::Arc;

/// Head-camera thumbnails kept for the rollback timeline: one every this many seconds.
const THUMBNAIL_EVERY_S: f64 = 0.25;
/// Recent events listed for the operator.
const RECENT_EVENTS: usize = 8;

/// One head-camera frame in the rollback window.
#[derive(Clone, Debug, PartialEq)]
pub struct Thumbnail {
    pub capture_ns: u64,
    pub image: Image,
}

/// The episode being recorded.
#[derive(Clone, Debug, PartialEq)]
pub struct OpenEpisode {
    pub index: u32,
    pub kind: EpisodeKind,
    pub task: String,
    pub prompt: String,
    pub dagger_round: u32,
    pub started_ns: u64,
}

#[cfg(test)]
impl OpenEpisode {
    pub(crate) fn example() -> Self {
        OpenEpisode {
            index: 0,
            kind: EpisodeKind::Demonstration,
            task: "sim".into(),
            prompt: String::new(),
            dagger_round: 0,
            started_ns: 0,
        }
    }
}

/// What the recorder is doing.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RecordingStatus {
    pub session_dir: PathBuf,
    pub file: Option<PathBuf>,
    pub bytes: u64,
    pub frames: u64,
    /// Refused messages of the open (or last) episode.
    pub dropped: u64,
    pub error: Option<String>,
}

/// One closed episode of the session list.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeRow {
    pub index: u32,
    pub kind: Option<EpisodeKind>,
    pub outcome: Outcome,
    pub frames: u64,
    pub duration_s: f64,
    pub dropped: u64,
}

/// Everything the console draws, as of one tick.
#[derive(Clone, Debug, PartialEq)]
pub struct LiveSnapshot {
    pub now_ns: u64,
    /// Seconds since the session started.
    pub elapsed_s: f64,
    pub mode: Mode,
    pub alarms: Vec<(AlarmSource, String)>,
    pub frame: Option<Frame>,
    pub rollback_window_s: f64,
    /// How far back the rollback buffer reaches now (s).
    pub rollback_span_s: f64,
    /// Where the last rollback went (capture time), until the next one.
    pub rollback_point_ns: Option<u64>,
    pub thumbnails: Vec<Thumbnail>,
    pub cameras: Vec<(String, Option<Stamped<Image>>)>,
    pub devices: Vec<DeviceRow>,
    pub open_episode: Option<OpenEpisode>,
    pub recording: RecordingStatus,
    pub episodes: Vec<EpisodeRow>,
    /// The last takeover: aligned, and the largest joint error then (rad).
    pub last_takeover: Option<(bool, f64)>,
    pub recent_events: Vec<String>,
    pub policy_chunks: u64,
    pub policy_timing: PolicyTimingView,
}

/// What the console shows of the policy's latency budget.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PolicyTimingView {
    /// `sync`, `async` or `rtc`.
    pub execution: &'static str,
    /// The last request-to-reply turnaround and the 95th percentile of the recent ones (ms).
    pub last_turnaround_ms: Option<f64>,
    pub p95_turnaround_ms: Option<f64>,
    /// Policy-mode ticks the robot held, this session.
    pub hold_ticks: u64,
    /// Frames the last spliced chunk dropped (async, rtc).
    pub last_dropped_frames: Option<u32>,
}

/// Turnarounds the console's percentile is taken over.
const RECENT_TURNAROUNDS: usize = 32;

impl LiveSnapshot {
    /// A snapshot of nothing (before a first tick), for tests and placeholders.
    pub fn empty() -> Self {
        LiveSnapshot {
            now_ns: 0,
            elapsed_s: 0.0,
            mode: Mode::Hold,
            alarms: Vec::new(),
            frame: None,
            rollback_window_s: 0.0,
            rollback_span_s: 0.0,
            rollback_point_ns: None,
            thumbnails: Vec::new(),
            cameras: Vec::new(),
            devices: Vec::new(),
            open_episode: None,
            recording: RecordingStatus::default(),
            episodes: Vec::new(),
            last_takeover: None,
            recent_events: Vec::new(),
            policy_chunks: 0,
            policy_timing: PolicyTimingView::default(),
        }
    }
}

/// A line for the operator about an event worth seeing.
fn describe(kind: &EventKind) -> Option<String> {
    Some(match kind {
        EventKind::ModeChanged { from, to, reason } => format!("{} -> {}: {reason}", from.name(), to.name()),
        EventKind::Alarm { source, message } => format!("alarm {}: {message}", source.name()),
        EventKind::AlarmCleared { source } => format!("alarm {} cleared", source.name()),
        EventKind::PolicyFault { message, .. } => format!("policy fault: {message}"),
        EventKind::Refused { request, reason } => format!("refused {request}: {reason}"),
        EventKind::RollbackStarted { offset_s, .. } => format!("rolling back {offset_s:.2} s"),
        EventKind::RollbackReached { .. } => "rollback point reached".into(),
        EventKind::Takeover { aligned, max_error_rad, .. } => {
            format!("takeover ({}, max error {max_error_rad:.3} rad)", if *aligned { "aligned" } else { "NOT aligned" })
        }
        EventKind::BlendComplete => "blend complete".into(),
        EventKind::PolicyRequested { .. } | EventKind::PolicyChunkStarted { .. } | EventKind::Requested { .. } => {
            return None;
        }
    })
}

/// Builds and publishes the snapshot every tick.
pub(super) struct SnapshotObserver {
    slot: LatestSlot<Arc<LiveSnapshot>>,
    log: EpisodeLog,
    devices: DeviceHealthMonitor,
    camera_names: Vec<String>,
    head_camera: Option<String>,
    start_ns: u64,
    cameras: Vec<Option<Stamped<Image>>>,
    thumbnails: VecDeque<Thumbnail>,
    rollback_point_ns: Option<u64>,
    last_takeover: Option<(bool, f64)>,
    recent_events: VecDeque<String>,
    policy_chunks: u64,
    policy_timing: PolicyTimingView,
    turnarounds: VecDeque<f64>,
}

impl SnapshotObserver {
    pub(super) fn new(
        rig: &RigConfig,
        station: &Station,
        log: EpisodeLog,
        slot: LatestSlot<Arc<LiveSnapshot>>,
    ) -> Self {
        let camera_names: Vec<String> = rig.cameras.iter().map(|c| c.name.clone()).collect();
        // The timeline shows the head camera, or the first one a rig without a head camera has.
        let head_camera = camera_names.iter().find(|n| n.as_str() == "head").or_else(|| camera_names.first()).cloned();
        let control = &station.control_loop.core.config().control;
        SnapshotObserver {
            slot,
            log,
            devices: DeviceHealthMonitor::new(rig, control, station.device_status.clone()),
            cameras: vec![None; camera_names.len()],
            camera_names,
            head_camera,
            start_ns: station.control_loop.start_ns(),
            thumbnails: VecDeque::new(),
            rollback_point_ns: None,
            last_takeover: None,
            recent_events: VecDeque::new(),
            policy_chunks: 0,
            policy_timing: PolicyTimingView {
                execution: station.control_loop.core.config().policy.execution.name(),
                ..PolicyTimingView::default()
            },
            turnarounds: VecDeque::new(),
        }
    }

    fn note_latency(&mut self, report: &TickReport) {
        let p = &report.output.latency.policy;
        let view = &mut self.policy_timing;
        view.hold_ticks += u64::from(p.hold);
        if p.dropped_frames.is_some() {
            view.last_dropped_frames = p.dropped_frames;
        }
        if let Some(t) = p.turnaround_ms {
            view.last_turnaround_ms = Some(t);
            self.turnarounds.push_back(t);
            if self.turnarounds.len() > RECENT_TURNAROUNDS {
                self.turnarounds.pop_front();
            }
            let mut sorted: Vec<f64> = self.turnarounds.iter().copied().collect();
            sorted.sort_by(f64::total_cmp);
            view.p95_turnaround_ms = Some(crate::session::jitter::quantile(&sorted, 0.95));
        }
    }

    fn keep_thumbnail(&mut self, image: &Stamped<Image>, window_s: f64) {
        let due =
            self.thumbnails.back().is_none_or(|t| image.capture_ns >= t.capture_ns + secs_to_ns(THUMBNAIL_EVERY_S));
        if due {
            self.thumbnails.push_back(Thumbnail { capture_ns: image.capture_ns, image: image.value.clone() });
        }
        let oldest = image.capture_ns.saturating_sub(secs_to_ns(window_s));
        while self.thumbnails.front().is_some_and(|t| t.capture_ns < oldest) {
            self.thumbnails.pop_front();
        }
    }

    fn recording_status(&self) -> RecordingStatus {
        let stats = self.log.recorder().stats();
        RecordingStatus {
            session_dir: self.log.recorder().session_dir().to_path_buf(),
            file: stats.file,
            bytes: stats.bytes_written,
            frames: stats.frames,
            dropped: stats.dropped.values().sum(),
            error: stats.writer_error.or(stats.last_encode_error),
        }
    }
}

impl TickObserver for SnapshotObserver {
    fn observe(&mut self, report: &TickReport) {
        let core = report.core;
        let window_s = core.config().dagger.rollback_window_s;
        for (name, image) in &report.new_images {
            if let Some(i) = self.camera_names.iter().position(|n| n == name) {
                self.cameras[i] = Some(image.clone());
            }
            if self.head_camera.as_ref() == Some(name) {
                self.keep_thumbnail(image, window_s);
            }
        }
        for event in &report.output.events {
            match &event.kind {
                EventKind::RollbackStarted { point_ns, .. } => self.rollback_point_ns = Some(*point_ns),
                EventKind::Takeover { aligned, max_error_rad, .. } => {
                    self.last_takeover = Some((*aligned, *max_error_rad))
                }
                EventKind::PolicyChunkStarted { .. } => self.policy_chunks += 1,
                _ => {}
            }
            if let Some(line) = describe(&event.kind) {
                self.recent_events.push_back(line);
                if self.recent_events.len() > RECENT_EVENTS {
                    self.recent_events.pop_front();
                }
            }
        }
        self.note_latency(report);
        let devices = self.devices.observe(report, &self.camera_names);
        let open_episode = self.log.open_episode().map(|(index, meta)| OpenEpisode {
            index,
            kind: meta.kind,
            task: meta.task,
            prompt: meta.prompt,
            dagger_round: meta.dagger_round,
            started_ns: meta.start_time_ns,
        });
        let episodes = self
            .log
            .closed_episodes()
            .into_iter()
            .map(|(s, kind)| EpisodeRow {
                index: s.episode,
                kind,
                outcome: s.outcome,
                frames: s.frames,
                duration_s: s.duration_s,
                dropped: s.dropped,
            })
            .collect();
        let snapshot = LiveSnapshot {
            now_ns: report.now_ns,
            elapsed_s: ns_to_secs(report.now_ns.saturating_sub(self.start_ns)),
            mode: core.mode(),
            alarms: core.active_alarms().iter().map(|(s, m)| (*s, m.clone())).collect(),
            frame: report.output.frame.clone(),
            rollback_window_s: window_s,
            rollback_span_s: core.rollback_buffer().span_s(),
            rollback_point_ns: self.rollback_point_ns,
            thumbnails: self.thumbnails.iter().cloned().collect(),
            cameras: self.camera_names.iter().cloned().zip(self.cameras.iter().cloned()).collect(),
            devices,
            open_episode,
            recording: self.recording_status(),
            episodes,
            last_takeover: self.last_takeover,
            recent_events: self.recent_events.iter().cloned().collect(),
            policy_chunks: self.policy_chunks,
            policy_timing: self.policy_timing.clone(),
        };
        self.slot.put(Arc::new(snapshot));
    }
}
