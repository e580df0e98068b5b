//! The operator's side of the core: reading gloves and trackers into a live operator command, and
//! following it in teleop with per-block holds, clutch re-anchoring and hand blends.

use super::alarms::Alarms;
use super::blend::HandBlend;
use super::events::{AlarmSource, ControlEvent};
use crate::clock::{ns_to_secs, secs_to_ns};
use crate::config::ControlConfig;
use crate::devices::{GloveSample, Stamped, TrackerPose};
use crate::layout::{ARM_DOF, Block, HAND_DOF, JointVector, Side};
use crate::retarget::Retargeter;

/// Live state of one side's input.
#[derive(Clone, Debug, Default)]
struct SideInput {
    tracker_live: bool,
    glove_live: bool,
    /// Blend of this hand towards the live glove (takeover, engage, or return after a dropout).
    hand_blend: Option<HandBlend>,
}

/// The operator's live command and which blocks of it are live.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct OperatorCommand {
    pub q: JointVector,
    /// In [`Block::ALL`] order.
    pub live: [bool; 4],
}

impl OperatorCommand {
    pub(crate) fn hand_live(&self) -> bool {
        self.live[block_index(Block::HandLeft)] && self.live[block_index(Block::HandRight)]
    }
}

/// Operator input state across ticks.
#[derive(Clone, Debug, Default)]
pub(crate) struct OperatorInput {
    sides: [SideInput; 2],
    last: Option<JointVector>,
    last_hands_live: bool,
}

fn block_index(block: Block) -> usize {
    match block {
        Block::ArmLeft => 0,
        Block::HandLeft => 1,
        Block::ArmRight => 2,
        Block::HandRight => 3,
    }
}

fn alarm_sources(side: Side) -> (AlarmSource, AlarmSource) {
    match side {
        Side::Left => (AlarmSource::GloveLeft, AlarmSource::TrackerLeft),
        Side::Right => (AlarmSource::GloveRight, AlarmSource::TrackerRight),
    }
}

/// Copy one block out of a joint vector.
pub(crate) fn block_array<const N: usize>(q: &JointVector, block: Block) -> [f64; N] {
    let mut out = [0.0; N];
    out.copy_from_slice(q.block(block));
    out
}

fn glove_problem(glove: Option<&Stamped<GloveSample>>, now_ns: u64, config: &ControlConfig) -> Option<String> {
    let g = match glove {
        None => return Some("no glove data".into()),
        Some(g) => g,
    };
    let age_ns = g.age_ns(now_ns);
    let confidence = g.value.confidence.iter().sum::<f64>() / HAND_DOF as f64;
    if age_ns > secs_to_ns(config.glove_stale_s) {
        Some(format!("glove stale ({:.0} ms old)", ns_to_secs(age_ns) * 1e3))
    } else if !g.value.angles_rad.iter().all(|a| a.is_finite()) {
        Some("glove sent non-finite angles".into())
    } else if !(confidence >= config.glove_min_confidence) {
        Some("glove confidence too low".into())
    } else {
        None
    }
}

fn tracker_problem(tracker: Option<&Stamped<TrackerPose>>, now_ns: u64, config: &ControlConfig) -> Option<String> {
    let t = match tracker {
        None => return Some("no tracker data".into()),
        Some(t) => t,
    };
    let age_ns = t.age_ns(now_ns);
    let q = t.value.orientation.quaternion();
    let finite = t.value.position_m.iter().all(|v| v.is_finite()) && q.coords.iter().all(|v| v.is_finite());
    if age_ns > secs_to_ns(config.tracker_stale_s) {
        Some(format!("tracker stale ({:.0} ms old)", ns_to_secs(age_ns) * 1e3))
    } else if !t.value.valid {
        Some("tracking lost".into())
    } else if !finite {
        Some("tracker sent non-finite pose".into())
    } else {
        None
    }
}

/// Arguments of [`OperatorInput::read`] that stay the same within a tick.
pub(crate) struct ReadContext<'a> {
    pub config: &'a ControlConfig,
    /// The last executed command.
    pub held: &'a JointVector,
    /// The operator drives the robot this tick (arms follow the clutch, returning gloves blend).
    pub in_control: bool,
    pub now_ns: u64,
}

impl OperatorInput {
    /// The live operator command of the last read.
    pub(crate) fn last_command(&self) -> Option<JointVector> {
        self.last
    }

    /// Whether both gloves were live at the last read.
    pub(crate) fn last_hands_live(&self) -> bool {
        self.last_hands_live
    }

    /// Forget clutch anchors (the operator lost control): the next engage re-anchors.
    pub fn release(&mut self, retarget: &mut Retargeter) {
        for side in Side::BOTH {
            retarget.release_arm(side);
            self.sides[side.index()].tracker_live = false;
        }
    }

