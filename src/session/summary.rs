//! The headless run summary: frames, mode changes, alarms, the largest per-frame command step and a
//! fingerprint of the executed-command stream (for replay and determinism checks).

use super::observer::{TickObserver, TickReport};
use crate::clock::ns_to_secs;
use crate::control::{EventKind, Mode};
use crate::layout::JointVector;
use serde::Serialize;
use std::sync::{Arc, Mutex};

/// One mode change, for the summary.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ModeChange {
    pub t_s: f64,
    pub from: Mode,
    pub to: Mode,
    pub reason: String,
}

/// One alarm, for the summary.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct AlarmRecord {
    pub t_s: f64,
    pub source: String,
    pub message: String,
}

/// One DAgger takeover, for the summary.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct TakeoverRecord {
    pub t_s: f64,
    pub aligned: bool,
    pub max_error_rad: f64,
}

/// Everything a headless run reports.
#[derive(Clone, Debug, Serialize, Default, PartialEq)]
pub struct RunSummary {
    pub frames: u64,
    pub duration_s: f64,
    pub final_mode: Option<Mode>,
    pub mode_changes: Vec<ModeChange>,
    pub alarms: Vec<AlarmRecord>,
    pub alarms_cleared: Vec<AlarmRecord>,
    pub refused: Vec<AlarmRecord>,
    /// Largest change of any executed joint command between consecutive frames (rad).
    pub max_command_step_rad: f64,
    /// Largest change of any requested (pre-safety) joint command between consecutive frames (rad).
    pub max_requested_step_rad: f64,
    pub rate_limited_frames: u64,
    pub non_finite_rejections: u64,
    pub teleop_frames: u64,
    pub policy_frames: u64,
    pub policy_chunks: u64,
    pub policy_faults: u64,
    pub rollbacks: u64,
    pub takeovers: Vec<TakeoverRecord>,
    /// FNV-1a 64 of the executed commands' little-endian bytes, in order.
    pub command_fingerprint: String,
    /// Episodes recorded during the run.
    pub recordings: Vec<crate::record::EpisodeSummary>,
    /// The scenario's marker task on the physics rig, judged from the marker alone.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub marker_task: Option<crate::physics::MarkerOutcome>,
}

/// Collects a [`RunSummary`] (and optionally the raw executed-command log) from ticks.
pub(crate) struct SummaryObserver {
    shared: Arc<Mutex<RunSummary>>,
    start_ns: u64,
    last_executed: Option<JointVector>,
    last_requested: Option<JointVector>,
    fnv: u64,
    log: Option<Arc<Mutex<Vec<u8>>>>,
}

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

impl SummaryObserver {
    pub fn new(start_ns: u64) -> (Self, Arc<Mutex<RunSummary>>) {
        let shared = Arc::new(Mutex::new(RunSummary::default()));
        let obs = SummaryObserver {
            shared: shared.clone(),
            start_ns,
            last_executed: None,
            last_requested: None,
            fnv: FNV_OFFSET,
            log: None,
        };
        (obs, shared)
    }

    /// Also keep every executed command's bytes.
    pub(crate) fn with_command_log(mut self, log: Arc<Mutex<Vec<u8>>>) -> Self {
        self.log = Some(log);
        self
    }
}

impl TickObserver for SummaryObserver {
    fn observe(&mut self, report: &TickReport) {
        // Microsecond resolution keeps the JSON readable.
        let t_s = (ns_to_secs(report.now_ns.saturating_sub(self.start_ns)) * 1e6).round() / 1e6;
        let mut s = self.shared.lock().unwrap_or_else(|p| p.into_inner());
        for e in &report.output.events {
            match &e.kind {
                EventKind::ModeChanged { from, to, reason } => {
                    s.mode_changes.push(ModeChange { t_s, from: *from, to: *to, reason: reason.clone() })
                }
                EventKind::Alarm { source, message } => {
                    s.alarms.push(AlarmRecord { t_s, source: source.name().into(), message: message.clone() })
                }
                EventKind::AlarmCleared { source } => {
                    s.alarms_cleared.push(AlarmRecord { t_s, source: source.name().into(), message: String::new() })
                }
                EventKind::Refused { request, reason } => {
                    s.refused.push(AlarmRecord { t_s, source: request.clone(), message: reason.clone() })
                }
                EventKind::PolicyChunkStarted { .. } => s.policy_chunks += 1,
                EventKind::PolicyFault { .. } => s.policy_faults += 1,
                EventKind::RollbackStarted { .. } => s.rollbacks += 1,
                EventKind::Takeover { aligned, max_error_rad, .. } => {
                    s.takeovers.push(TakeoverRecord { t_s, aligned: *aligned, max_error_rad: *max_error_rad })
                }
                EventKind::PolicyRequested { .. }
                | EventKind::RollbackReached { .. }
                | EventKind::BlendComplete
                | EventKind::Requested { .. } => {}
            }
        }
        let Some(frame) = &report.output.frame else {
            return;
        };
        s.frames += 1;
        s.duration_s = t_s;
        s.final_mode = Some(frame.mode);
        match frame.mode {
            Mode::Teleop => s.teleop_frames += 1,
            Mode::Policy => s.policy_frames += 1,
            _ => {}
        }
        if frame.safety.rate_limited_joints > 0 {
            s.rate_limited_frames += 1;
        }
        if frame.safety.rejected_non_finite {
            s.non_finite_rejections += 1;
        }
        if let Some(prev) = &self.last_executed {
            s.max_command_step_rad = s.max_command_step_rad.max(frame.executed.max_abs_diff(prev));
        }
        if let Some(prev) = &self.last_requested
            && frame.requested.is_finite()
        {
            s.max_requested_step_rad = s.max_requested_step_rad.max(frame.requested.max_abs_diff(prev));
        }
        self.last_executed = Some(frame.executed);
        if frame.requested.is_finite() {
            self.last_requested = Some(frame.requested);
        }
        let bytes = frame.executed.to_le_bytes();
        for b in &bytes {
            self.fnv = (self.fnv ^ *b as u64).wrapping_mul(FNV_PRIME);
        }
        s.command_fingerprint = format!("{:016x}", self.fnv);
        if let Some(log) = &self.log {
            log.lock().unwrap_or_else(|p| p.into_inner()).extend_from_slice(&bytes);
        }
    }
}
