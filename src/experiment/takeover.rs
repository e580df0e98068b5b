//! `dexloop experiment takeover`: does rollback + alignment + blend matter? On the simulated
//! marker-holding task, a scripted operator notices the reference policy's grip drifting open and
//! takes over, either by switching straight to teleop (direct) or the paper's way (roll back to
//! before the drift, align with the robot's hand, take over with the 2 s blend). Both go through the
//! real control core, loop and sim robot on the virtual clock, over the same seeded episodes.
//! On the physics rig the operator first picks the marker up by teleoperation and MuJoCo decides
//! the slips (`super::takeover_task`).

use super::takeover_task::{PhysicsHold, TakeoverTask, gripping_joints};
use crate::clock::{ns_to_secs, secs_to_ns};
use crate::config::SessionConfig;
use crate::control::teleop::block_array;
use crate::control::{ControlRequest, EventKind, Frame};
use crate::layout::{Block, HAND_DOF, Side};
use crate::session::collector::FrameCollector;
use crate::session::control_loop::LoopCommand;
use crate::session::control_loop::SimAction;
use crate::session::observer::{TickObserver, TickReport};
use crate::session::station::{ClockKind, LoadedRig, Station, StationOptions, VIRTUAL_EPOCH_NS};
use crate::sim::hold_task::{HOLD_SIDE, HeldCommand, HoldReferencePolicy, HoldTask, HoldTaskSpec, SharedHeldCommand};
use crate::sim::marker_grasp::MarkerMotion;
use crate::sim::noise;
use crate::sim::operator::{HandIntent, SharedOperator};
use crossbeam_channel::Sender;
use serde::Serialize;
use std::sync::{Arc, Mutex};

/// The two ways of taking over.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TakeoverVariant {
    /// Switch straight to the live operator command.
    Direct,
    /// Roll back to before the failure, align, take over with the blend.
    RollbackAlignBlend,
}

/// One seeded takeover.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct TakeoverRun {
    pub seed: u64,
    pub variant: TakeoverVariant,
    pub takeover_s: f64,
    pub aligned_at_takeover: bool,
    /// Largest per-frame change of the requested hand command after takeover, before safety (rad).
    pub peak_requested_step_rad: f64,
    /// Frames after takeover in which the safety stage had to rate-limit a joint.
    pub rate_limited_frames: u64,
    /// Seconds of the correction spent re-forming the gesture: the live operator command is still
    /// further than the alignment threshold from the grip.
    pub realignment_s: f64,
    /// The marker is still held when the episode ends.
    pub success: bool,
    /// Physics rig: the operator's pick had the marker in the hand for the policy (else the
    /// episode has no takeover and counts in neither variant).
    pub picked: bool,
}

/// Aggregates over one variant's runs.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct VariantSummary {
    pub variant: TakeoverVariant,
    pub runs: usize,
    pub success_rate: f64,
    pub mean_peak_requested_step_rad: f64,
    pub max_peak_requested_step_rad: f64,
    pub mean_rate_limited_frames: f64,
    pub mean_realignment_s: f64,
}

/// The experiment's JSON output.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct TakeoverReport {
    pub task: &'static str,
    pub seeds: u64,
    /// Seeds left out because a variant's pick did not hold the marker (physics rig).
    pub seeds_without_pick: Vec<u64>,
    pub direct: VariantSummary,
    pub rollback_align_blend: VariantSummary,
    /// Each metric favours the paper's mechanism.
    pub favours_blend: bool,
    pub runs: Vec<TakeoverRun>,
}

/// The scripted operator's reaction times and choices for one seed.
#[derive(Clone, Copy, Debug)]
struct OperatorScript {
    reaction_s: f64,
    /// How far before the drift started the operator puts the rollback point.
    rollback_margin_s: f64,
    /// Grip error at which the operator notices the failure (rad).
    notice_rad: f64,
    hand_speed_rad_per_s: f64,
}

fn draw(seed: u64, k: u64, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * noise::uniform(seed, 0x7A4E, k)
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    /// Physics rig: the operator is picking the marker up by teleoperation.
    Picking,
    Watching,
    Reacting {
        at_ns: u64,
    },
    RollingBack,
    Aligning {
        since_ns: u64,
    },
    Correcting {
        since_ns: u64,
    },
    Done,
}

