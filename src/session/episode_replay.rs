//! `dexloop replay`: feed a recorded episode back through the session engine on the virtual clock.
//! The recorded tracker, glove and robot samples become devices, the recorded operator requests are
//! scheduled at their ticks, and the recorded chunks answer the policy's requests. A deterministic
//! core then reproduces the recorded executed commands exactly, when the episode starts with the
//! core in hold (every episode of a fresh session does).

use super::collector::FrameCollector;
use super::control_loop::{ControlLoop, LoopCommand};
use super::rig::DeviceSet;
use super::station::LoadedRig;
use crate::clock::{Clock, VirtualClock};
use crate::config::SessionConfig;
use crate::control::{ChunkReply, ChunkRequest, ControlCore, PolicyChunk, PolicySource};
use crate::devices::{GloveSample, Gloves, Robot, RobotState, Stamped, TrackerPose, WristTrackers};
use crate::layout::{JointVector, Side};
use crate::record::inputs::{RecordedInputs, read_inputs};
use crate::retarget::Retargeter;
use anyhow::Context;
use serde::Serialize;
use std::collections::VecDeque;
use std::path::Path;
use std::sync::Arc;

/// The newest sample captured at or before `now_ns`.
fn latest_at<T: Clone>(samples: &[Stamped<T>], now_ns: u64) -> Option<Stamped<T>> {
    let n = samples.partition_point(|s| s.capture_ns <= now_ns);
    n.checked_sub(1).map(|i| samples[i].clone())
}

struct ReplayTrackers([Vec<Stamped<TrackerPose>>; 2]);
struct ReplayGloves([Vec<Stamped<GloveSample>>; 2]);
/// The recorded measured states; commands are not acted on (the recording already says what the
/// robot did).
struct ReplayRobot(Vec<Stamped<JointVector>>);

impl WristTrackers for ReplayTrackers {
    fn latest(&mut self, side: Side, now_ns: u64) -> Option<Stamped<TrackerPose>> {
        latest_at(&self.0[side.index()], now_ns)
    }
}

impl Gloves for ReplayGloves {
    fn latest(&mut self, side: Side, now_ns: u64) -> Option<Stamped<GloveSample>> {
        latest_at(&self.0[side.index()], now_ns)
    }
}

impl Robot for ReplayRobot {
    fn state(&mut self, now_ns: u64) -> Option<Stamped<RobotState>> {
        latest_at(&self.0, now_ns)
            .map(|s| Stamped::new(s.capture_ns, RobotState { q: s.value, estop: false, fault: None }))
    }

    fn send_command(&mut self, _q: &JointVector, _now_ns: u64) {}
}

/// Answers each request with the recorded chunk of the same id, at the time it arrived.
struct ReplayPolicy {
    chunks: Vec<(u64, PolicyChunk)>,
    pending: VecDeque<(u64, PolicyChunk)>,
}

impl PolicySource for ReplayPolicy {
    fn request(&mut self, request: ChunkRequest) {
        if let Some(c) = self.chunks.iter().find(|(_, c)| c.request_id == request.id) {
            self.pending.push_back(c.clone());
        }
    }

    fn poll(&mut self, now_ns: u64) -> Option<ChunkReply> {
        match self.pending.front() {
            Some((at, _)) if *at <= now_ns => self.pending.pop_front().map(|(_, c)| ChunkReply::Chunk(c)),
            _ => None,
        }
    }

    fn describe(&self) -> String {
        "replay".into()
    }

    fn wait_reply(&mut self, now_ns: u64, _timeout: std::time::Duration) -> Option<ChunkReply> {
        self.poll(now_ns)
    }
}

/// How a replay compared with its recording.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ReplayReport {
    pub recorded_frames: usize,
    pub replayed_frames: usize,
    /// Frames whose executed command is bit-identical to the recording.
    pub identical_frames: usize,
    pub max_executed_diff_rad: f64,
    pub first_divergence_tick: Option<u64>,
    pub identical: bool,
}

/// Replay an episode file on `rig` with `session` settings.
pub fn replay(path: &Path, rig: &LoadedRig, session: &SessionConfig) -> anyhow::Result<ReplayReport> {
    let inputs = read_inputs(path).with_context(|| format!("reading {}", path.display()))?;
    let RecordedInputs { frames, trackers, gloves, requests, chunks } = inputs;
    let first = frames.first().ok_or_else(|| anyhow::anyhow!("{} has no frames to replay", path.display()))?;
    let start_ns = first.time_ns;
    let measured: Vec<Stamped<JointVector>> = frames.iter().filter_map(|f| f.measured.clone()).collect();
    let devices = DeviceSet {
        trackers: Box::new(ReplayTrackers(trackers)),
        gloves: Box::new(ReplayGloves(gloves)),
        robot: Box::new(ReplayRobot(measured)),
        cameras: Vec::new(),
        sim: None,
        status: Vec::new(),
        glove_link: None,
    };
    let retarget = Retargeter::from_rig(&rig.config, &rig.dir)?;
    let clock: Arc<dyn Clock> = Arc::new(VirtualClock::starting_at(start_ns));
    let core = ControlCore::new(session.clone(), retarget);
    let mut control_loop =
        ControlLoop::new(core, devices, clock).with_policy(Box::new(ReplayPolicy { chunks, pending: VecDeque::new() }));
    for (at, request) in requests {
        control_loop.schedule(at.saturating_sub(start_ns), LoopCommand::Control(request));
    }
    let (collector, collected) = FrameCollector::new();
    control_loop.add_observer(Box::new(collector));
    let period = session.control.period_ns();
    control_loop.run_for(Some(frames.len() as u64 * period));
    let replayed = collected.lock().map_err(|_| anyhow::anyhow!("replay collector poisoned"))?.frames.clone();

    let mut identical = 0;
    let mut max_diff = 0.0f64;
    let mut first_divergence = None;
    for (rec, rep) in frames.iter().zip(&replayed) {
        if rec.executed == rep.executed {
            identical += 1;
        } else {
            first_divergence.get_or_insert(rec.tick);
            max_diff = max_diff.max(rec.executed.max_abs_diff(&rep.executed));
        }
    }
    Ok(ReplayReport {
        recorded_frames: frames.len(),
        replayed_frames: replayed.len(),
        identical_frames: identical,
        max_executed_diff_rad: max_diff,
        first_divergence_tick: first_divergence,
        identical: identical == frames.len() && replayed.len() == frames.len(),
    })
}
