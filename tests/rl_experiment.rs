//! The residual learner learns, end to end (sim codec, policy server, control core, rl-learner on
//! the virtual clock): one seed of the Rotate-like task, a shortened budget, and the latent
//! residual must clearly beat its own frozen reference on the fixed evaluation scenes.
//! `dexloop rl experiment` runs the full comparison (ARCHITECTURE.md, residual RL).
#![cfg(feature = "codec")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use dexloop::config::SessionConfig;
use dexloop::experiment::residual_rl::{ResidualVariant, RlExperimentOptions, ensure_sim_codec, run_experiment};
use dexloop::session::station::LoadedRig;
use dexloop::sim::synergy_task::SynergyTaskKind;
use std::path::{Path, PathBuf};
use std::time::Instant;

fn env_or(name: &str, default: usize) -> usize {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

// Ignored until the learner is fast enough for CI: at the sim scale a TD3 step took ~32 ms on the
// shared 2 cores, and no improvement showed within 1000 transitions (ARCHITECTURE.md, residual RL).
// Run with `cargo test --test rl_experiment -- --ignored` (`RL_TEST_TRANSITIONS` sets the budget).
#[test]
#[ignore = "needs ~30 min of learner time on 2 cores; see ARCHITECTURE.md"]
fn the_latent_residual_improves_on_the_frozen_reference() {
    let started = Instant::now();
    let mut session = SessionConfig::default();
    let transitions = env_or("RL_TEST_TRANSITIONS", 3000);
    session.rl = session.rl.sim_scale();
    session.rl.eval_every_transitions = transitions;
    // The codec is trained once per target directory and reused by later runs.
    let codec_dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("rl_experiment_codec");
    ensure_sim_codec(&codec_dir, &session).unwrap();
    let codec_s = started.elapsed().as_secs_f64();
    let rig = LoadedRig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("devices/sim.toml")).unwrap();
    let options = RlExperimentOptions {
        task: SynergyTaskKind::Rotate,
        variant: ResidualVariant::Latent,
        seeds: vec![0],
        transitions,
        joint_at_transitions: 750,
        session,
    };
    let report = run_experiment(&rig, &codec_dir, &options, &mut |p| {
        eprintln!("{} transitions: eval success {:.2} [{:.0} s]", p.transitions, p.success_rate, p.wall_s)
    })
    .unwrap();
    eprintln!(
        "reference {:.2} -> {:.2}; codec {codec_s:.0} s, experiment {:.0} s",
        report.reference_success_rate, report.final_success_rate, report.wall_s
    );
    assert!(report.runs[0].alarms.is_empty(), "{:?}", report.runs[0].alarms);
    assert!(
        report.final_success_rate >= report.reference_success_rate + 0.2,
        "no clear improvement: {:.2} -> {:.2}",
        report.reference_success_rate,
        report.final_success_rate
    );
}
