//! The residual learner learns, end to end (sim codec, policy server, control core, rl-learner on
//! the virtual clock): one seed of the Rotate-like task, a shortened budget, and the latent
//! residual must clearly beat its own frozen reference on the fixed evaluation scenes.
//! `dexloop rl experiment` runs the full comparison (ARCHITECTURE.md, residual RL).
#![cfg(feature = "codec")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::common;

use common::rl::{shortened_session, sim_codec};
use dexloop::config::SessionConfig;
use dexloop::experiment::residual_rl::{RlExperimentOptions, SeedsLearner, SharedPlay, run_experiment};
use dexloop::experiment::task_reach::measure_reach;
use dexloop::session::rl_stack::ResidualVariant;
use dexloop::session::station::{ClockKind, LoadedRig};
use dexloop::sim::synergy_task::SynergyTaskKind;
use std::time::Instant;

fn env_or(name: &str, default: usize) -> usize {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn rig() -> LoadedRig {
    LoadedRig::load(&common::root().join("devices/sim.toml")).unwrap()
}

/// The whole loop in CI size: both variants go through the codec, the policy server, the control
/// core and the learner, the learner really updates (warm-up then joint phase), and a run is a
/// function of its seed. Learning itself is the ignored test below.
#[test]
fn the_experiment_runs_end_to_end_and_replays_from_its_seed() {
    let session = shortened_session(24, 20, 4);
    let codec_dir = sim_codec(&session);
    // Each run writes its replay file; the second run of a seed must start afresh, not resume.
    let replay = tempfile::tempdir().unwrap();
    let recordings = tempfile::tempdir().unwrap();
    let run = |variant, record: Option<&std::path::Path>| {
        let options = RlExperimentOptions {
            task: SynergyTaskKind::Rotate,
            variant,
            seeds: vec![3],
            transitions: 48,
            joint_at_transitions: 32,
            ablations: Vec::new(),
            session: session.clone(),
            learner: SeedsLearner::EachOwn,
            clock: ClockKind::Virtual,
            record: None,
            replay_dir: Some(replay.path().to_path_buf()),
        };
        let options = RlExperimentOptions { record: record.map(|p| p.to_path_buf()), ..options };
        run_experiment(&rig(), &codec_dir, &options, &mut |_| {}).unwrap()
    };
    let latent = run(ResidualVariant::Latent, Some(recordings.path()));
    let curve = &latent.runs[0].curve;
    assert!(latent.runs[0].alarms.is_empty(), "{:?}", latent.runs[0].alarms);
    assert_eq!(curve.first().map(|p| p.transitions), Some(0), "evaluated before training");
    let last = curve.last().unwrap();
    assert!(last.transitions >= 48 && (0.0..=1.0).contains(&last.success_rate));
    let losses = last.losses.expect("the learner updated");
    assert!(losses.updates > 0 && losses.actor.is_some(), "joint phase reached: {losses:?}");
    assert!(losses.critic.is_finite() && losses.mean_q.is_finite(), "{losses:?}");

    let again = run(ResidualVariant::Latent, None);
    let strip = |r: &dexloop::experiment::residual_rl::RlExperimentReport| {
        r.runs[0].curve.iter().map(|p| (p.transitions, p.success_rate, p.losses)).collect::<Vec<_>>()
    };
    assert_eq!(strip(&latent), strip(&again), "the same seed replays to the same curve and losses, recorded or not");
    // Every training episode recorded, labelled with the judge's verdict, as the fleet dataset takes it.
    let session_dir = recordings.path().join("rotate-seed3");
    let index = dexloop::record::SessionIndex::load(&session_dir).unwrap().expect("the session's index");
    let episodes = curve.last().unwrap().episodes;
    assert_eq!(index.episodes.len(), episodes, "{:?}", index.episodes);
    let successes: usize = curve
        .windows(2)
        .map(|w| (w[1].train_success_rate * (w[1].episodes - w[0].episodes) as f64).round() as usize)
        .sum();
    let labelled = |o| index.episodes.iter().filter(|e| e.outcome == o).count();
    assert_eq!(labelled(dexloop::record::Outcome::Success), successes);
    assert_eq!(labelled(dexloop::record::Outcome::Failure), episodes - successes);
    for entry in &index.episodes {
        assert_eq!(entry.kind, dexloop::record::EpisodeKind::Rl);
        let frames = dexloop::record::read_frames(&session_dir.join(&entry.file)).unwrap();
        assert!(frames.len() >= 200 && frames.len() as u64 == entry.frames, "{}: {} frames", entry.file, frames.len());
    }
    let file = std::fs::read(replay.path().join("rotate-latent-seed3.dxrb")).expect("the seed's replay file");
    assert!(file.starts_with(b"DXRB") && file.len() > 1000, "{} bytes", file.len());

    let raw = run(ResidualVariant::Raw, None);
    let matched = raw.runs[0].raw_match.expect("the raw baseline reports its matched scales");
    assert!(matched.sigma_hand_rad > 0.0 && matched.bound_hand_rad > 0.0, "{matched:?}");
    assert!(raw.runs[0].alarms.is_empty(), "{:?}", raw.runs[0].alarms);
}

/// `--shared-learner`: the seeds are stations taking turns on one learner, the single-process
/// reference of a fleet (`--play rounds`: an episode each on the actor of the round's start;
/// `--play at-once`: a thread each). The learner learns from every station's episodes (its
/// warm-up counts them all), a shared run replays from its seeds, and it is not the run of
/// separate learners.
#[test]
fn seeds_on_a_shared_learner_take_turns_on_one_learner() {
    let session = shortened_session(24, 10, 2);
    let codec_dir = sim_codec(&session);
    let run = |learner: SeedsLearner| {
        let options = RlExperimentOptions {
            task: SynergyTaskKind::Rotate,
            variant: ResidualVariant::Latent,
            seeds: vec![0, 1],
            transitions: 24,
            joint_at_transitions: 16,
            ablations: Vec::new(),
            session: session.clone(),
            learner,
            clock: ClockKind::Virtual,
            record: None,
            replay_dir: None,
        };
        run_experiment(&rig(), &codec_dir, &options, &mut |_| {}).unwrap()
    };
    let updates = |r: &dexloop::experiment::residual_rl::RlExperimentReport| {
        r.runs.iter().map(|run| run.curve.last().unwrap().losses.map_or(0, |l| l.updates)).collect::<Vec<_>>()
    };
    let shared = run(SeedsLearner::Shared { learner_seed: 0, play: SharedPlay::Turns });
    let own = run(SeedsLearner::EachOwn);
    // Three episodes of 8 transitions per station: alone, the 24-transition warm-up ends with a
    // station's last episode (10 updates); shared, with the second station's second episode, and
    // four episodes of 10 updates follow before the last evaluations.
    assert_eq!(updates(&own), vec![10, 10], "each seed on its own learner");
    assert_eq!(updates(&shared), vec![40, 40], "both stations' episodes on one learner");
    let strip = |r: &dexloop::experiment::residual_rl::RlExperimentReport| {
        r.runs.iter().flat_map(|run| run.curve.iter().map(|p| (p.seed, p.success_rate, p.losses))).collect::<Vec<_>>()
    };
    assert_eq!(
        strip(&shared),
        strip(&run(SeedsLearner::Shared { learner_seed: 0, play: SharedPlay::Turns })),
        "a shared run replays from its seeds"
    );
    // In rounds (`--play rounds`) the learner takes the same episodes, but a round's second station
    // plays on the actor of the round's start, not on the one after the first station's episode.
    let rounds = run(SeedsLearner::Shared { learner_seed: 0, play: SharedPlay::Rounds });
    assert_eq!(updates(&rounds), vec![40, 40], "the same episodes on one learner");
    assert_ne!(strip(&rounds), strip(&shared), "the second station plays on an older actor");
    assert_eq!(
        strip(&rounds),
        strip(&run(SeedsLearner::Shared { learner_seed: 0, play: SharedPlay::Rounds })),
        "a run in rounds replays from its seeds"
    );
    // At once, the stations' threads feed the same learner: the last evaluation comes after
    // every station's episodes are learned.
    let at_once = run(SeedsLearner::Shared { learner_seed: 0, play: SharedPlay::AtOnce });
    assert_eq!(updates(&at_once).into_iter().max(), Some(40), "every station's episodes on one learner");
    assert!(at_once.runs.iter().all(|r| r.curve.last().unwrap().transitions == 24), "{:?}", at_once.runs);
}

/// Both tasks are fair tests of the method through the codec the experiment uses: the bound makes
/// up the worst deficit, exploration noise moves the deficit axis about that far, and neither the
/// residual at the bound nor the latent noise makes the grasp uneven (`dexloop rl reach`).
#[test]
fn both_sim_tasks_meet_their_premises_through_the_sim_codec() {
    let session = shortened_session(24, 20, 4);
    let codec = dexloop::codec::ActionCodec::load(&sim_codec(&session)).unwrap();
    for task in [SynergyTaskKind::Rotate, SynergyTaskKind::Transfer] {
        let reach = measure_reach(&codec, task, &session.rl, &session.chunk).unwrap();
        assert_eq!(reach.violations(), Vec::<String>::new(), "{reach:?}");
        assert!(reach.needed_shift > 0.0 && reach.noise_shift > 0.0, "{reach:?}");
    }
}

// Ignored in the README's test command, which a newcomer runs (three minutes of learner time);
// `.ci/run` runs it: `cargo test --release --test learning -- --ignored` (`RL_TEST_TRANSITIONS` sets
// the budget).
#[test]
#[ignore = "run by .ci/run: about 3 min of learner time on 2 cores"]
fn the_latent_residual_improves_on_the_frozen_reference() {
    let started = Instant::now();
    let mut session = SessionConfig::default();
    let transitions = env_or("RL_TEST_TRANSITIONS", 1000);
    session.rl = session.rl.sim_scale();
    session.rl.eval_every_transitions = transitions;
    let codec_dir = sim_codec(&session);
    let codec_s = started.elapsed().as_secs_f64();
    let options = RlExperimentOptions {
        task: SynergyTaskKind::Rotate,
        variant: ResidualVariant::Latent,
        seeds: vec![0],
        transitions,
        joint_at_transitions: transitions * 3 / 4,
        ablations: Vec::new(),
        session,
        learner: SeedsLearner::EachOwn,
        clock: ClockKind::Virtual,
        record: None,
        replay_dir: None,
    };
    let report = run_experiment(&rig(), &codec_dir, &options, &mut |p| {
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