    /// Start blending both hands from the held command over `duration_s`, and re-anchor both arms.
    pub(crate) fn start_takeover(&mut self, held: &JointVector, now_ns: u64, duration_s: f64) {
        for side in Side::BOTH {
            let s = &mut self.sides[side.index()];
            s.tracker_live = false;
            let from = block_array::<HAND_DOF>(held, Block::hand(side));
            s.hand_blend = Some(HandBlend::new(from, now_ns, secs_to_ns(duration_s)));
        }
    }

    /// The smallest blend fraction of the two hands, or None when no blend runs.
    pub fn blend_alpha(&self, now_ns: u64) -> Option<f64> {
        self.sides.iter().filter_map(|s| s.hand_blend.map(|b| b.alpha(now_ns))).reduce(f64::min)
    }

    /// Retarget this tick's gloves and trackers into the live operator command. Blocks without live
    /// input repeat the last operator value (arms: the held command). Raises and clears alarms.
    pub fn read(
        &mut self,
        retarget: &mut Retargeter,
        gloves: &[Option<Stamped<GloveSample>>; 2],
        trackers: &[Option<Stamped<TrackerPose>>; 2],
        ctx: &ReadContext,
        alarms: &mut Alarms,
        events: &mut Vec<ControlEvent>,
    ) -> OperatorCommand {
        let mut q = self.last.unwrap_or(*ctx.held);
        let mut live = [false; 4];
        for side in Side::BOTH {
            let i = side.index();
            let (glove_alarm, tracker_alarm) = alarm_sources(side);
            let hand = Block::hand(side);
            match (glove_problem(gloves[i].as_ref(), ctx.now_ns, ctx.config), gloves[i].as_ref()) {
                (None, Some(g)) => {
                    q.set_block(hand, &retarget.hand_command(side, &g.value));
                    live[block_index(hand)] = true;
                    if !self.sides[i].glove_live {
                        alarms.clear(glove_alarm, ctx.now_ns, events);
                        if ctx.in_control {
                            // A glove that comes back blends in from the held hand instead of jumping.
                            let from = block_array::<HAND_DOF>(ctx.held, hand);
                            let duration = secs_to_ns(ctx.config.resume_blend_s);
                            self.sides[i].hand_blend = Some(HandBlend::new(from, ctx.now_ns, duration));
                        }
                    }
                    self.sides[i].glove_live = true;
                }
                (problem, _) => {
                    self.sides[i].glove_live = false;
                    alarms.raise(glove_alarm, problem.as_deref().unwrap_or("no glove data"), ctx.now_ns, events);
                }
            }

            let arm = Block::arm(side);
            match (tracker_problem(trackers[i].as_ref(), ctx.now_ns, ctx.config), trackers[i].as_ref()) {
                (None, Some(t)) => {
                    alarms.clear(tracker_alarm, ctx.now_ns, events);
                    if ctx.in_control {
                        let arm_q = block_array::<ARM_DOF>(ctx.held, arm);
                        if !self.sides[i].tracker_live || !retarget.is_engaged(side) {
                            // (Re-)anchor at the held arm pose: continuous by construction.
                            retarget.engage_arm(side, &t.value, &arm_q);
                            self.sides[i].tracker_live = true;
                        }
                        if let Some(cmd) = retarget.arm_command(side, &t.value, &arm_q) {
                            q.set_block(arm, &cmd);
                            live[block_index(arm)] = true;
                        }
                    }
                }
                (problem, _) => {
                    self.sides[i].tracker_live = false;
                    retarget.release_arm(side);
                    alarms.raise(tracker_alarm, problem.as_deref().unwrap_or("no tracker data"), ctx.now_ns, events);
                }
            }
            if !live[block_index(arm)] {
                q.set_block(arm, ctx.held.block(arm));
            }
        }
        self.last = Some(q);
        let command = OperatorCommand { q, live };
        self.last_hands_live = command.hand_live();
        command
    }

    /// Follow the operator: live blocks move (hands through their blend), the others hold.
    pub fn command(&mut self, operator: &OperatorCommand, held: &JointVector, now_ns: u64) -> JointVector {
        let mut q = *held;
        for block in Block::ALL {
            if !operator.live[block_index(block)] {
                continue;
            }
            if !block.is_hand() {
                q.set_block(block, operator.q.block(block));
                continue;
            }
            let side = &mut self.sides[block.side().index()];
            match side.hand_blend {
                Some(blend) => {
                    q.set_block(block, &blend.apply(operator.q.block(block), now_ns));
                    if blend.is_done(now_ns) {
                        side.hand_blend = None;
                    }
                }
                None => q.set_block(block, operator.q.block(block)),
            }
        }
        q
    }
}
