//! The control loop: once per period it reads the latest device samples, steps the control core,
//! drives the robot and hands the tick to its observers (recorder, summary, UI). It runs on its own
//! named thread and never waits on I/O: devices are latest-value reads, the policy source answers at
//! once, observers only enqueue.

use super::cameras::CameraHub;
use super::episodes::{EpisodeAction, EpisodeRecorder};
use super::observer::{TickObserver, TickReport};
use super::rig::{DeviceSet, SimHandles};
use crate::clock::Clock;
use crate::control::PolicySource;
use crate::control::teleop::block_array;
use crate::control::{ControlCore, ControlInputs, ControlRequest};
use crate::layout::Side;
use crate::layout::{ARM_DOF, Block, HAND_DOF};
use crate::sim::camera::{SceneState, WorldScene};
use crate::sim::marker_grasp::{GraspLook, MarkerMotion};
use crate::sim::operator::{Dropout, HandIntent, SimDevice};
use crate::sim::scripted_policy::ScriptedFault;
use crossbeam_channel::Receiver;
use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// A fault a scenario injects into the simulated rig.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum SimAction {
    TrackerDropout {
        side: Side,
        duration_s: f64,
    },
    GloveDropout {
        side: Side,
        duration_s: f64,
    },
    /// The robot stops reporting state.
    RobotSilence {
        duration_s: f64,
    },
    /// Press or release the robot's own e-stop.
    RobotEStop {
        pressed: bool,
    },
    /// The operator moves their hands to match the robot's held hands, at a human speed.
    OperatorAlign {
        speed_rad_per_s: f64,
    },
    /// The operator moves freely again.
    OperatorFree,
    /// The operator picks up, carries, takes or lets go of the marker with one hand (physics
    /// rig; ignored without one).
    OperatorMarker {
        side: Side,
        motion: MarkerMotion,
    },
}

/// Something for the loop to do at a tick.
#[derive(Clone, Debug, PartialEq)]
pub enum LoopCommand {
    Control(ControlRequest),
    Sim(SimAction),
    /// Make the local scripted policy misbehave (ignored for other sources).
    PolicyFault(ScriptedFault),
    /// Tell the policy source about its episodes (residual RL's labels and J).
    Source(crate::control::SourceCommand),
    /// Start, stop, discard, re-record or label an episode (ignored when nothing records).
    Episode(EpisodeAction),
    Stop,
}

/// How long the virtual-clock runner waits in real time for a remote policy before it counts as
/// silent; the core's own timeout then applies in virtual time.
const VIRTUAL_POLICY_WAIT: Duration = Duration::from_secs(10);

/// The loop and everything it owns.
pub(crate) struct ControlLoop {
    pub core: ControlCore,
    devices: DeviceSet,
    cameras: CameraHub,
    policy: Option<Box<dyn PolicySource>>,
    policy_outstanding: bool,
    clock: Arc<dyn Clock>,
    schedule: VecDeque<(u64, LoopCommand)>,
    inbox: Option<Receiver<LoopCommand>>,
    /// Set by anyone, taken every tick: an e-stop that no full inbox can refuse.
    estop_line: Option<Arc<AtomicBool>>,
    observers: Vec<Box<dyn TickObserver>>,
    period_ns: u64,
    start_ns: u64,
    ticks: u64,
    prompt: String,
    last_tracker_ns: [Option<u64>; 2],
    last_glove_ns: [Option<u64>; 2],
    stopped: bool,
    scripted_fault_hook: Option<Box<dyn FnMut(ScriptedFault) + Send>>,
    episodes: Option<EpisodeRecorder>,
}

