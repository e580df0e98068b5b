//! `dexloop experiment chunking`: the same policy on the same physics task, executed `sync` (the
//! paper's), `async` and `rtc` against a simulated server delay (`sim::delayed_policy`), on the
//! virtual clock. The operator picks the marker up by teleoperation; once it has been held for a
//! second and a half the policy takes the robot over and carries the marker 12 cm sideways and
//! 8 cm up (`sim::carry_task`). The marker alone decides: the task is complete when the marker is
//! within 2 cm of where the carry takes it while the right hand holds it off the table, and a
//! success when that is still so at the end.
//!
//! Reported per mode: hold ticks after the first chunk, the largest executed step (all joints)
//! at splices and inside chunks, frames the safety stage rate-limited, the time to complete and
//! the success rate. A fourth row runs `rtc` against a server that ignores the extension keys,
//! as openpi's own server does.

use super::takeover::{PICK_PATIENCE_S, experiment_rig};
use super::takeover_task::{PhysicsHold, TakeoverTask};
use crate::clock::{ns_to_secs, secs_to_ns};
use crate::config::{ChunkExecution, SessionConfig};
use crate::control::teleop::block_array;
use crate::control::{ControlRequest, Frame, Mode};
use crate::layout::{ARM_DOF, Block};
use crate::retarget::Retargeter;
use crate::session::collector::FrameCollector;
use crate::session::control_loop::{LoopCommand, SimAction};
use crate::session::observer::{TickObserver, TickReport};
use crate::session::station::{ClockKind, LoadedRig, Station, StationOptions, VIRTUAL_EPOCH_NS};
use crate::sim::carry_task::{Carry, CarryPolicy};
use crate::sim::delayed_policy::DelayedSource;
use crate::sim::hold_task::{HOLD_SIDE, HeldCommand, SharedHeldCommand};
use crate::sim::marker_grasp::MarkerMotion;
use crate::sim::robot::SharedRobot;
use crossbeam_channel::Sender;
use nalgebra::Point3;
use serde::Serialize;
use std::sync::{Arc, Mutex};

/// How long the policy runs once it has the marker (s).
const CARRY_S: f64 = 6.0;
/// The marker is where the carry takes it when its centre is this close (m).
const ARRIVED_M: f64 = 0.02;
/// At the end it must still be this close (m).
const SUCCESS_M: f64 = 0.03;

/// What to run.
#[derive(Clone, Copy, Debug)]
pub struct ChunkingPlan {
    pub latency_ms: f64,
    pub jitter_ms: f64,
    pub seeds: u64,
    pub first_seed: u64,
}

/// One execution setup: a mode, and whether the server knows the rtc keys.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct Variant {
    pub execution: ChunkExecution,
    pub server_knows_rtc: bool,
}

impl Variant {
    const ALL: [Variant; 4] = [
        Variant { execution: ChunkExecution::Sync, server_knows_rtc: true },
        Variant { execution: ChunkExecution::Async, server_knows_rtc: true },
        Variant { execution: ChunkExecution::Rtc, server_knows_rtc: true },
        Variant { execution: ChunkExecution::Rtc, server_knows_rtc: false },
    ];

    fn name(self) -> String {
        match (self.execution, self.server_knows_rtc) {
            (ChunkExecution::Rtc, false) => "rtc, server ignores the keys".into(),
            (e, _) => e.name().into(),
        }
    }
}

/// One seeded run.
#[derive(Clone, Debug, Serialize)]
pub struct ChunkingRun {
    pub seed: u64,
    pub variant: String,
    pub success: bool,
    /// From the policy's start to the marker's arrival (s), if it arrived.
    pub completion_s: Option<f64>,
    /// Policy-mode ticks without a chunk frame after the first chunk started.
    pub hold_ticks: u64,
    pub requests: u64,
    pub max_splice_step_rad: f64,
    pub max_inside_step_rad: f64,
    pub rate_limited_frames: u64,
    /// Share of the carry still to go (marker to goal, over its start), per tick from the
    /// policy's start: (ms, share).
    #[serde(skip)]
    pub to_go: Vec<(f64, f64)>,
}

/// One variant over every seed.
#[derive(Clone, Debug, Serialize)]
pub struct VariantSummary {
    pub variant: String,
    pub runs: usize,
    pub success_rate: f64,
    /// Over the runs whose marker arrived.
    pub mean_completion_s: Option<f64>,
    pub arrived: usize,
    pub mean_hold_ticks: f64,
    pub max_hold_ticks: u64,
    pub mean_requests: f64,
    pub max_splice_step_rad: f64,
    pub max_inside_step_rad: f64,
    pub rate_limited_frames: u64,
}