/// Plays the operator: watches the robot's grip, then takes over as the variant says.
struct OperatorAgent {
    variant: TakeoverVariant,
    script: OperatorScript,
    spec: HoldTaskSpec,
    task: Arc<Mutex<TakeoverTask>>,
    operator: SharedOperator,
    commands: Sender<LoopCommand>,
    phase: Phase,
    takeover_ns: Arc<Mutex<Option<u64>>>,
    /// How long the correction runs before the episode ends.
    correction_ns: u64,
    /// Physics rig: what the policy holds, filled when the operator hands the marker over.
    held: Option<SharedHeldCommand>,
    /// The operator's own hand when they last held the marker: what the correction returns to.
    operator_grip: [f64; HAND_DOF],
}

/// Longest the operator waits for the aligned indicator before taking over anyway.
const ALIGN_PATIENCE_S: f64 = 4.0;

impl OperatorAgent {
    fn send(&self, command: LoopCommand) {
        // The loop owns the receiver for its whole life; a send can only fail after it stopped.
        let _ = self.commands.send(command);
    }

    fn match_hand(&self, side: Side, target: [f64; HAND_DOF], now_ns: u64) {
        let speed = self.script.hand_speed_rad_per_s;
        self.operator.with(|op| {
            let from = op.hand_joints(side, now_ns);
            op.set_intent(side, HandIntent::Match { target, from, start_ns: now_ns, speed_rad_per_s: speed });
        });
    }

    /// Take over, then steer the hand to the grip: the correction itself.
    fn take_over(&mut self, now_ns: u64) {
        self.send(LoopCommand::Control(ControlRequest::Takeover));
        *self.takeover_ns.lock().unwrap_or_else(|p| p.into_inner()) = Some(now_ns);
        self.match_hand(HOLD_SIDE, self.operator_grip, now_ns);
        self.phase = Phase::Correcting { since_ns: now_ns };
    }

    /// Physics rig: the marker is in the hand; the policy takes over what the robot holds, and the
    /// operator lets their own hands rest while it runs.
    fn start_policy(&mut self, frame: &Frame, now_ns: u64) {
        let drift_start_s = ns_to_secs(now_ns - VIRTUAL_EPOCH_NS) + self.spec.drift_start_s;
        if let Some(held) = &self.held {
            *held.lock().unwrap_or_else(|p| p.into_inner()) =
                Some(HeldCommand { command: frame.executed, drift_start_s });
        }
        self.spec.drift_start_s = drift_start_s;
        self.task.lock().unwrap_or_else(|p| p.into_inner()).policy_starts(frame, now_ns);
        self.operator.with(|op| {
            self.operator_grip = op.hand_joints(HOLD_SIDE, now_ns);
            for side in Side::BOTH {
                op.release_to_free(side, now_ns);
            }
        });
        self.send(LoopCommand::Control(ControlRequest::StartPolicy));
        self.phase = Phase::Watching;
    }
}

impl TickObserver for OperatorAgent {
    fn observe(&mut self, report: &TickReport) {
        let now = report.now_ns;
        let Some(frame) = &report.output.frame else { return };
        let (grip_error, picked_up) = {
            let mut task = self.task.lock().unwrap_or_else(|p| p.into_inner());
            task.observe(frame, now);
            (task.seen_error(frame), task.picked_up(now))
        };
        match self.phase {
            Phase::Picking if picked_up => self.start_policy(frame, now),
            Phase::Picking if ns_to_secs(now - VIRTUAL_EPOCH_NS) > PICK_PATIENCE_S => {
                self.send(LoopCommand::Stop);
                self.phase = Phase::Done;
            }
            Phase::Watching if grip_error > self.script.notice_rad => {
                self.phase = Phase::Reacting { at_ns: now + secs_to_ns(self.script.reaction_s) };
            }
            Phase::Reacting { at_ns } if now >= at_ns => match self.variant {
                TakeoverVariant::Direct => self.take_over(now),
                TakeoverVariant::RollbackAlignBlend => {
                    let since_drift = ns_to_secs(now - VIRTUAL_EPOCH_NS) - self.spec.drift_start_s;
                    let offset_s = (since_drift.max(0.0) + self.script.rollback_margin_s).min(4.9);
                    self.send(LoopCommand::Control(ControlRequest::Rollback { offset_s }));
                    self.phase = Phase::RollingBack;
                }
            },
            Phase::RollingBack
                if report.output.events.iter().any(|e| matches!(e.kind, EventKind::RollbackReached { .. })) =>
            {
                // Match both of the robot's held hands, shown side by side with the operator's.
                for side in Side::BOTH {
                    self.match_hand(side, block_array::<HAND_DOF>(&frame.executed, Block::hand(side)), now);
                }
                self.phase = Phase::Aligning { since_ns: now };
            }
            Phase::Aligning { since_ns }
                if frame.alignment.aligned || ns_to_secs(now - since_ns) > ALIGN_PATIENCE_S =>
            {
                self.take_over(now);
            }
            Phase::Correcting { since_ns } if now - since_ns >= self.correction_ns => {
                self.send(LoopCommand::Stop);
                self.phase = Phase::Done;
            }
            _ => {}
        }
    }
}