impl ControlLoop {
    pub fn new(core: ControlCore, mut devices: DeviceSet, clock: Arc<dyn Clock>) -> Self {
        let period_ns = core.config().control.period_ns();
        let cameras = CameraHub::new(std::mem::take(&mut devices.cameras), clock.clone());
        let start_ns = clock.now_ns();
        ControlLoop {
            core,
            devices,
            cameras,
            policy: None,
            policy_outstanding: false,
            clock,
            schedule: VecDeque::new(),
            inbox: None,
            estop_line: None,
            observers: Vec::new(),
            period_ns,
            start_ns,
            ticks: 0,
            prompt: String::new(),
            last_tracker_ns: [None; 2],
            last_glove_ns: [None; 2],
            stopped: false,
            scripted_fault_hook: None,
            episodes: None,
        }
    }

    pub(crate) fn with_policy(mut self, policy: Box<dyn PolicySource>) -> Self {
        self.policy = Some(policy);
        self
    }

    /// Called when a scenario asks the scripted policy to misbehave.
    pub(crate) fn with_scripted_fault_hook(mut self, hook: Box<dyn FnMut(ScriptedFault) + Send>) -> Self {
        self.scripted_fault_hook = Some(hook);
        self
    }

    pub(crate) fn with_prompt(mut self, prompt: &str) -> Self {
        self.prompt = prompt.to_string();
        self
    }

    /// An e-stop line beside the inbox: setting it e-stops the robot at the next tick.
    pub(crate) fn with_estop_line(mut self, line: Arc<AtomicBool>) -> Self {
        self.estop_line = Some(line);
        self
    }

    pub(crate) fn with_inbox(mut self, inbox: Receiver<LoopCommand>) -> Self {
        self.inbox = Some(inbox);
        self
    }

    /// Record episodes through this recorder.
    pub(crate) fn with_episodes(mut self, episodes: EpisodeRecorder) -> Self {
        self.record_episodes(episodes);
        self
    }

    pub(crate) fn record_episodes(&mut self, episodes: EpisodeRecorder) {
        self.episodes = Some(episodes);
    }

    /// Carry out an episode action now, between runs of the loop: a headless driver's stop with
    /// the label its judge gave once the episode's frames were in.
    pub(crate) fn episode_action(&mut self, action: EpisodeAction) {
        let now = self.clock.now_ns();
        self.apply(LoopCommand::Episode(action), now, &mut Vec::new());
    }

    pub(crate) fn add_observer(&mut self, observer: Box<dyn TickObserver>) {
        self.observers.push(observer);
    }

    /// Queue a command for the first tick at or after `at_ns` (time since the loop started).
    pub fn schedule(&mut self, after_start_ns: u64, command: LoopCommand) {
        let at = self.start_ns + after_start_ns;
        let pos = self.schedule.iter().position(|(t, _)| *t > at).unwrap_or(self.schedule.len());
        self.schedule.insert(pos, (at, command));
    }

    pub(crate) fn start_ns(&self) -> u64 {
        self.start_ns
    }

    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    fn apply(&mut self, command: LoopCommand, now_ns: u64, requests: &mut Vec<ControlRequest>) {
        match command {
            LoopCommand::Control(r) => requests.push(r),
            LoopCommand::Stop => self.stopped = true,
            LoopCommand::Episode(action) => match self.episodes.as_mut() {
                Some(e) => e.apply(action, now_ns),
                None => tracing::warn!("episode action {action:?} ignored: this station does not record"),
            },
            LoopCommand::Source(c) => {
                if let Some(policy) = self.policy.as_mut() {
                    policy.command(c);
                }
            }
            LoopCommand::PolicyFault(f) => {
                if let Some(hook) = self.scripted_fault_hook.as_mut() {
                    hook(f);
                }
            }
            LoopCommand::Sim(action) => {
                let Some(sim) = &self.devices.sim else { return };
                let window = |device, duration_s: f64| Dropout {
                    device,
                    start_ns: now_ns,
                    end_ns: now_ns + crate::clock::secs_to_ns(duration_s),
                };
                match action {
                    SimAction::TrackerDropout { side, duration_s } => {
                        sim.operator.with(|op| op.add_dropout(window(SimDevice::Tracker(side), duration_s)))
                    }
                    SimAction::GloveDropout { side, duration_s } => {
                        sim.operator.with(|op| op.add_dropout(window(SimDevice::Glove(side), duration_s)))
                    }
                    SimAction::RobotSilence { duration_s } => sim
                        .robot
                        .with(|r| r.faults_mut().silent_until_ns = now_ns + crate::clock::secs_to_ns(duration_s)),
                    SimAction::RobotEStop { pressed } => sim.robot.with(|r| r.faults_mut().estop = pressed),
                    SimAction::OperatorAlign { speed_rad_per_s } => {
                        let robot_q = self.core.last_command().unwrap_or_default();
                        sim.operator.with(|op| {
                            for side in Side::BOTH {
                                let target = block_array::<HAND_DOF>(&robot_q, Block::hand(side));
                                let from = op.hand_joints(side, now_ns);
                                let intent = HandIntent::Match { target, from, start_ns: now_ns, speed_rad_per_s };
                                op.set_intent(side, intent);
                            }
                        })
                    }
                    SimAction::OperatorMarker { side, motion } => self.operator_moves(sim, side, motion, 1, now_ns),
                    SimAction::OperatorFree => sim.operator.with(|op| {
                        for side in Side::BOTH {
                            op.release_to_free(side, now_ns);
                        }
                    }),
                }
            }
        }
    }

