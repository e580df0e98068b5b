//! The control core: a pure, deterministic `step(inputs, now) -> output`, run once per 30 Hz tick.
//! All I/O (devices, policy server, recorder, UI) lives outside; the core only sees the latest
//! stamped samples and the operator's requests, and returns the command plus what happened.

use super::blend::HandBlend;
use super::events::{AlarmSource, ControlEvent, EventKind, Mode};
use super::policy_source::{ChunkReply, ChunkRequest, PolicyChunk, PolicyFault};
use super::safety::{SafetyReport, SafetyStage};
use crate::clock::{ns_to_secs, secs_to_ns};
use crate::config::SessionConfig;
use crate::devices::{GloveSample, RobotState, Stamped, TrackerPose};
use crate::layout::{ARM_DOF, Block, HAND_DOF, JointVector, Side};
use crate::retarget::Retargeter;
use std::collections::BTreeMap;

/// An operator request to the core (a key in the GUI, an event in a headless scenario).
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControlRequest {
    /// Hand the robot to the operator's gloves and trackers.
    EngageTeleop,
    /// Hand the robot to the policy source.
    StartPolicy,
    /// Stop following anything and keep the last command.
    Hold,
    /// Latch the emergency stop.
    EStop,
    /// Release a latched e-stop into hold.
    ReleaseEStop,
}

/// Everything the core reads in one tick.
#[derive(Clone, Debug, Default)]
pub struct ControlInputs {
    pub robot: Option<Stamped<RobotState>>,
    /// Indexed by [`Side::index`].
    pub trackers: [Option<Stamped<TrackerPose>>; 2],
    pub gloves: [Option<Stamped<GloveSample>>; 2],
    pub requests: Vec<ControlRequest>,
    pub policy_reply: Option<ChunkReply>,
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
    /// The live operator command: what the operator's gloves and trackers ask for right now.
    /// Blocks without live input repeat the executed value and are marked in `operator_live`.
    pub operator: JointVector,
    /// Which blocks of `operator` come from live input, in [`Block::ALL`] order.
    pub operator_live: [bool; 4],
    /// The operator, not the policy, is in control of this frame.
    pub intervention: bool,
    pub safety: SafetyReport,
    /// Policy request id and frame index when a chunk frame was executed.
    pub policy_frame: Option<(u64, usize)>,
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
}

#[derive(Clone, Debug)]
enum PolicyPhase {
    /// A query goes out at the next tick (not before `not_before_ns`).
    NeedQuery {
        not_before_ns: u64,
    },
    Waiting {
        request_id: u64,
        issued_ns: u64,
    },
    Executing {
        chunk: PolicyChunk,
        next_frame: usize,
    },
}

/// Live state of the operator's input for one side.
#[derive(Clone, Debug, Default)]
struct SideInput {
    tracker_live: bool,
    glove_live: bool,
    /// Hand blend back to the live glove after a dropout or at engage.
    hand_blend: Option<HandBlend>,
}

/// The deterministic control core.
pub struct ControlCore {
    config: SessionConfig,
    retarget: Retargeter,
    safety: SafetyStage,
    mode: Mode,
    sides: [SideInput; 2],
    policy: PolicyPhase,
    next_request_id: u64,
    alarms: BTreeMap<AlarmSource, String>,
    tick: u64,
    last_measured: Option<Stamped<RobotState>>,
    /// Last operator command, for blocks whose input just dropped.
    last_operator: Option<JointVector>,
}

