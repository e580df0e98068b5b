//! What the serving side needs from a learner, wherever it runs: the in-process `rl-learner`
//! thread ([`super::learner::Learner`]) or a learner on another host over the fleet
//! (`fleet::remote_learner`). Every call returns at once; none waits on the learner's work.

use super::learner::{Learner, LearnerFault, LearnerStatus};
use super::policy_source::SnapshotFeed;
use super::replay::Episode;
use std::time::Duration;

pub(crate) trait LearnerLink: Send {
    /// Hand over a labelled episode; never blocks.
    fn submit(&mut self, episode: Episode) -> Result<(), LearnerFault>;
    /// Start the joint phase (the operator's key J).
    fn start_joint(&mut self) -> Result<(), LearnerFault>;
    /// The newest actor to serve (`None`: the frozen reference alone).
    fn actors(&self) -> SnapshotFeed;
    /// The newest critic Q1, for the live value of executed chunks.
    fn critics(&self) -> SnapshotFeed;
    fn status(&self) -> Option<LearnerStatus>;
    /// Why the learner is not learning, if it is not.
    fn stopped(&self) -> Option<String>;
    /// A problem worth the operator's eye that does not stop the learner (a remote learner away).
    fn alarm(&self) -> Option<String> {
        None
    }
    /// Wait up to `timeout` of real time until every episode handed over has been learned from.
    /// Only headless drivers call this; the robot never does.
    fn wait_idle(&self, timeout: Duration) -> bool;
}

impl LearnerLink for Learner {
    fn submit(&mut self, episode: Episode) -> Result<(), LearnerFault> {
        Learner::submit(self, episode)
    }
    fn start_joint(&mut self) -> Result<(), LearnerFault> {
        Learner::start_joint(self)
    }
    fn actors(&self) -> SnapshotFeed {
        let slot = self.snapshot_slot();
        Box::new(move || slot.get())
    }
    fn critics(&self) -> SnapshotFeed {
        let slot = self.critic_slot();
        Box::new(move || slot.get())
    }
    fn status(&self) -> Option<LearnerStatus> {
        Learner::status(self)
    }
    fn stopped(&self) -> Option<String> {
        Learner::stopped(self)
    }
    fn wait_idle(&self, timeout: Duration) -> bool {
        Learner::wait_idle(self, timeout)
    }
}

/// One in-process learner several runs share (`rl experiment --shared-learner`): the
/// single-process reference of a fleet of stations on one learner. The first run's stack starts
/// it, seeded with `seed`; every run gets a link to it. In rounds (`--play rounds`), every run
/// plays an episode on the same actor and the learner takes the round's episodes after it, as a
/// fleet's stations, running at once, each play on the actor of their episode's start.
#[derive(Clone)]
pub struct SharedLearner {
    learner: std::sync::Arc<std::sync::Mutex<Option<SharedLink>>>,
    seed: u64,
    rounds: bool,
}

impl std::fmt::Debug for SharedLearner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "SharedLearner(seed {}, rounds {})", self.seed, self.rounds)
    }
}

impl SharedLearner {
    pub fn new(seed: u64, rounds: bool) -> Self {
        SharedLearner { learner: Default::default(), seed, rounds }
    }

    /// The learner's seed (its nets' initialisation and minibatches).
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// A link to the learner, started by `start` if no run has started it yet.
    pub(crate) fn link(&self, start: impl FnOnce() -> anyhow::Result<Learner>) -> anyhow::Result<Box<dyn LearnerLink>> {
        let mut learner = self.learner.lock().unwrap_or_else(|p| p.into_inner());
        let link = match learner.as_ref() {
            Some(link) => link.clone(),
            None => {
                let round = self.rounds.then(Vec::new);
                let state = SharedState { learner: start()?, round };
                learner.insert(SharedLink(std::sync::Arc::new(std::sync::Mutex::new(state)))).clone()
            }
        };
        Ok(Box::new(link))
    }

    /// In rounds, the end of one: the learner takes the round's episodes and joint-phase
    /// requests in the order they came, and this waits (up to `timeout`) until it has learned.
    pub(crate) fn end_round(&self, timeout: Duration) -> Result<(), LearnerFault> {
        let Some(link) = self.learner.lock().unwrap_or_else(|p| p.into_inner()).clone() else { return Ok(()) };
        link.with(|state| {
            // Taking turns, every run has already waited for its own episode.
            let Some(round) = state.round.as_mut().map(std::mem::take) else { return Ok(()) };
            for held in round {
                match held {
                    Held::Episode(episode) => state.learner.submit(episode)?,
                    Held::Joint => state.learner.start_joint()?,
                }
            }
            state.learner.wait_idle(timeout);
            Ok(())
        })
    }
}

/// One run's link to a [`SharedLearner`].
#[derive(Clone)]
struct SharedLink(std::sync::Arc<std::sync::Mutex<SharedState>>);

struct SharedState {
    learner: Learner,
    /// In rounds: what the runs handed over this round, for its end.
    round: Option<Vec<Held>>,
}

enum Held {
    Episode(Episode),
    Joint,
}

impl SharedLink {
    fn with<R>(&self, f: impl FnOnce(&mut SharedState) -> R) -> R {
        f(&mut self.0.lock().unwrap_or_else(|p| p.into_inner()))
    }
}

impl LearnerLink for SharedLink {
    fn submit(&mut self, episode: Episode) -> Result<(), LearnerFault> {
        self.with(|s| match s.round.as_mut() {
            Some(round) => {
                round.push(Held::Episode(episode));
                Ok(())
            }
            None => s.learner.submit(episode),
        })
    }
    /// Every run asks for the joint phase at its own J; the first one starts it.
    fn start_joint(&mut self) -> Result<(), LearnerFault> {
        self.with(|s| match s.round.as_mut() {
            Some(round) => {
                round.push(Held::Joint);
                Ok(())
            }
            None => s.learner.start_joint(),
        })
    }
    fn actors(&self) -> SnapshotFeed {
        self.with(|s| LearnerLink::actors(&s.learner))
    }
    fn critics(&self) -> SnapshotFeed {
        self.with(|s| LearnerLink::critics(&s.learner))
    }
    fn status(&self) -> Option<LearnerStatus> {
        self.with(|s| s.learner.status())
    }
    fn stopped(&self) -> Option<String> {
        self.with(|s| s.learner.stopped())
    }
    /// Waits for every run's episodes, as a station waits on a learner other stations feed; in
    /// rounds the round's end waits instead. The lock is let go between looks, so runs on other
    /// threads go on handing over their episodes.
    fn wait_idle(&self, timeout: Duration) -> bool {
        super::learner::wait_until_idle(timeout, || {
            self.with(|s| (s.round.is_some() || s.learner.idle(), s.learner.stopped().is_some()))
        })
    }
}
