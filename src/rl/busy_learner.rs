//! An `rl-learner` kept busy on synthetic labelled episodes, for measuring what a training learner
//! costs the control loop (`dexloop bench jitter --learner`): a feeder thread submits an episode
//! whenever the learner is idle, so it runs its TD3 steps back to back.

use super::learner::{Learner, LearnerFaultPlan};
use super::replay::{Episode, ReplayBuffer, StepDims};
use super::residual::ResidualSpace;
use super::td3::{LearnerDims, Td3};
use crate::config::{RlConfig, SessionConfig};
use rand::SeedableRng;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// The running learner and its feeder; dropping it stops both.
pub(crate) struct BusyLearner {
    stop: Arc<AtomicBool>,
    feeder: Option<std::thread::JoinHandle<()>>,
}

impl BusyLearner {
    /// Start the session's `[rl]` nets in the joint phase (no warm-up) on random episodes.
    pub fn start(session: &SessionConfig) -> anyhow::Result<Self> {
        let rl = RlConfig { warmup_transitions: 0, ..session.rl.clone() };
        let space = ResidualSpace::latent(&rl, &session.chunk);
        let (h, w) = (session.chunk.horizon, space.width());
        let dims =
            StepDims { token: rl.rl_token_dim, state: crate::layout::JOINT_DIM, reference: w, horizon: h, residual: w };
        let td3 = Td3::new(
            space,
            LearnerDims { token: dims.token, state: dims.state },
            &rl,
            1,
            &burn::tensor::Device::flex(),
        );
        let mut learner = Learner::spawn(td3, ReplayBuffer::new(dims, &rl), &rl, 1, LearnerFaultPlan::default())?;
        learner.start_joint().map_err(|e| anyhow::anyhow!("{e}"))?;
        let stop = Arc::new(AtomicBool::new(false));
        let halt = stop.clone();
        let feeder = std::thread::Builder::new().name("learner-feed".into()).spawn(move || {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
            let mut episodes = 0usize;
            while !halt.load(Ordering::Relaxed) {
                if learner.idle() {
                    if learner.submit(Episode::random(dims, 8, episodes % 2 == 0, &mut rng)).is_err() {
                        return;
                    }
                    episodes += 1;
                }
                std::thread::sleep(std::time::Duration::from_millis(5));
            }
            eprintln!("learner: {episodes} episodes submitted, status {:?}", learner.status().map(|s| s.updates));
        })?;
        Ok(BusyLearner { stop, feeder: Some(feeder) })
    }
}

impl Drop for BusyLearner {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(f) = self.feeder.take() {
            let _ = f.join();
        }
    }
}