/// How long the physics rig's operator has to pick the marker up (three tries) before the seed is
/// left out.
pub(crate) const PICK_PATIENCE_S: f64 = 21.0;

/// The rig the experiment runs on: the physics rig without its cameras (nobody looks at them here)
/// and with an operator who tries a pick up to three times.
pub(crate) fn experiment_rig(rig: &LoadedRig) -> LoadedRig {
    let mut config = rig.config.clone();
    if config.is_physics() {
        config.cameras.clear();
        config.operator.grasp.attempts = 3;
    }
    LoadedRig { config, dir: rig.dir.clone(), path: rig.path.clone() }
}

/// Run one seeded takeover.
pub(crate) fn run_one(rig: &LoadedRig, seed: u64, variant: TakeoverVariant) -> anyhow::Result<TakeoverRun> {
    let rig = experiment_rig(rig);
    let physics = rig.config.is_physics();
    let spec = HoldTaskSpec { drift_start_s: draw(seed, 0, 3.0, 5.0), drift_rad_per_s: draw(seed, 1, 0.15, 0.3) };
    let script = OperatorScript {
        reaction_s: draw(seed, 2, 0.2, 0.6),
        rollback_margin_s: draw(seed, 3, 0.3, 0.9),
        notice_rad: draw(seed, 4, 0.1, 0.16),
        hand_speed_rad_per_s: draw(seed, 5, 0.8, 1.6),
    };
    let mut session = SessionConfig::default();
    // Both variants engage teleop with the default blend's length of patience before the pick.
    let engage_blend_s = session.dagger.blend_s;
    if variant == TakeoverVariant::Direct {
        // No blend: the hand command switches to the live operator command in one frame.
        session.dagger.blend_s = 1e-6;
    }
    let mut policy = HoldReferencePolicy::new(spec, session.chunk.horizon, session.control.rate_hz, VIRTUAL_EPOCH_NS);
    let held: Option<SharedHeldCommand> = physics.then(Default::default);
    if let Some(held) = &held {
        policy = policy.holding(held.clone());
    }
    let options = StationOptions {
        session: session.clone(),
        seed,
        clock: ClockKind::Virtual,
        prompt: "hold the marker".into(),
        scripted_latency_s: 0.0,
    };
    let mut station = Station::build(&rig, options, Some(Box::new(policy)))?;
    let sim = station.sim.as_ref().ok_or_else(|| anyhow::anyhow!("needs a sim rig"))?;
    let task = match physics {
        true => TakeoverTask::Physics(PhysicsHold::new(sim.robot.clone())),
        false => TakeoverTask::Kinematic(HoldTask::new(spec)),
    };
    let (tx, rx) = crossbeam_channel::unbounded();
    let task = Arc::new(Mutex::new(task));
    let takeover_ns = Arc::new(Mutex::new(None));
    let operator_grip = task.lock().unwrap_or_else(|p| p.into_inner()).grip();
    let agent = OperatorAgent {
        variant,
        script,
        spec,
        task: task.clone(),
        operator: sim.operator.clone(),
        commands: tx,
        phase: if physics { Phase::Picking } else { Phase::Watching },
        takeover_ns: takeover_ns.clone(),
        correction_ns: secs_to_ns(4.0),
        held,
        operator_grip,
    };
    let (collector, collected) = FrameCollector::new();
    station.control_loop = station.control_loop.with_inbox(rx);
    let control_loop = &mut station.control_loop;
    control_loop.add_observer(Box::new(agent));
    control_loop.add_observer(Box::new(collector));
    if physics {
        control_loop.schedule(secs_to_ns(0.2), LoopCommand::Control(ControlRequest::EngageTeleop));
        let pick = SimAction::OperatorMarker { side: HOLD_SIDE, motion: MarkerMotion::Pick };
        // After the engage blend, so both variants pick from the same hand.
        control_loop.schedule(secs_to_ns(0.2 + engage_blend_s + 0.3), LoopCommand::Sim(pick));
    } else {
        control_loop.schedule(secs_to_ns(0.1), LoopCommand::Control(ControlRequest::StartPolicy));
    }
    let limit_s = if physics { PICK_PATIENCE_S + 20.0 } else { 20.0 };
    let handle = station.control_loop.spawn(Some(secs_to_ns(limit_s)))?;
    handle.join().map_err(|_| anyhow::anyhow!("the control thread panicked"))?;

    let task = task.lock().unwrap_or_else(|p| p.into_inner());
    let takeover = *takeover_ns.lock().unwrap_or_else(|p| p.into_inner());
    let takeover = match takeover {
        Some(t) => t,
        None if physics && !task.was_picked() => return Ok(TakeoverRun::without_pick(seed, variant)),
        None => anyhow::bail!("seed {seed}: the operator never took over"),
    };
    let c = collected.lock().unwrap_or_else(|p| p.into_inner());
    let after: Vec<&Frame> = c.frames.iter().filter(|f| f.time_ns >= takeover).collect();
    let hand = Block::hand(HOLD_SIDE);
    let peak = after.windows(2).map(|w| w[1].requested.block_max_abs_diff(&w[0].requested, hand)).fold(0.0, f64::max);
    let rate_limited = after.iter().filter(|f| f.safety.rate_limited_joints > 0).count() as u64;
    let grip = task.grip();
    let threshold = session.dagger.align_threshold_rad;
    let aligned_since = after.iter().find(|f| {
        let op = f.operator.block(hand);
        gripping_joints().all(|j| (op[j] - grip[j]).abs() < threshold)
    });
    let realignment_s = aligned_since.map(|f| ns_to_secs(f.time_ns - takeover)).unwrap_or(4.0);
    let aligned_at_takeover = c.events.iter().any(|e| matches!(e.kind, EventKind::Takeover { aligned: true, .. }));
    Ok(TakeoverRun {
        seed,
        variant,
        takeover_s: ns_to_secs(takeover - VIRTUAL_EPOCH_NS),
        aligned_at_takeover,
        peak_requested_step_rad: peak,
        rate_limited_frames: rate_limited,
        realignment_s,
        success: task.success(),
        picked: true,
    })
}

