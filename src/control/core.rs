//! The control core: a pure, deterministic `step(inputs, now) -> output`, run once per 30 Hz tick.
//! All I/O (devices, policy server, recorder, UI) lives outside; the core only sees the latest
//! stamped samples and the operator's requests, and returns the command plus what happened.
//!
//! Modes: hold, teleop, policy, rollback, blend (DAgger takeover, then teleop) and e-stop. The safety
//! stage is always last.

use super::alarms::Alarms;
use super::alignment::{Alignment, align};
use super::chunks::ChunkExecutor;
use super::events::{AlarmSource, ControlEvent, EventKind, Mode};
use super::latency::{TickLatency, age_ms};
use super::policy_source::{ChunkReply, ChunkRequest};
use super::request::ControlRequest;
use super::rollback::{BufferedFrame, RollbackBuffer, interpolated_path};
use super::safety::{SafetyReport, SafetyStage};
use super::teleop::{OperatorInput, ReadContext};
use crate::clock::{ns_to_secs, secs_to_ns};
use crate::config::{RollbackMethod, SessionConfig};
use crate::devices::{GloveSample, RobotState, Stamped, TrackerPose};
use crate::layout::JointVector;
use crate::retarget::Retargeter;
use std::collections::BTreeMap;

/// Everything the core reads in one tick.
#[derive(Clone, Debug, Default)]
pub struct ControlInputs {
    pub robot: Option<Stamped<RobotState>>,
    /// Indexed by [`crate::layout::Side::index`].
    pub trackers: [Option<Stamped<TrackerPose>>; 2],
    pub gloves: [Option<Stamped<GloveSample>>; 2],
    pub requests: Vec<ControlRequest>,
    pub policy_reply: Option<ChunkReply>,
    /// Alarms raised (`Some(message)`) or cleared (`None`) by parts outside the core, such as the
    /// recorder; the core keeps the one list of alarms.
    pub external_alarms: Vec<(AlarmSource, Option<String>)>,
}

/// One recorded control frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub tick: u64,
    pub time_ns: u64,
    pub mode: Mode,
    /// Measured robot state and its capture time, if fresh.
    pub measured: Option<Stamped<JointVector>>,
    /// Command before the safety stage.
    pub requested: JointVector,
    /// Command sent to the robot.
    pub executed: JointVector,
    /// The live operator command: what the operator's gloves and trackers ask for right now (never the
    /// blended command). Blocks without live input repeat the last value; see `operator_live`.
    pub operator: JointVector,
    /// Which blocks of `operator` come from live input, in [`crate::layout::Block::ALL`] order.
    pub operator_live: [bool; 4],
    /// The operator, not the policy, drives this frame (teleop or takeover blend).
    pub intervention: bool,
    pub safety: SafetyReport,
    /// Policy request id and frame index when a chunk frame was executed.
    pub policy_frame: Option<(u64, usize)>,
    /// Operator hand versus the robot's held hand.
    pub alignment: Alignment,
    /// Takeover blend fraction while a blend runs.
    pub blend_alpha: Option<f64>,
}

/// What one tick produces.
#[derive(Clone, Debug)]
pub struct StepOutput {
    /// The command for the robot; `None` until a first robot state has been seen.
    pub command: Option<JointVector>,
    pub frame: Option<Frame>,
    pub events: Vec<ControlEvent>,
    /// A chunk the engine must ask the policy source for.
    pub policy_request: Option<ChunkRequest>,
    /// Where the time went this tick (the engine adds the camera frames' age to a query).
    pub latency: TickLatency,
}

/// A rollback in progress: the path back and the point it ends at.
#[derive(Clone, Debug)]
struct RollbackRun {
    path: Vec<JointVector>,
    next: usize,
    point_ns: u64,
}

/// The deterministic control core.
pub struct ControlCore {
    config: SessionConfig,
    retarget: Retargeter,
    safety: SafetyStage,
    mode: Mode,
    operator: OperatorInput,
    chunks: ChunkExecutor,
    alarms: Alarms,
    buffer: RollbackBuffer,
    rollback: Option<RollbackRun>,
    /// The point the last rollback reached, until a takeover uses it.
    rollback_point_ns: Option<u64>,
    /// Control resumes (e-stop released, robot state back): seed the safety stage from the
    /// measured state at the next fresh one, not from the command held meanwhile.
    reseed: bool,
    tick: u64,
}

