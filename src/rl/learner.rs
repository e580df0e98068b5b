//! The background learner of paper Algorithm dexlrl: a named thread ("rl-learner") that appends
//! each labelled episode to the replay buffer (and its file), then runs
//! `rl.updates_per_episode` TD3 steps once the buffer holds `rl.warmup_transitions`: critics only
//! in warm-up, critics and actor once the joint phase is started. After the steps of a joint
//! phase it hands an actor snapshot to the serving side through a latest-value slot, so serving
//! never waits for it.
//!
//! Faults are reported, never propagated into control: a panic or error inside the learner ends
//! the thread with its message in [`LearnerStatus::Failed`]; the serving side keeps its last good
//! snapshot (or the reference alone) and raises an alarm.

use super::replay::{Episode, ReplayBuffer, ReplayError};
use super::snapshot::ActorSnapshot;
use super::td3::{Batch, StepLosses, Td3};
use crate::config::RlConfig;
use crate::devices::slot::LatestSlot;
use crossbeam_channel::{Receiver, Sender, TrySendError};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// Episodes waiting for the learner; a full queue refuses new ones (the caller keeps them).
const QUEUE_EPISODES: usize = 64;

/// The training phase (Algorithm dexlrl's P).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Actor output zero; critics train once the buffer is large enough.
    Warmup,
    /// The actor acts and trains after every critic step.
    Joint,
}

/// What the learner reports after each episode.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub(crate) struct LearnerStatus {
    pub phase: Phase,
    pub episodes: usize,
    pub transitions: usize,
    pub updates: u64,
    /// The last step's losses after each episode's steps.
    pub losses: Vec<LossPoint>,
    /// Set when the learner stopped on a fault.
    pub failed: Option<String>,
}

/// The learner's losses after one episode's gradient steps.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LossPoint {
    /// Gradient steps so far.
    pub updates: u64,
    pub critic: f64,
    /// `None` in warm-up (critics only).
    pub actor: Option<f64>,
    /// Mean Q1 over the batch: the critic's value estimate.
    pub mean_q: f64,
}

/// Why the serving side could not hand something to the learner.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub(crate) enum LearnerFault {
    #[error("the learner is busy: {QUEUE_EPISODES} episodes are already waiting")]
    Busy,
    #[error("the learner has stopped: {0}")]
    Stopped(String),
}

/// Deliberate faults for tests and the fault experiments.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct LearnerFaultPlan {
    /// Panic while processing this (0-based) episode.
    pub panic_on_episode: Option<usize>,
    /// Sleep this long before each gradient step (a slow learner).
    pub step_delay: Duration,
}

enum Command {
    Episode(Episode),
    StartJoint,
}

