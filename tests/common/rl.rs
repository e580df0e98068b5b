//! What the residual-RL tests share: the sim scale of `[rl]` shortened for CI, and the sim codec.

use dexloop::config::SessionConfig;
use dexloop::experiment::residual_rl::ensure_sim_codec;
use std::path::PathBuf;

/// The paper's session at the sim scale, with a shorter warm-up, fewer updates per episode and a
/// few evaluation trials every 48 transitions, so a CI run takes seconds.
pub fn shortened_session(warmup_transitions: usize, updates_per_episode: usize, eval_trials: usize) -> SessionConfig {
    let mut session = SessionConfig::default();
    session.rl = session.rl.sim_scale();
    session.rl.warmup_transitions = warmup_transitions;
    session.rl.updates_per_episode = updates_per_episode;
    session.rl.eval_every_transitions = 48;
    session.rl.eval_trials = eval_trials;
    session
}

/// The sim tasks' codec, trained once into the test target's temporary folder.
pub fn sim_codec(session: &SessionConfig) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("rl_experiment_codec");
    ensure_sim_codec(&dir, session).unwrap();
    dir
}