#[derive(Clone, Debug, Serialize)]
pub struct ChunkingReport {
    pub task: &'static str,
    pub latency_ms: f64,
    pub jitter_ms: f64,
    pub seeds: u64,
    pub first_seed: u64,
    /// Seeds whose pick failed: the policy never ran, in any mode.
    pub seeds_without_pick: Vec<u64>,
    pub variants: Vec<VariantSummary>,
    pub runs: Vec<ChunkingRun>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    Picking,
    Carrying { since_ns: u64 },
    Done,
}

/// What the run learned about the marker.
#[derive(Clone, Debug, Default)]
struct Outcome {
    policy_start_ns: Option<u64>,
    arrived_ns: Option<u64>,
    success: bool,
    to_go: Vec<(f64, f64)>,
}

/// Watches the pick, hands the marker to the policy, and judges the carry from the marker.
struct CarryWatcher {
    task: TakeoverTask,
    robot: SharedRobot,
    retarget: Retargeter,
    held: SharedHeldCommand,
    commands: Sender<LoopCommand>,
    phase: Phase,
    goal: Option<Point3<f64>>,
    /// How far the carry takes the marker (m).
    carry_m: f64,
    outcome: Arc<Mutex<Outcome>>,
}

impl CarryWatcher {
    fn send(&self, command: LoopCommand) {
        // The loop owns the receiver for its whole life; a send can only fail after it stopped.
        let _ = self.commands.send(command);
    }

    fn marker(&self) -> Option<Point3<f64>> {
        self.robot.with(|r| r.physics().map(|w| w.marker_pose().position_m))
    }

    fn start_policy(&mut self, frame: &Frame, now_ns: u64) {
        let arm = block_array::<ARM_DOF>(&frame.executed, Block::arm(HOLD_SIDE));
        let carry = Carry::plan(&self.retarget, &arm);
        self.goal = self.marker().map(|m| m + carry.flange_shift_m);
        self.carry_m = carry.flange_shift_m.norm();
        *self.held.lock().unwrap_or_else(|p| p.into_inner()) =
            Some(HeldCommand { command: frame.executed, drift_start_s: f64::INFINITY });
        self.task.policy_starts(frame, now_ns);
        self.send(LoopCommand::Control(ControlRequest::StartPolicy));
        self.outcome.lock().unwrap_or_else(|p| p.into_inner()).policy_start_ns = Some(now_ns);
        self.phase = Phase::Carrying { since_ns: now_ns };
    }
}

impl TickObserver for CarryWatcher {
    fn observe(&mut self, report: &TickReport) {
        let now = report.now_ns;
        let Some(frame) = &report.output.frame else { return };
        self.task.observe(frame, now);
        match self.phase {
            Phase::Picking if self.task.picked_up(now) => self.start_policy(frame, now),
            Phase::Picking if ns_to_secs(now - VIRTUAL_EPOCH_NS) > PICK_PATIENCE_S => {
                self.send(LoopCommand::Stop);
                self.phase = Phase::Done;
            }
            Phase::Carrying { since_ns } => {
                let distance = match (self.marker(), self.goal) {
                    (Some(at), Some(goal)) => (at - goal).norm(),
                    _ => f64::INFINITY,
                };
                let near = |m: f64| distance < m && self.task.success();
                let mut outcome = self.outcome.lock().unwrap_or_else(|p| p.into_inner());
                let shift = self.carry_m.max(1e-9);
                outcome.to_go.push((ns_to_secs(now - since_ns) * 1e3, (distance / shift).min(1.0)));
                if outcome.arrived_ns.is_none() && near(ARRIVED_M) {
                    outcome.arrived_ns = Some(now);
                }
                if ns_to_secs(now - since_ns) >= CARRY_S {
                    outcome.success = near(SUCCESS_M);
                    drop(outcome);
                    self.send(LoopCommand::Stop);
                    self.phase = Phase::Done;
                }
            }
            _ => {}
        }
    }
}

