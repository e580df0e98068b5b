//! Residual RL in a live session, as the operator runs it (paper "Online post-training protocol"):
//! on the simulated rig and the virtual clock, the session's policy is the residual over the sim
//! Rotate task's latent reference (local policy server, openpi client, codec), each episode is
//! started, run and labelled with the console's actions, the first episodes are evaluation trials,
//! the learner trains in the background, and J starts joint training. The console's RL panel
//! shows it, and J is pressed there by key.
#![cfg(all(feature = "codec", feature = "gui"))]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::common;

use common::rl::{shortened_session, sim_codec};
use common::root;
use dexloop::record::{Outcome, SessionIndex};
use dexloop::session::live::rl::LiveRlOptions;
use dexloop::session::live::{LiveOptions, LiveSession, OperatorAction};
use dexloop::session::rl_stack::ResidualVariant;
use dexloop::session::rl_view::RlPhase;
use dexloop::session::station::ClockKind;
use dexloop::sim::synergy_task::SynergyTaskKind;
use dexloop::ui::ConsoleApp;
use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use std::path::Path;
use std::time::Duration;

fn open(dir: &Path) -> LiveSession {
    let session = shortened_session(16, 10, 2);
    let codec = sim_codec(&session);
    LiveSession::open(LiveOptions {
        rig: root().join("devices/sim.toml"),
        session,
        clock: ClockKind::Virtual,
        seed: 5,
        recordings: dir.to_path_buf(),
        session_name: "rl-live".into(),
        episode: Default::default(),
        calibration_out: Some(dir.join("calibration.toml")),
        observers: Vec::new(),
        rl: Some(LiveRlOptions {
            task: SynergyTaskKind::Rotate,
            variant: ResidualVariant::Latent,
            codec,
            replay: None,
            learner: Default::default(),
        }),
    })
    .unwrap()
}

/// Start an episode, run the policy through the task's 200 frames, label it.
fn run_episode(live: &mut LiveSession, outcome: Option<Outcome>) {
    live.act(&OperatorAction::ToggleEpisode).unwrap();
    live.act(&OperatorAction::RunPolicy).unwrap();
    live.advance_s(7.0);
    match outcome {
        Some(o) => live.act(&OperatorAction::Label(o)).unwrap(),
        None => live.act(&OperatorAction::ToggleEpisode).unwrap(),
    }
    live.act(&OperatorAction::HoldOrEStop).unwrap();
    live.advance_s(0.2);
    assert!(live.live_rl().unwrap().wait_for_learner(Duration::from_secs(120)), "the learner keeps up");
}

#[test]
fn an_operator_trains_the_residual_in_a_live_session() {
    let dir = tempfile::tempdir().unwrap();
    let mut live = open(dir.path());
    let view = live.rl_view().unwrap();
    assert_eq!(view.phase, RlPhase::Evaluating, "a run starts with the frozen reference's evaluation");
    assert_eq!(view.eval_trial, Some([1, 2]));

    // Two evaluation trials: no noise, not training data.
    run_episode(&mut live, Some(Outcome::Success));
    run_episode(&mut live, Some(Outcome::Failure));
    let view = live.rl_view().unwrap();
    assert_eq!(view.success_rate, vec![[0.0, 0.5]], "the reference's success rate at 0 transitions");
    assert_eq!((view.transitions, view.episodes), (0, 0));
    assert_eq!(view.phase, RlPhase::Collecting);

    // Training episodes: every executed chunk of a labelled episode is a transition.
    run_episode(&mut live, Some(Outcome::Failure));
    let view = live.rl_view().unwrap();
    assert_eq!(view.episodes, 1);
    assert!((8..=9).contains(&view.transitions), "one 200-frame episode is 8 chunks of 25: {}", view.transitions);
    run_episode(&mut live, Some(Outcome::Success));
    let view = live.rl_view().unwrap();
    assert_eq!(view.phase, RlPhase::CriticWarmup);
    assert!(!view.critic_loss.is_empty() && view.actor_loss.is_empty(), "critics only in warm-up: {view:?}");

    // An episode stopped without a label is kept out, and the operator is told when the next starts.
    run_episode(&mut live, None);
    live.act(&OperatorAction::ToggleEpisode).unwrap();
    // The control thread carries the new episode out at its next tick.
    live.advance_s(0.05);
    let view = live.rl_view().unwrap();
    assert!(view.alarm.as_deref().is_some_and(|a| a.contains("without a success/failure label")), "{view:?}");
    assert_eq!(view.episodes, 2, "the unlabelled episode was not learned from");
    live.act(&OperatorAction::Discard).unwrap();

    // The console shows it, and J starts joint training.
    let app = ConsoleApp::new(live, &root().join("ui-assets")).unwrap();
    let mut h = Harness::builder()
        .with_size(egui::vec2(1600.0, 1000.0))
        .build_ui_state(|ui, app: &mut ConsoleApp| app.console_ui(ui), app);
    h.run_steps(2);
    assert!(h.query_by_label("phase: critic warm-up").is_some());
    assert!(h.query_by_label_contains("transitions, 2 episodes").is_some());
    h.key_press(egui::Key::J);
    h.run_steps(2);
    assert!(h.query_by_label("phase: joint training").is_some(), "J starts the joint phase");

    // Joint phase: the actor trains, and the critic values the chunks of the running episode.
    let live = h.state_mut().session_mut();
    run_episode(live, Some(Outcome::Failure));
    live.act(&OperatorAction::ToggleEpisode).unwrap();
    live.act(&OperatorAction::RunPolicy).unwrap();
    live.advance_s(3.0);
    let view = live.rl_view().unwrap();
    assert_eq!(view.phase, RlPhase::Joint);
    assert!(!view.actor_loss.is_empty(), "{view:?}");
    assert!(!view.critic_values.is_empty() && view.critic_values.iter().all(|q| q.is_finite()), "{view:?}");
    live.act(&OperatorAction::Label(Outcome::Success)).unwrap();
    live.advance_s(0.2);

    // The recordings carry the same labels.
    live.shutdown().unwrap();
    let index = SessionIndex::load(&dir.path().join("rl-live")).unwrap().unwrap();
    let labelled = index.episodes.iter().filter(|e| matches!(e.outcome, Outcome::Success | Outcome::Failure)).count();
    assert_eq!(labelled, 6, "{:?}", index.episodes.iter().map(|e| e.outcome).collect::<Vec<_>>());

    // A restarted session (same folder, same name) resumes the learner's replay file: the four
    // labelled training episodes are there, and the run starts with an evaluation.
    assert!(dir.path().join("rl-live").join(dexloop::session::live::rl::REPLAY_FILE).is_file());
    let mut live = open(dir.path());
    let view = live.rl_view().unwrap();
    assert_eq!(view.episodes, 4, "{view:?}");
    assert!((28..=36).contains(&view.transitions), "four episodes of 7 to 9 chunks: {view:?}");
    assert_eq!(view.phase, RlPhase::Evaluating);
    live.shutdown().unwrap();
}