impl ControlCore {
    pub fn new(config: SessionConfig, retarget: Retargeter) -> Self {
        let limits = retarget.joint_limits();
        let safety = SafetyStage::new(limits, config.safety.max_step_rad);
        ControlCore {
            config,
            retarget,
            safety,
            mode: Mode::Hold,
            sides: Default::default(),
            policy: PolicyPhase::NeedQuery { not_before_ns: 0 },
            next_request_id: 1,
            alarms: BTreeMap::new(),
            tick: 0,
            last_measured: None,
            last_operator: None,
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
    pub fn active_alarms(&self) -> &BTreeMap<AlarmSource, String> {
        &self.alarms
    }

    /// Run one tick.
    pub fn step(&mut self, inputs: &ControlInputs, now_ns: u64) -> StepOutput {
        let mut events = Vec::new();
        let tick = self.tick;
        self.tick += 1;

        let robot = self.fresh_robot_state(inputs, now_ns, &mut events);
        if self.safety.last().is_none() {
            match &robot {
                Some(state) => self.safety.reset_to(&state.value.q),
                None => {
                    return StepOutput {
                        command: None,
                        frame: None,
                        events,
                        policy_request: None,
                    };
                }
            }
        }
        let held = self.safety.last().copied().unwrap_or_default();

        for request in &inputs.requests {
            self.handle_request(request, &robot, &held, now_ns, &mut events);
        }
        if robot.is_none() && self.mode != Mode::EStop && self.mode != Mode::Hold {
            self.set_mode(
                Mode::Hold,
                "robot state missing or stale",
                now_ns,
                &mut events,
            );
        }
        if let Some(state) = &robot
            && state.value.estop
            && self.mode != Mode::EStop
        {
            self.set_mode(Mode::EStop, "robot reported e-stop", now_ns, &mut events);
        }

        let (operator, operator_live) = self.operator_command(inputs, &held, now_ns, &mut events);
        let mut policy_request = None;
        let mut policy_frame = None;
        let requested = match self.mode {
            Mode::Hold | Mode::EStop => held,
            Mode::Teleop => self.teleop_command(&operator, &operator_live, &held, now_ns),
            Mode::Policy => {
                let (cmd, request, frame) = self.policy_command(
                    inputs.policy_reply.as_ref(),
                    &robot,
                    &held,
                    now_ns,
                    &mut events,
                );
                policy_request = request;
                policy_frame = frame;
                cmd
            }
        };
        if self.mode != Mode::Policy
            && let Some(reply) = &inputs.policy_reply
        {
            // A reply that arrives after the policy lost control is dropped, never executed.
            events.push(self.event(
                now_ns,
                EventKind::PolicyFault {
                    request_id: reply.request_id(),
                    message: "reply arrived outside policy mode; discarded".into(),
                },
            ));
        }

        let (executed, safety) = if self.mode == Mode::EStop {
            (held, SafetyReport::default())
        } else {
            self.safety.apply(&requested)
        };
        if safety.rejected_non_finite {
            self.raise(
                AlarmSource::Safety,
                "non-finite command rejected; holding",
                now_ns,
                &mut events,
            );
        }

        let frame = Frame {
            tick,
            time_ns: now_ns,
            mode: self.mode,
            measured: robot
                .as_ref()
                .map(|s| Stamped::new(s.capture_ns, s.value.q)),
            requested,
            executed,
            operator,
            operator_live,
            intervention: self.mode == Mode::Teleop,
            safety,
            policy_frame,
        };
        StepOutput {
            command: Some(executed),
            frame: Some(frame),
            events,
            policy_request,
        }
    }

    fn event(&self, time_ns: u64, kind: EventKind) -> ControlEvent {
        ControlEvent { time_ns, kind }
    }

    fn set_mode(&mut self, to: Mode, reason: &str, now_ns: u64, events: &mut Vec<ControlEvent>) {
        if self.mode == to {
            return;
        }
        let from = self.mode;
        self.mode = to;
        if from == Mode::Teleop {
            for side in Side::BOTH {
                self.retarget.release_arm(side);
                self.sides[side.index()].tracker_live = false;
            }
        }
        if to == Mode::Policy {
            self.policy = PolicyPhase::NeedQuery {
                not_before_ns: now_ns,
            };
        }
        events.push(self.event(
            now_ns,
            EventKind::ModeChanged {
                from,
                to,
                reason: reason.into(),
            },
        ));
    }

    fn raise(
        &mut self,
        source: AlarmSource,
        message: &str,
        now_ns: u64,
        events: &mut Vec<ControlEvent>,
    ) {
        if !self.alarms.contains_key(&source) {
            self.alarms.insert(source, message.to_string());
            events.push(self.event(
                now_ns,
                EventKind::Alarm {
                    source,
                    message: message.into(),
                },
            ));
        }
    }

    fn clear(&mut self, source: AlarmSource, now_ns: u64, events: &mut Vec<ControlEvent>) {
        if self.alarms.remove(&source).is_some() {
            events.push(self.event(now_ns, EventKind::AlarmCleared { source }));
        }
    }

    fn refuse(
        &self,
        request: &ControlRequest,
        reason: &str,
        now_ns: u64,
        events: &mut Vec<ControlEvent>,
    ) {
        events.push(self.event(
            now_ns,
            EventKind::Refused {
                request: format!("{request:?}"),
                reason: reason.into(),
            },
        ));
    }

    fn fresh_robot_state(
        &mut self,
        inputs: &ControlInputs,
        now_ns: u64,
        events: &mut Vec<ControlEvent>,
    ) -> Option<Stamped<RobotState>> {
        let stale_ns = secs_to_ns(self.config.control.robot_stale_s);
        let fresh = inputs
            .robot
            .as_ref()
            .filter(|s| s.age_ns(now_ns) <= stale_ns && s.value.q.is_finite());
        match fresh {
            Some(state) => {
                match &state.value.fault {
                    Some(fault) => self.raise(
                        AlarmSource::Robot,
                        &format!("robot fault: {fault}"),
                        now_ns,
                        events,
                    ),
                    None => self.clear(AlarmSource::Robot, now_ns, events),
                }
                self.last_measured = Some(state.clone());
                Some(state.clone())
            }
            None => {
                let why = match &inputs.robot {
                    None => "no robot state".to_string(),
                    Some(s) if !s.value.q.is_finite() => {
                        "robot state has non-finite values".to_string()
                    }
                    Some(s) => format!(
                        "robot state stale ({:.0} ms old)",
                        ns_to_secs(s.age_ns(now_ns)) * 1e3
                    ),
                };
                self.raise(AlarmSource::Robot, &why, now_ns, events);
                None
            }
        }
    }

    fn handle_request(
        &mut self,
        request: &ControlRequest,
        robot: &Option<Stamped<RobotState>>,
        held: &JointVector,
        now_ns: u64,
        events: &mut Vec<ControlEvent>,
    ) {
        match request {
            ControlRequest::EStop => self.set_mode(Mode::EStop, "operator e-stop", now_ns, events),
            ControlRequest::ReleaseEStop => {
                if self.mode == Mode::EStop {
                    self.set_mode(Mode::Hold, "e-stop released", now_ns, events);
                } else {
                    self.refuse(request, "e-stop is not engaged", now_ns, events);
                }
            }
            _ if self.mode == Mode::EStop => self.refuse(
                request,
                "e-stop is engaged; release it first",
                now_ns,
                events,
            ),
            ControlRequest::Hold => self.set_mode(Mode::Hold, "operator hold", now_ns, events),
            _ if robot.is_none() => self.refuse(request, "no fresh robot state", now_ns, events),
            ControlRequest::EngageTeleop => {
                if self.mode != Mode::Teleop {
                    self.set_mode(Mode::Teleop, "operator engaged teleop", now_ns, events);
                    // Hands blend in from the held command, so engaging never jumps.
                    for side in Side::BOTH {
                        let s = &mut self.sides[side.index()];
                        s.tracker_live = false;
                        s.hand_blend = Some(hand_blend_from(
                            held,
                            side,
                            now_ns,
                            self.config.dagger.blend_s,
                        ));
                    }
                }
            }
            ControlRequest::StartPolicy => {
                self.set_mode(Mode::Policy, "operator started policy", now_ns, events)
            }
        }
    }

    /// Retarget the operator's live input into a joint vector. Blocks with no live input repeat the
    /// last operator value (or the held command). In teleop, a tracker that comes back re-anchors
    /// its clutch and a glove that comes back blends in, so neither jumps.
    fn operator_command(
        &mut self,
        inputs: &ControlInputs,
        held: &JointVector,
        now_ns: u64,
        events: &mut Vec<ControlEvent>,
    ) -> (JointVector, [bool; 4]) {
        let mut q = self.last_operator.unwrap_or(*held);
        let mut live = [false; 4];
        let tracker_stale_ns = secs_to_ns(self.config.control.tracker_stale_s);
        let glove_stale_ns = secs_to_ns(self.config.control.glove_stale_s);
        let teleop = self.mode == Mode::Teleop;
        for side in Side::BOTH {
            let i = side.index();
            let (glove_alarm, tracker_alarm) = match side {
                Side::Left => (AlarmSource::GloveLeft, AlarmSource::TrackerLeft),
                Side::Right => (AlarmSource::GloveRight, AlarmSource::TrackerRight),
            };

            let glove = inputs.gloves[i].as_ref();
            let glove_problem = match glove {
                None => Some("no glove data".to_string()),
                Some(g) if g.age_ns(now_ns) > glove_stale_ns => Some(format!(
                    "glove stale ({:.0} ms old)",
                    ns_to_secs(g.age_ns(now_ns)) * 1e3
                )),
                Some(g) if mean(&g.value.confidence) < self.config.control.glove_min_confidence => {
                    Some("glove confidence too low".to_string())
                }
                Some(g) if !g.value.angles_rad.iter().all(|a| a.is_finite()) => {
                    Some("glove sent non-finite angles".to_string())
                }
                Some(_) => None,
            };
            let hand_block = Block::hand(side);
            match (glove_problem, glove) {
                (None, Some(g)) => {
                    let hand = self.retarget.hand_command(side, &g.value);
                    q.set_block(hand_block, &hand);
                    live[block_index(hand_block)] = true;
                    if !self.sides[i].glove_live {
                        self.clear(glove_alarm, now_ns, events);
                        if teleop {
                            let blend = hand_blend_from(
                                held,
                                side,
                                now_ns,
                                self.config.control.resume_blend_s,
                            );
                            self.sides[i].hand_blend = Some(blend);
                        }
                    }
                    self.sides[i].glove_live = true;
                }
                (problem, _) => {
                    self.sides[i].glove_live = false;
                    self.raise(
                        glove_alarm,
                        problem.as_deref().unwrap_or("no glove data"),
                        now_ns,
                        events,
                    );
                }
            }

            let tracker = inputs.trackers[i].as_ref();
            let tracker_problem = match tracker {
                None => Some("no tracker data".to_string()),
                Some(t) if t.age_ns(now_ns) > tracker_stale_ns => Some(format!(
                    "tracker stale ({:.0} ms old)",
                    ns_to_secs(t.age_ns(now_ns)) * 1e3
                )),
                Some(t) if !t.value.valid => Some("tracking lost".to_string()),
                Some(t) if !(t.value.position_m.iter().all(|v| v.is_finite())) => {
                    Some("tracker sent non-finite pose".to_string())
                }
                Some(_) => None,
            };
            let arm_block = Block::arm(side);
            match (tracker_problem, tracker) {
                (None, Some(t)) => {
                    self.clear(tracker_alarm, now_ns, events);
                    if teleop {
                        let arm_q = arm_of(held, side);
                        if !self.sides[i].tracker_live || !self.retarget.is_engaged(side) {
                            // (Re-)anchor at the held arm pose: continuous by construction.
                            self.retarget.engage_arm(side, &t.value, &arm_q);
                            self.sides[i].tracker_live = true;
                        }
                        if let Some(arm) = self.retarget.arm_command(side, &t.value, &arm_q) {
                            q.set_block(arm_block, &arm);
                            live[block_index(arm_block)] = true;
                        }
                    }
                }
                (problem, _) => {
                    self.sides[i].tracker_live = false;
                    self.retarget.release_arm(side);
                    self.raise(
                        tracker_alarm,
                        problem.as_deref().unwrap_or("no tracker data"),
                        now_ns,
                        events,
                    );
                }
            }
            if !live[block_index(arm_block)] {
                q.set_block(arm_block, held.block(arm_block));
            }
        }
        self.last_operator = Some(q);
        (q, live)
    }

    /// Teleop: follow live blocks, hold the others, blend hands that just came back.
    fn teleop_command(
        &mut self,
        operator: &JointVector,
        live: &[bool; 4],
        held: &JointVector,
        now_ns: u64,
    ) -> JointVector {
        let mut q = *held;
        for block in Block::ALL {
            if !live[block_index(block)] {
                continue;
            }
            if block.is_hand() {
                let side = block.side().index();
                let blended = match self.sides[side].hand_blend {
                    Some(blend) => {
                        let out = blend.apply(operator.block(block), now_ns);
                        if blend.is_done(now_ns) {
                            self.sides[side].hand_blend = None;
                        }
                        out
                    }
                    None => hand_of(operator, block.side()),
                };
                q.set_block(block, &blended);
            } else {
                q.set_block(block, operator.block(block));
            }
        }
        q
    }

    /// Synchronous chunked execution: query, hold while waiting, execute C of H frames, repeat.
    fn policy_command(
        &mut self,
        reply: Option<&ChunkReply>,
        robot: &Option<Stamped<RobotState>>,
        held: &JointVector,
        now_ns: u64,
        events: &mut Vec<ControlEvent>,
    ) -> (JointVector, Option<ChunkRequest>, Option<(u64, usize)>) {
        let horizon = self.config.chunk.horizon;
        let executed = self.config.chunk.executed;
        let retry_ns = secs_to_ns(0.5);
        if let Some(reply) = reply {
            match (&self.policy, reply) {
                (
                    PolicyPhase::Waiting {
                        request_id,
                        issued_ns,
                    },
                    ChunkReply::Chunk(chunk),
                ) if chunk.request_id == *request_id => {
                    let latency_ms = ns_to_secs(now_ns.saturating_sub(*issued_ns)) * 1e3;
                    match validate_chunk(chunk, horizon) {
                        Ok(()) => {
                            self.clear(AlarmSource::Policy, now_ns, events);
                            events.push(self.event(
                                now_ns,
                                EventKind::PolicyChunkStarted {
                                    request_id: chunk.request_id,
                                    latency_ms,
                                },
                            ));
                            self.policy = PolicyPhase::Executing {
                                chunk: chunk.clone(),
                                next_frame: 0,
                            };
                        }
                        Err(fault) => self.policy_fault(
                            chunk.request_id,
                            &fault,
                            now_ns + retry_ns,
                            now_ns,
                            events,
                        ),
                    }
                }
                (
                    PolicyPhase::Waiting { request_id, .. },
                    ChunkReply::Fault {
                        request_id: rid,
                        fault,
                    },
                ) if rid == request_id => {
                    self.policy_fault(*rid, fault, now_ns + retry_ns, now_ns, events);
                }
                (_, other) => {
                    events.push(self.event(
                        now_ns,
                        EventKind::PolicyFault {
                            request_id: other.request_id(),
                            message: "late or unexpected reply; discarded".into(),
                        },
                    ));
                }
            }
        }
        if let PolicyPhase::Waiting {
            request_id,
            issued_ns,
        } = self.policy
        {
            let timeout_ns = secs_to_ns(self.config.policy.chunk_timeout_s);
            if now_ns.saturating_sub(issued_ns) > timeout_ns {
                let fault = PolicyFault::Timeout {
                    timeout_ms: timeout_ns / 1_000_000,
                };
                self.policy_fault(request_id, &fault, now_ns, now_ns, events);
            }
        }
        if let PolicyPhase::NeedQuery { not_before_ns } = self.policy
            && now_ns >= not_before_ns
            && let Some(state) = robot
        {
            let id = self.next_request_id;
            self.next_request_id += 1;
            self.policy = PolicyPhase::Waiting {
                request_id: id,
                issued_ns: now_ns,
            };
            events.push(self.event(now_ns, EventKind::PolicyRequested { request_id: id }));
            let request = ChunkRequest {
                id,
                q0: state.value.q,
                issued_ns: now_ns,
                images: Vec::new(),
                prompt: String::new(),
            };
            return (*held, Some(request), None);
        }
        if let PolicyPhase::Executing { chunk, next_frame } = &mut self.policy {
            let i = *next_frame;
            let cmd = chunk.frames[i];
            let id = chunk.request_id;
            *next_frame += 1;
            if *next_frame >= executed {
                self.policy = PolicyPhase::NeedQuery {
                    not_before_ns: now_ns,
                };
            }
            return (cmd, None, Some((id, i)));
        }
        (*held, None, None)
    }

    fn policy_fault(
        &mut self,
        request_id: u64,
        fault: &PolicyFault,
        retry_at_ns: u64,
        now_ns: u64,
        events: &mut Vec<ControlEvent>,
    ) {
        let message = fault.to_string();
        events.push(self.event(
            now_ns,
            EventKind::PolicyFault {
                request_id,
                message: message.clone(),
            },
        ));
        self.raise(AlarmSource::Policy, &message, now_ns, events);
        self.policy = PolicyPhase::NeedQuery {
            not_before_ns: retry_at_ns,
        };
    }
}

fn validate_chunk(chunk: &PolicyChunk, horizon: usize) -> Result<(), PolicyFault> {
    if chunk.frames.len() != horizon {
        return Err(PolicyFault::WrongLength {
            got: chunk.frames.len(),
            expected: horizon,
        });
    }
    if let Some(frame) = chunk.frames.iter().position(|f| !f.is_finite()) {
        return Err(PolicyFault::NonFinite { frame });
    }
    Ok(())
}

fn mean(values: &[f64]) -> f64 {
    if values.is_empty() {
        0.0
    } else {
        values.iter().sum::<f64>() / values.len() as f64
    }
}

fn block_index(block: Block) -> usize {
    match block {
        Block::ArmLeft => 0,
        Block::HandLeft => 1,
        Block::ArmRight => 2,
        Block::HandRight => 3,
    }
}

fn arm_of(q: &JointVector, side: Side) -> [f64; ARM_DOF] {
    let mut out = [0.0; ARM_DOF];
    out.copy_from_slice(q.block(Block::arm(side)));
    out
}

fn hand_of(q: &JointVector, side: Side) -> [f64; HAND_DOF] {
    let mut out = [0.0; HAND_DOF];
    out.copy_from_slice(q.block(Block::hand(side)));
    out
}

fn hand_blend_from(held: &JointVector, side: Side, now_ns: u64, duration_s: f64) -> HandBlend {
    HandBlend::new(hand_of(held, side), now_ns, secs_to_ns(duration_s))
}