/// Run one seed with one variant; `None` if the operator never got the marker up.
pub(crate) fn run_one(
    rig: &LoadedRig,
    seed: u64,
    variant: Variant,
    plan: &ChunkingPlan,
) -> anyhow::Result<Option<ChunkingRun>> {
    anyhow::ensure!(rig.config.is_physics(), "experiment chunking needs the physics rig (devices/sim_physics.toml)");
    // The takeover experiment's: no cameras (nobody looks at them here), three tries at the pick.
    let rig = experiment_rig(rig);
    let mut session = SessionConfig::default();
    session.policy.execution = variant.execution;
    let engage_blend_s = session.dagger.blend_s;
    let retarget = Retargeter::from_rig(&rig.config, &rig.dir)?;
    let held = SharedHeldCommand::default();
    let carry = CarryPolicy::new(retarget.clone(), held.clone(), session.chunk.horizon, session.control.rate_hz);
    let mut policy = DelayedSource::new(carry, plan.latency_ms * 1e-3, plan.jitter_ms * 1e-3, seed);
    if !variant.server_knows_rtc {
        policy = policy.ignoring_rtc();
    }
    let options = StationOptions {
        session,
        seed,
        clock: ClockKind::Virtual,
        prompt: "carry the marker".into(),
        scripted_latency_s: 0.0,
    };
    let mut station = Station::build(&rig, options, Some(Box::new(policy)))?;
    let sim = station.sim.as_ref().ok_or_else(|| anyhow::anyhow!("needs a sim rig"))?;
    let (tx, rx) = crossbeam_channel::unbounded();
    let outcome = Arc::new(Mutex::new(Outcome::default()));
    let watcher = CarryWatcher {
        task: TakeoverTask::Physics(PhysicsHold::new(sim.robot.clone())),
        robot: sim.robot.clone(),
        retarget,
        held,
        commands: tx,
        phase: Phase::Picking,
        goal: None,
        carry_m: 0.0,
        outcome: outcome.clone(),
    };
    let (collector, collected) = FrameCollector::new();
    station.control_loop = station.control_loop.with_inbox(rx);
    let control_loop = &mut station.control_loop;
    control_loop.add_observer(Box::new(watcher));
    control_loop.add_observer(Box::new(collector));
    control_loop.schedule(secs_to_ns(0.2), LoopCommand::Control(ControlRequest::EngageTeleop));
    let pick = SimAction::OperatorMarker { side: HOLD_SIDE, motion: MarkerMotion::Pick };
    control_loop.schedule(secs_to_ns(0.2 + engage_blend_s + 0.3), LoopCommand::Sim(pick));
    let handle = station.control_loop.spawn(Some(secs_to_ns(PICK_PATIENCE_S + CARRY_S + 2.0)))?;
    handle.join().map_err(|_| anyhow::anyhow!("the control thread panicked"))?;

    let outcome = std::mem::take(&mut *outcome.lock().unwrap_or_else(|p| p.into_inner()));
    let Some(start) = outcome.policy_start_ns else { return Ok(None) };
    let c = collected.lock().unwrap_or_else(|p| p.into_inner());
    let steps = policy_steps(c.frames.iter().filter(|f| f.time_ns >= start && f.mode == Mode::Policy));
    Ok(Some(ChunkingRun {
        seed,
        variant: variant.name(),
        success: outcome.success,
        completion_s: outcome.arrived_ns.map(|t| ns_to_secs(t - start)),
        hold_ticks: steps.hold_ticks,
        requests: c
            .events
            .iter()
            .filter(|e| e.time_ns >= start && matches!(e.kind, crate::control::EventKind::PolicyRequested { .. }))
            .count() as u64,
        max_splice_step_rad: steps.max_splice,
        max_inside_step_rad: steps.max_inside,
        rate_limited_frames: steps.rate_limited,
        to_go: outcome.to_go,
    }))
}

/// Executed steps of a policy run, split at the splices.
#[derive(Default)]
struct PolicySteps {
    hold_ticks: u64,
    max_splice: f64,
    max_inside: f64,
    rate_limited: u64,
}

/// A splice is the first frame of a chunk after the first chunk (after another chunk's frame, or
/// after a hold); holds count only once the first chunk has started. The first chunk's first step,
/// from the operator's command to the policy's, is the takeover and counts as neither.
fn policy_steps<'a>(frames: impl Iterator<Item = &'a Frame>) -> PolicySteps {
    let mut s = PolicySteps::default();
    let mut previous: Option<&Frame> = None;
    let mut first_chunk = None;
    for f in frames {
        s.rate_limited += u64::from(f.safety.rate_limited_joints > 0);
        match f.policy_frame {
            None if first_chunk.is_some() => s.hold_ticks += 1,
            None => {}
            Some((id, _)) => {
                if let (Some(p), Some(first)) = (previous, first_chunk) {
                    let step = f.executed.max_abs_diff(&p.executed);
                    let splice = id != first && p.policy_frame.is_none_or(|(pid, _)| pid != id);
                    let max = if splice { &mut s.max_splice } else { &mut s.max_inside };
                    *max = max.max(step);
                }
                first_chunk.get_or_insert(id);
            }
        }
        previous = Some(f);
    }
    s
}

