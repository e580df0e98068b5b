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