impl TakeoverRun {
    fn without_pick(seed: u64, variant: TakeoverVariant) -> TakeoverRun {
        TakeoverRun {
            seed,
            variant,
            takeover_s: 0.0,
            aligned_at_takeover: false,
            peak_requested_step_rad: 0.0,
            rate_limited_frames: 0,
            realignment_s: 0.0,
            success: false,
            picked: false,
        }
    }
}

fn summarise(variant: TakeoverVariant, runs: &[TakeoverRun]) -> VariantSummary {
    let mine: Vec<&TakeoverRun> = runs.iter().filter(|r| r.variant == variant).collect();
    let n = mine.len().max(1) as f64;
    VariantSummary {
        variant,
        runs: mine.len(),
        success_rate: mine.iter().filter(|r| r.success).count() as f64 / n,
        mean_peak_requested_step_rad: mine.iter().map(|r| r.peak_requested_step_rad).sum::<f64>() / n,
        max_peak_requested_step_rad: mine.iter().map(|r| r.peak_requested_step_rad).fold(0.0, f64::max),
        mean_rate_limited_frames: mine.iter().map(|r| r.rate_limited_frames as f64).sum::<f64>() / n,
        mean_realignment_s: mine.iter().map(|r| r.realignment_s).sum::<f64>() / n,
    }
}

/// Run both variants over `seeds` seeded episodes.
pub fn run_experiment(rig: &LoadedRig, seeds: u64) -> anyhow::Result<TakeoverReport> {
    let mut runs = Vec::new();
    let mut seeds_without_pick = Vec::new();
    for seed in 0..seeds {
        let mut pair = Vec::new();
        for variant in [TakeoverVariant::Direct, TakeoverVariant::RollbackAlignBlend] {
            pair.push(run_one(rig, seed, variant)?);
        }
        // Both variants must start from a marker in the hand, or the seed compares nothing.
        match pair.iter().all(|r| r.picked) {
            true => runs.extend(pair),
            false => seeds_without_pick.push(seed),
        }
    }
    let direct = summarise(TakeoverVariant::Direct, &runs);
    let blend = summarise(TakeoverVariant::RollbackAlignBlend, &runs);
    let favours_blend = blend.mean_peak_requested_step_rad < direct.mean_peak_requested_step_rad
        && blend.mean_rate_limited_frames < direct.mean_rate_limited_frames
        && blend.mean_realignment_s < direct.mean_realignment_s
        && blend.success_rate > direct.success_rate;
    let task = if rig.config.is_physics() { "physics-hold-marker" } else { "sim-hold-marker" };
    Ok(TakeoverReport { task, seeds, seeds_without_pick, direct, rollback_align_blend: blend, favours_blend, runs })
}