    /// The simulated operator looks at the marker and at the robot's flange and plans `motion`
    /// (try `attempt`) with `side` (physics rig only).
    fn operator_moves(&self, sim: &SimHandles, side: Side, motion: MarkerMotion, attempt: u32, now_ns: u64) {
        let seen = sim.robot.with(|r| {
            let arm = block_array::<ARM_DOF>(r.true_q(), Block::arm(side));
            r.physics().map(|w| (w.marker_pose().position_m, w.marker_axis(), arm))
        });
        if let Some((centre, axis, arm)) = seen {
            let flange = self.core.retargeter().world_from_ee(side, &arm);
            sim.operator.with(|op| op.start_marker_motion(side, motion, centre, axis, flange, attempt, now_ns));
        }
    }

    /// After a simulated pick's lift or turn the operator looks at the marker, and does the
    /// motion again if it fell short.
    fn watch_operator_grasps(&self, now_ns: u64) {
        let Some(sim) = &self.devices.sim else { return };
        for side in Side::BOTH {
            if !sim.operator.with(|op| op.marker_look_due(side, now_ns)) {
                continue;
            }
            let seen = sim.robot.with(|r| r.physics().map(|w| (w.marker_pose().position_m.z, w.marker_axis())));
            let Some((z, axis)) = seen else { continue };
            if let GraspLook::TryAgain(motion, attempt) = sim.operator.with(|op| op.looked_at_marker(side, z, &axis)) {
                tracing::debug!("simulated operator: {motion:?} again (try {attempt}) with the {side:?} hand");
                self.operator_moves(sim, side, motion, attempt, now_ns);
            }
        }
    }