impl ControlCore {
    pub fn new(config: SessionConfig, retarget: Retargeter) -> Self {
        let safety =
            SafetyStage::new(retarget.joint_limits(), config.safety.max_step_rad, config.safety.max_tracking_error_rad);
        ControlCore {
            chunks: ChunkExecutor::new(config.chunk, config.policy, config.control.period_ns()),
            buffer: RollbackBuffer::new(secs_to_ns(config.dagger.rollback_window_s)),
            config,
            retarget,
            safety,
            mode: Mode::Hold,
            operator: OperatorInput::default(),
            alarms: Alarms::default(),
            rollback: None,
            rollback_point_ns: None,
            reseed: false,
            tick: 0,
        }
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn config(&self) -> &SessionConfig {
        &self.config
    }

    pub fn retargeter(&self) -> &Retargeter {
        &self.retarget
    }

    /// Alarms that are active now, by source.
    pub(crate) fn active_alarms(&self) -> &BTreeMap<AlarmSource, String> {
        self.alarms.active()
    }

    /// The last executed command, if any.
    pub(crate) fn last_command(&self) -> Option<JointVector> {
        self.safety.last().copied()
    }

    /// The rollback window as it stands.
    pub(crate) fn rollback_buffer(&self) -> &RollbackBuffer {
        &self.buffer
    }

    /// Run one tick.
    pub fn step(&mut self, inputs: &ControlInputs, now_ns: u64) -> StepOutput {
        let mut events = Vec::new();
        let tick = self.tick;
        self.tick += 1;

        let mut latency = TickLatency {
            glove_age_ms: inputs.gloves.each_ref().map(|g| age_ms(g.as_ref(), now_ns)),
            tracker_age_ms: inputs.trackers.each_ref().map(|t| age_ms(t.as_ref(), now_ns)),
            robot_age_ms: age_ms(inputs.robot.as_ref(), now_ns),
            ..Default::default()
        };
        let robot = self.fresh_robot_state(inputs, now_ns, &mut events);
        match &robot {
            Some(state) if self.reseed || self.safety.last().is_none() => {
                self.safety.reset_to(&state.value.q);
                self.reseed = false;
            }
            Some(_) => {}
            None if self.safety.last().is_none() => {
                return StepOutput { command: None, frame: None, events, policy_request: None, latency };
            }
            None => self.reseed = true,
        }
        let held = self.safety.last().copied().unwrap_or_default();

        for (source, message) in &inputs.external_alarms {
            match message {
                Some(m) => self.alarms.raise(*source, m, now_ns, &mut events),
                None => self.alarms.clear(*source, now_ns, &mut events),
            }
        }
        for request in &inputs.requests {
            // Every request is recorded, so a recording can be replayed through the core.
            events.push(ControlEvent { time_ns: now_ns, kind: EventKind::Requested { request: request.clone() } });
            self.handle_request(request, robot.is_some(), &held, now_ns, &mut events);
        }
        if robot.is_none() && !matches!(self.mode, Mode::EStop | Mode::Hold) {
            self.set_mode(Mode::Hold, "robot state missing or stale", now_ns, &mut events);
        }
        if robot.as_ref().is_some_and(|s| s.value.estop) && self.mode != Mode::EStop {
            self.set_mode(Mode::EStop, "robot reported e-stop", now_ns, &mut events);
        }

        let ctx = ReadContext {
            config: &self.config.control,
            held: &held,
            in_control: self.mode.operator_in_control(),
            now_ns,
        };
        let operator = self.operator.read(
            &mut self.retarget,
            &inputs.gloves,
            &inputs.trackers,
            &ctx,
            &mut self.alarms,
            &mut events,
        );
        let alignment = align(&operator.q, &held, operator.hand_live(), self.config.dagger.align_threshold_rad);

        let mut policy_request = None;
        let mut policy_frame = None;
        let requested = match self.mode {
            Mode::Hold | Mode::EStop => held,
            Mode::Teleop | Mode::Blend => self.operator.command(&operator, &held, now_ns),
            Mode::Rollback => self.rollback_command(&held, now_ns, &mut events),
            Mode::Policy => {
                let q0 = robot.as_ref().map(|s| &s.value.q);
                let reply = inputs.policy_reply.as_ref();
                let step = self.chunks.step(reply, q0, &held, now_ns, &mut self.alarms, &mut events);
                policy_request = step.request;
                policy_frame = step.frame;
                latency.policy = step.timing;
                step.command.unwrap_or(held)
            }
        };
        if self.mode != Mode::Policy
            && let Some(reply) = &inputs.policy_reply
        {
            // A reply that arrives after the policy lost control is dropped, never executed.
            let kind = EventKind::PolicyFault {
                request_id: reply.request_id(),
                message: "reply arrived outside policy mode; discarded".into(),
            };
            events.push(ControlEvent { time_ns: now_ns, kind });
        }
        let blend_alpha = if self.mode == Mode::Blend { self.operator.blend_alpha(now_ns) } else { None };
        if self.mode == Mode::Blend && blend_alpha.is_none() {
            events.push(ControlEvent { time_ns: now_ns, kind: EventKind::BlendComplete });
            self.set_mode(Mode::Teleop, "takeover blend complete", now_ns, &mut events);
        }

        let measured = robot.as_ref().map(|s| &s.value.q);
        let (executed, safety) = if self.mode == Mode::EStop {
            (held, SafetyReport::default())
        } else {
            self.safety.apply(&requested, measured)
        };
        if safety.rejected_non_finite {
            self.alarms.raise(AlarmSource::Safety, "non-finite command rejected; holding", now_ns, &mut events);
        }
        if let Some(state) = &robot
            && self.mode != Mode::Rollback
        {
            self.buffer.push(BufferedFrame { time_ns: now_ns, measured: state.value.q, executed });
        }

        let frame = Frame {
            tick,
            time_ns: now_ns,
            mode: self.mode,
            measured: robot.as_ref().map(|s| Stamped::new(s.capture_ns, s.value.q)),
            requested,
            executed,
            operator: operator.q,
            operator_live: operator.live,
            intervention: self.mode.operator_in_control(),
            safety,
            policy_frame,
            alignment,
            blend_alpha,
        };
        StepOutput { command: Some(executed), frame: Some(frame), events, policy_request, latency }
    }

    fn set_mode(&mut self, to: Mode, reason: &str, now_ns: u64, events: &mut Vec<ControlEvent>) {
        if self.mode == to {
            return;
        }
        let from = self.mode;
        self.mode = to;
        if from.operator_in_control() && !to.operator_in_control() {
            self.operator.release(&mut self.retarget);
        }
        if from == Mode::Rollback {
            self.rollback = None;
        }
        if to == Mode::Policy {
            self.chunks.restart(now_ns);
        }
        events.push(ControlEvent { time_ns: now_ns, kind: EventKind::ModeChanged { from, to, reason: reason.into() } });
    }

    fn refuse(request: &ControlRequest, reason: &str, now_ns: u64, events: &mut Vec<ControlEvent>) {
        let kind = EventKind::Refused { request: format!("{request:?}"), reason: reason.into() };
        events.push(ControlEvent { time_ns: now_ns, kind });
    }

    fn fresh_robot_state(
        &mut self,
        inputs: &ControlInputs,
        now_ns: u64,
        events: &mut Vec<ControlEvent>,
    ) -> Option<Stamped<RobotState>> {
        let stale_ns = secs_to_ns(self.config.control.robot_stale_s);
        let problem = match &inputs.robot {
            None => Some("no robot state".to_string()),
            Some(s) if !s.value.q.is_finite() => Some("robot state has non-finite values".to_string()),
            Some(s) if s.age_ns(now_ns) > stale_ns => {
                Some(format!("robot state stale ({:.0} ms old)", ns_to_secs(s.age_ns(now_ns)) * 1e3))
            }
            Some(_) => None,
        };
        match (problem, &inputs.robot) {
            (None, Some(state)) => {
                match &state.value.fault {
                    Some(fault) => {
                        self.alarms.raise(AlarmSource::Robot, &format!("robot fault: {fault}"), now_ns, events)
                    }
                    None => self.alarms.clear(AlarmSource::Robot, now_ns, events),
                }
                Some(state.clone())
            }
            (problem, _) => {
                self.alarms.raise(AlarmSource::Robot, problem.as_deref().unwrap_or("no robot state"), now_ns, events);
                None
            }
        }
    }

    fn handle_request(
        &mut self,
        request: &ControlRequest,
        robot_fresh: bool,
        held: &JointVector,
        now_ns: u64,
        events: &mut Vec<ControlEvent>,
    ) {
        match request {
            ControlRequest::EStop => self.set_mode(Mode::EStop, "operator e-stop", now_ns, events),
            ControlRequest::ReleaseEStop if self.mode == Mode::EStop => {
                // The robot may have been moved while stopped: hold where it is now.
                self.reseed = true;
                self.set_mode(Mode::Hold, "e-stop released", now_ns, events)
            }
            ControlRequest::ReleaseEStop => Self::refuse(request, "e-stop is not engaged", now_ns, events),
            _ if self.mode == Mode::EStop => {
                Self::refuse(request, "e-stop is engaged; release it first", now_ns, events)
            }
            ControlRequest::Hold => self.set_mode(Mode::Hold, "operator hold", now_ns, events),
            _ if !robot_fresh => Self::refuse(request, "no fresh robot state", now_ns, events),
            ControlRequest::EngageTeleop if !self.mode.operator_in_control() => {
                // Arms anchor at the held pose and hands blend in, so engaging never jumps.
                self.operator.start_takeover(held, now_ns, self.config.dagger.blend_s);
                self.set_mode(Mode::Teleop, "operator engaged teleop", now_ns, events);
            }
            ControlRequest::EngageTeleop => {}
            ControlRequest::StartPolicy => self.set_mode(Mode::Policy, "operator started policy", now_ns, events),
            ControlRequest::Rollback { offset_s } => self.start_rollback(request, *offset_s, held, now_ns, events),
            ControlRequest::Takeover => self.takeover(held, now_ns, events),
        }
    }

    fn start_rollback(
        &mut self,
        request: &ControlRequest,
        offset_s: f64,
        held: &JointVector,
        now_ns: u64,
        events: &mut Vec<ControlEvent>,
    ) {
        let index = match self.buffer.locate(offset_s) {
            Ok(i) => i,
            Err(refusal) => return Self::refuse(request, &refusal.to_string(), now_ns, events),
        };
        let Some(point) = self.buffer.get(index).copied() else { return };
        let path = match self.config.dagger.rollback_method {
            RollbackMethod::Reverse => self.buffer.reverse_path(index),
            RollbackMethod::Interpolate => interpolated_path(held, &point.executed, self.config.safety.max_step_rad),
        };
        // Frames after the point are being undone; a later rollback must not return to them.
        self.buffer.truncate_after(index);
        let kind = EventKind::RollbackStarted { offset_s, point_ns: point.time_ns, frames: path.len() };
        events.push(ControlEvent { time_ns: now_ns, kind });
        self.set_mode(Mode::Rollback, "operator rollback", now_ns, events);
        self.rollback = Some(RollbackRun { path, next: 0, point_ns: point.time_ns });
        self.rollback_point_ns = Some(point.time_ns);
    }

    fn rollback_command(&mut self, held: &JointVector, now_ns: u64, events: &mut Vec<ControlEvent>) -> JointVector {
        let Some(run) = self.rollback.as_mut() else { return *held };
        match run.path.get(run.next) {
            Some(q) => {
                run.next += 1;
                *q
            }
            None => {
                let point_ns = run.point_ns;
                events.push(ControlEvent { time_ns: now_ns, kind: EventKind::RollbackReached { point_ns } });
                self.set_mode(Mode::Hold, "rollback point reached", now_ns, events);
                *held
            }
        }
    }

    fn takeover(&mut self, held: &JointVector, now_ns: u64, events: &mut Vec<ControlEvent>) {
        if self.mode.operator_in_control() {
            return;
        }
        if self.mode == Mode::Rollback {
            self.rollback_point_ns = None;
            let kind = EventKind::Refused { request: "Rollback".into(), reason: "rollback aborted by takeover".into() };
            events.push(ControlEvent { time_ns: now_ns, kind });
        }
        let alignment = self.last_alignment(held);
        let kind = EventKind::Takeover {
            aligned: alignment.aligned,
            max_error_rad: alignment.max_error_rad,
            rollback_point_ns: self.rollback_point_ns.take(),
        };
        events.push(ControlEvent { time_ns: now_ns, kind });
        self.operator.start_takeover(held, now_ns, self.config.dagger.blend_s);
        self.set_mode(Mode::Blend, "operator takeover", now_ns, events);
    }

    /// Alignment of the last live operator command against `held`.
    fn last_alignment(&self, held: &JointVector) -> Alignment {
        let op = self.operator.last_command().unwrap_or(*held);
        align(&op, held, self.operator.last_hands_live(), self.config.dagger.align_threshold_rad)
    }
}