fn summarise(variant: Variant, runs: &[ChunkingRun]) -> VariantSummary {
    let name = variant.name();
    let mine: Vec<&ChunkingRun> = runs.iter().filter(|r| r.variant == name).collect();
    let n = mine.len().max(1) as f64;
    let arrived: Vec<f64> = mine.iter().filter_map(|r| r.completion_s).collect();
    VariantSummary {
        variant: name,
        runs: mine.len(),
        success_rate: mine.iter().filter(|r| r.success).count() as f64 / n,
        mean_completion_s: (!arrived.is_empty()).then(|| arrived.iter().sum::<f64>() / arrived.len() as f64),
        arrived: arrived.len(),
        mean_hold_ticks: mine.iter().map(|r| r.hold_ticks as f64).sum::<f64>() / n,
        max_hold_ticks: mine.iter().map(|r| r.hold_ticks).max().unwrap_or(0),
        mean_requests: mine.iter().map(|r| r.requests as f64).sum::<f64>() / n,
        max_splice_step_rad: mine.iter().map(|r| r.max_splice_step_rad).fold(0.0, f64::max),
        max_inside_step_rad: mine.iter().map(|r| r.max_inside_step_rad).fold(0.0, f64::max),
        rate_limited_frames: mine.iter().map(|r| r.rate_limited_frames).sum(),
    }
}

/// Run every variant over the plan's seeds.
pub fn run_experiment(rig: &LoadedRig, plan: &ChunkingPlan) -> anyhow::Result<ChunkingReport> {
    let mut runs = Vec::new();
    let mut seeds_without_pick = Vec::new();
    for seed in plan.first_seed..plan.first_seed + plan.seeds {
        let mut of_seed = Vec::new();
        for variant in Variant::ALL {
            match run_one(rig, seed, variant, plan)? {
                Some(run) => of_seed.push(run),
                None => break,
            }
        }
        // The pick comes before the policy, so it goes the same way in every mode.
        match of_seed.len() == Variant::ALL.len() {
            true => runs.extend(of_seed),
            false => seeds_without_pick.push(seed),
        }
    }
    Ok(ChunkingReport {
        task: "physics-carry-marker",
        latency_ms: plan.latency_ms,
        jitter_ms: plan.jitter_ms,
        seeds: plan.seeds,
        first_seed: plan.first_seed,
        seeds_without_pick,
        variants: Variant::ALL.iter().map(|v| summarise(*v, &runs)).collect(),
        runs,
    })
}

/// The mean share of the carry still to go over time, per variant, as `chunking.png` and `.svg`
/// in `dir`.
pub fn write_plots(report: &ChunkingReport, dir: &std::path::Path) -> anyhow::Result<()> {
    use super::curve_plot::{Curve, svg, write_png};
    const COLOURS: [[u8; 3]; 4] = [[200, 60, 40], [40, 110, 200], [30, 150, 70], [150, 150, 150]];
    let curves: Vec<Curve> = Variant::ALL
        .iter()
        .zip(COLOURS)
        .map(|(v, rgb)| {
            let name = v.name();
            let traces: Vec<&Vec<(f64, f64)>> =
                report.runs.iter().filter(|r| r.variant == name).map(|r| &r.to_go).collect();
            let ticks = traces.iter().map(|t| t.len()).min().unwrap_or(0);
            let points = (0..ticks)
                .map(|k| {
                    let mean = traces.iter().map(|t| t[k].1).sum::<f64>() / traces.len() as f64;
                    (traces[0][k].0, mean)
                })
                .collect();
            Curve { name, rgb, thick: true, points }
        })
        .collect();
    std::fs::create_dir_all(dir)?;
    write_png(&dir.join("chunking.png"), &curves)?;
    let title = format!(
        "share of the carry still to go, mean of {} seeds, server delay {:.0} +- {:.0} ms",
        report.seeds - report.seeds_without_pick.len() as u64,
        report.latency_ms,
        report.jitter_ms
    );
    std::fs::write(dir.join("chunking.svg"), svg(&title, "ms since the policy started", &curves))?;
    Ok(())
}