/// The serving side's end of the learner.
pub(crate) struct Learner {
    commands: Option<Sender<Command>>,
    snapshot: LatestSlot<Arc<ActorSnapshot>>,
    critic: LatestSlot<Arc<ActorSnapshot>>,
    status: LatestSlot<LearnerStatus>,
    processed: Arc<AtomicU64>,
    submitted: u64,
    /// Set on drop: the worker stops at its next step instead of draining the queue.
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Learner {
    /// Start the learner thread with `td3` and `buffer` (which may hold a resumed run).
    pub fn spawn(
        td3: Td3,
        buffer: ReplayBuffer,
        rl: &RlConfig,
        seed: u64,
        faults: LearnerFaultPlan,
    ) -> std::io::Result<Self> {
        let (tx, rx) = crossbeam_channel::bounded(QUEUE_EPISODES);
        let snapshot = LatestSlot::default();
        let critic = LatestSlot::default();
        let status = LatestSlot::default();
        let processed = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let worker = Worker {
            stop: Arc::clone(&stop),
            td3,
            buffer,
            rl: rl.clone(),
            rng: ChaCha8Rng::seed_from_u64(seed),
            phase: Phase::Warmup,
            updates: 0,
            episodes_seen: 0,
            losses: Vec::new(),
            faults,
            snapshot: snapshot.clone(),
            critic: critic.clone(),
            status: status.clone(),
            processed: Arc::clone(&processed),
        };
        worker.publish_status(None);
        let thread = std::thread::Builder::new().name("rl-learner".into()).spawn(move || worker.run(rx))?;
        Ok(Learner {
            commands: Some(tx),
            snapshot,
            critic,
            status,
            processed,
            submitted: 0,
            stop,
            thread: Some(thread),
        })
    }

    /// Queue a labelled episode; never blocks.
    pub(crate) fn submit(&mut self, episode: Episode) -> Result<(), LearnerFault> {
        self.send(Command::Episode(episode))?;
        self.submitted += 1;
        Ok(())
    }

    /// Start the joint phase (the operator's key J).
    pub(crate) fn start_joint(&mut self) -> Result<(), LearnerFault> {
        self.send(Command::StartJoint)
    }

    fn send(&self, command: Command) -> Result<(), LearnerFault> {
        if let Some(reason) = self.stopped() {
            return Err(LearnerFault::Stopped(reason));
        }
        let tx = self.commands.as_ref().ok_or_else(|| LearnerFault::Stopped("shut down".into()))?;
        tx.try_send(command).map_err(|e| match e {
            TrySendError::Full(_) => LearnerFault::Busy,
            TrySendError::Disconnected(_) => LearnerFault::Stopped("the learner thread is gone".into()),
        })
    }

    /// The newest actor snapshot, if any was exported.
    #[cfg(test)]
    pub fn snapshot(&self) -> Option<Arc<ActorSnapshot>> {
        self.snapshot.get()
    }

    /// The slot the learner exports snapshots to, for a serving side that polls it.
    pub(crate) fn snapshot_slot(&self) -> LatestSlot<Arc<ActorSnapshot>> {
        self.snapshot.clone()
    }

    /// The slot of critic Q1 snapshots (after every episode's updates), for the live critic value.
    pub(crate) fn critic_slot(&self) -> LatestSlot<Arc<ActorSnapshot>> {
        self.critic.clone()
    }

    pub fn status(&self) -> Option<LearnerStatus> {
        self.status.get()
    }

    /// Why the learner stopped, if it did.
    pub fn stopped(&self) -> Option<String> {
        if let Some(failed) = self.status().and_then(|s| s.failed) {
            return Some(failed);
        }
        match &self.thread {
            Some(t) if t.is_finished() => Some("the learner thread ended".into()),
            _ => None,
        }
    }

    /// Episodes learned from (or failed on) since the start.
    pub(crate) fn processed(&self) -> u64 {
        self.processed.load(Ordering::Acquire)
    }

    /// Whether every submitted episode has been learned from.
    pub fn idle(&self) -> bool {
        self.processed.load(Ordering::Acquire) >= self.submitted
    }

    /// Wait up to `timeout` of real time until [`Learner::idle`] or stopped. Only headless runs on
    /// the virtual clock call this (simulated time waits for the learner); the robot never does.
    pub(crate) fn wait_idle(&self, timeout: Duration) -> bool {
        wait_until_idle(timeout, || (self.idle(), self.stopped().is_some()))
    }
}

/// Look every millisecond, up to `timeout`, until `look` says (idle, stopped) is idle or stopped;
/// whether it ended idle.
pub(crate) fn wait_until_idle(timeout: Duration, mut look: impl FnMut() -> (bool, bool)) -> bool {
    let deadline = std::time::Instant::now() + timeout;
    loop {
        let (idle, stopped) = look();
        if idle || stopped || std::time::Instant::now() >= deadline {
            return idle;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

impl Drop for Learner {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        self.commands = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct Worker {
    td3: Td3,
    buffer: ReplayBuffer,
    rl: RlConfig,
    rng: ChaCha8Rng,
    phase: Phase,
    updates: u64,
    episodes_seen: usize,
    losses: Vec<LossPoint>,
    faults: LearnerFaultPlan,
    snapshot: LatestSlot<Arc<ActorSnapshot>>,
    critic: LatestSlot<Arc<ActorSnapshot>>,
    status: LatestSlot<LearnerStatus>,
    processed: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
}

#[derive(Debug, thiserror::Error)]
enum WorkerError {
    #[error(transparent)]
    Replay(#[from] ReplayError),
    #[error(transparent)]
    Update(#[from] super::td3::UpdateError),
    #[error(transparent)]
    Snapshot(#[from] super::snapshot::SnapshotError),
}

impl Worker {
    fn run(mut self, rx: Receiver<Command>) {
        let status = self.status.clone();
        let processed = Arc::clone(&self.processed);
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || {
            while let Ok(command) = rx.recv() {
                if self.stop.load(Ordering::Acquire) {
                    return;
                }
                let result = match command {
                    Command::StartJoint => {
                        self.phase = Phase::Joint;
                        self.publish_status(None);
                        Ok(())
                    }
                    Command::Episode(e) => {
                        let r = self.learn_from(e);
                        self.processed.fetch_add(1, Ordering::AcqRel);
                        r
                    }
                };
                if let Err(e) = result {
                    self.publish_status(Some(e.to_string()));
                    return;
                }
            }
        }));
        if let Err(panic) = outcome {
            let message = crate::thread_panic::panic_message(panic.as_ref());
            let mut last = status.get().unwrap_or(LearnerStatus {
                phase: Phase::Warmup,
                episodes: 0,
                transitions: 0,
                updates: 0,
                losses: Vec::new(),
                failed: None,
            });
            last.failed = Some(format!("learner panicked: {message}"));
            status.put(last);
            // Let a waiting headless runner see the end of the work.
            processed.store(u64::MAX, Ordering::Release);
        }
    }

    fn learn_from(&mut self, episode: Episode) -> Result<(), WorkerError> {
        if self.faults.panic_on_episode == Some(self.episodes_seen) {
            panic!("fault plan: panic on episode {}", self.episodes_seen);
        }
        self.episodes_seen += 1;
        self.buffer.push(episode)?;
        if self.buffer.len() >= self.rl.warmup_transitions {
            let joint = self.phase == Phase::Joint;
            let mut last: Option<StepLosses> = None;
            for _ in 0..self.rl.updates_per_episode {
                if self.stop.load(Ordering::Acquire) {
                    return Ok(());
                }
                if !self.faults.step_delay.is_zero() {
                    std::thread::sleep(self.faults.step_delay);
                }
                let batch = self.batch();
                last = Some(self.td3.step(&batch, joint)?);
                self.updates += 1;
            }
            if let Some(l) = last {
                self.losses.push(LossPoint {
                    updates: self.updates,
                    critic: l.critic,
                    actor: l.actor,
                    mean_q: l.mean_q,
                });
            }
            self.critic.put(Arc::new(ActorSnapshot::from_critic(
                &self.td3.critics()?.q1,
                self.td3.value_range(),
                self.updates,
            )?));
            if joint {
                let snapshot = ActorSnapshot::from_actor(self.td3.actor()?, self.updates)?;
                self.snapshot.put(Arc::new(snapshot));
            }
        }
        self.publish_status(None);
        Ok(())
    }

    fn batch(&mut self) -> Batch {
        let samples = self.buffer.sample(self.rl.batch_size, &mut self.rng);
        let mut b = Batch { size: samples.len(), ..Batch::default() };
        for s in &samples {
            let Some((now, next)) = self.buffer.step_pair(s) else { continue };
            let next = next.unwrap_or(now);
            b.token.extend(&now.token);
            b.state.extend(&now.state);
            b.reference.extend(&now.reference);
            b.residual.extend(&now.residual);
            b.reward.push(s.reward);
            b.done.push(if s.done { 1.0 } else { 0.0 });
            b.next_token.extend(&next.token);
            b.next_state.extend(&next.state);
            b.next_reference.extend(&next.reference);
            let dropped = self.rng.random_bool(self.rl.reference_dropout);
            b.keep_reference.push(if dropped { 0.0 } else { 1.0 });
        }
        b
    }

    fn publish_status(&self, failed: Option<String>) {
        self.status.put(LearnerStatus {
            phase: self.phase,
            episodes: self.buffer.episode_count(),
            transitions: self.buffer.len(),
            updates: self.updates,
            losses: self.losses.clone(),
            failed,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ChunkConfig;
    use crate::rl::replay::{Step, StepDims};
    use crate::rl::residual::ResidualSpace;
    use crate::rl::td3::LearnerDims;
    use burn::tensor::Device;

    const H: usize = 6;

    fn setup(faults: LearnerFaultPlan) -> Learner {
        let rl = RlConfig {
            hidden_dim: 16,
            warmup_transitions: 4,
            updates_per_episode: 5,
            batch_size: 8,
            ..RlConfig::default()
        };
        let chunk = ChunkConfig { horizon: H, executed: 4 };
        let space = ResidualSpace::latent(&rl, &chunk);
        let td3 = Td3::new(space, LearnerDims { token: 4, state: 54 }, &rl, 1, &Device::flex());
        let dims = StepDims { token: 4, state: 54, reference: 32, horizon: H, residual: 32 };
        Learner::spawn(td3, ReplayBuffer::new(dims, &rl), &rl, 2, faults).unwrap()
    }

    fn episode(steps: usize, success: bool) -> Episode {
        let step = |k: usize| Step {
            token: vec![k as f32 * 0.1; 4],
            state: vec![0.0; 54],
            reference: vec![0.01; H * 32],
            residual: vec![0.001; H * 32],
        };
        Episode { steps: (0..steps).map(step).collect(), success }
    }

    #[test]
    fn warmup_trains_critics_then_the_joint_phase_exports_snapshots() {
        let mut learner = setup(LearnerFaultPlan::default());
        learner.submit(episode(3, false)).unwrap();
        assert!(learner.wait_idle(Duration::from_secs(30)));
        let s = learner.status().unwrap();
        assert_eq!((s.phase, s.episodes, s.transitions, s.updates), (Phase::Warmup, 1, 3, 0), "below warm-up size");
        learner.submit(episode(3, true)).unwrap();
        assert!(learner.wait_idle(Duration::from_secs(30)));
        let s = learner.status().unwrap();
        assert_eq!(s.updates, 5);
        assert!(s.losses.last().is_some_and(|l| l.actor.is_none()), "critics only in warm-up");
        assert!(learner.snapshot().is_none(), "no actor exported in warm-up");
        learner.start_joint().unwrap();
        learner.submit(episode(2, true)).unwrap();
        assert!(learner.wait_idle(Duration::from_secs(30)));
        let s = learner.status().unwrap();
        assert_eq!((s.phase, s.updates), (Phase::Joint, 10));
        assert!(s.losses.last().is_some_and(|l| l.actor.is_some()));
        assert_eq!(learner.snapshot().map(|a| a.version), Some(10));
    }

    #[test]
    fn a_panicking_learner_is_reported_and_its_last_snapshot_stays() {
        let mut learner = setup(LearnerFaultPlan { panic_on_episode: Some(2), ..Default::default() });
        learner.start_joint().unwrap();
        learner.submit(episode(4, true)).unwrap();
        learner.submit(episode(4, false)).unwrap();
        assert!(learner.wait_idle(Duration::from_secs(30)));
        assert_eq!(learner.snapshot().map(|a| a.version), Some(10));
        learner.submit(episode(4, true)).unwrap();
        learner.wait_idle(Duration::from_secs(30));
        let reason = learner.stopped().unwrap();
        assert!(reason.contains("panicked") && reason.contains("episode 2"), "{reason}");
        assert!(matches!(learner.submit(episode(1, true)), Err(LearnerFault::Stopped(_))));
        assert_eq!(learner.snapshot().map(|a| a.version), Some(10), "the last good actor is kept");
    }

    #[test]
    fn a_slow_learner_never_blocks_the_caller() {
        let mut learner = setup(LearnerFaultPlan { step_delay: Duration::from_millis(5), ..Default::default() });
        learner.submit(episode(5, true)).unwrap();
        // 5 steps x 5 ms are running; queueing more returns at once and the queue bound holds.
        let mut busy = false;
        for _ in 0..QUEUE_EPISODES + 2 {
            busy |= learner.submit(episode(1, true)) == Err(LearnerFault::Busy);
        }
        assert!(busy, "a full queue refuses episodes instead of blocking");
        assert!(!learner.idle());
    }
}