    /// Run one tick at the clock's current time.
    pub fn tick(&mut self) {
        let now_ns = self.clock.now_ns();
        let mut requests = Vec::new();
        // First, so nothing queued in the same tick can act before it.
        if self.estop_line.as_ref().is_some_and(|l| l.swap(false, Ordering::AcqRel)) {
            requests.push(ControlRequest::EStop);
        }
        while let Some((at, _)) = self.schedule.front() {
            if *at > now_ns {
                break;
            }
            if let Some((_, cmd)) = self.schedule.pop_front() {
                self.apply(cmd, now_ns, &mut requests);
            }
        }
        let inbox: Vec<LoopCommand> = self.inbox.as_ref().map(|rx| rx.try_iter().collect()).unwrap_or_default();
        for cmd in inbox {
            self.apply(cmd, now_ns, &mut requests);
        }
        self.watch_operator_grasps(now_ns);

        let external_alarms = self.episodes.as_mut().map(|e| e.take_alarms()).unwrap_or_default();
        let mut inputs = ControlInputs { requests, external_alarms, ..Default::default() };
        inputs.robot = self.devices.robot.state(now_ns);
        let mut new_trackers = Vec::new();
        let mut new_gloves = Vec::new();
        for side in Side::BOTH {
            let i = side.index();
            inputs.trackers[i] = self.devices.trackers.latest(side, now_ns);
            inputs.gloves[i] = self.devices.gloves.latest(side, now_ns);
            if let Some(t) = &inputs.trackers[i]
                && self.last_tracker_ns[i] != Some(t.capture_ns)
            {
                self.last_tracker_ns[i] = Some(t.capture_ns);
                new_trackers.push((side, t.clone()));
            }
            if let Some(g) = &inputs.gloves[i]
                && self.last_glove_ns[i] != Some(g.capture_ns)
            {
                self.last_glove_ns[i] = Some(g.capture_ns);
                new_gloves.push((side, g.clone()));
            }
        }
        if let Some(policy) = self.policy.as_mut() {
            inputs.policy_reply = if self.clock.is_virtual() && self.policy_outstanding {
                policy.wait_reply(now_ns, VIRTUAL_POLICY_WAIT)
            } else {
                policy.poll(now_ns)
            };
            if inputs.policy_reply.is_some() {
                self.policy_outstanding = false;
            }
        }

        let mut output = self.core.step(&inputs, now_ns);
        if let Some(cmd) = &output.command {
            self.devices.robot.send_command(cmd, now_ns);
        }
        if let (Some(sim), Some(state)) = (&self.devices.sim, &inputs.robot) {
            let mut scene = sim.scene.get().unwrap_or_default();
            scene.robot_q = state.value.q;
            let geometry = sim.robot.with(|r| r.physics().map(|w| w.scene_geometry()));
            scene.world = geometry.map(|geometry| {
                let flange = |side| {
                    let arm = block_array::<ARM_DOF>(&state.value.q, Block::arm(side));
                    self.core.retargeter().world_from_ee(side, &arm)
                };
                WorldScene { geometry, flanges: Side::BOTH.map(flange) }
            });
            sim.scene.put(SceneState { ..scene });
        }
        let new_images = self.cameras.poll(now_ns);
        if let Some(mut request) = output.policy_request.clone() {
            request.images = self.cameras.latest_images();
            request.prompt = self.prompt.clone();
            output.latency.camera_age_ms =
                self.cameras.oldest_capture_ns().map(|t| crate::clock::ns_to_secs(now_ns.saturating_sub(t)) * 1e3);
            if let Some(policy) = self.policy.as_mut() {
                policy.request(request);
                self.policy_outstanding = true;
            }
        }

        let report = TickReport {
            now_ns,
            core: &self.core,
            output: &output,
            new_trackers,
            new_gloves,
            new_images,
            policy_reply: inputs.policy_reply.as_ref(),
        };
        for observer in &mut self.observers {
            observer.observe(&report);
        }
        if let Some(episodes) = self.episodes.as_mut() {
            episodes.observe(&report);
        }
        self.ticks += 1;
    }

    /// Tick at the loop rate until `duration_ns` has passed (or forever), or a Stop command.
    pub(crate) fn run_for(&mut self, duration_ns: Option<u64>) {
        while !self.stopped {
            let deadline = self.start_ns + self.ticks * self.period_ns;
            if let Some(d) = duration_ns
                && deadline >= self.start_ns + d
            {
                break;
            }
            self.clock.sleep_until_ns(deadline);
            self.tick();
        }
        self.cameras.stop();
    }

    /// Run on a named thread; the loop is handed back when it ends.
    pub fn spawn(mut self, duration_ns: Option<u64>) -> std::io::Result<std::thread::JoinHandle<ControlLoop>> {
        std::thread::Builder::new().name("control".into()).spawn(move || {
            if !self.clock.is_virtual() {
                crate::realtime::raise_current_thread(crate::realtime::CONTROL_PRIORITY);
            }
            self.run_for(duration_ns);
            self
        })
    }
}
