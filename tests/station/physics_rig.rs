//! The physics rig (devices/sim_physics.toml) through the station: a teleoperated grasp judged from
//! the marker that replays exactly, an idle robot that never passes the Grasp judge, and recording,
//! replay and the LeRobot export working on it unchanged.

use dexloop::dataset::lerobot::{ExportOptions, ImageStorage, export_lerobot};
use dexloop::record::{SessionIndex, read_frames};
use dexloop::session::headless::{HeadlessOptions, run_headless};
use dexloop::session::station::LoadedRig;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

fn physics_rig() -> PathBuf {
    root().join("devices/sim_physics.toml")
}

#[test]
fn a_grasp_scenario_on_physics_replays_to_identical_output() {
    let options = HeadlessOptions::new(physics_rig(), root().join("tests/scenarios/physics_grasp.toml"));
    let first = run_headless(&options).unwrap();
    let second = run_headless(&options).unwrap();
    let json = |s| serde_json::to_string(s).unwrap();
    assert_eq!(json(&first), json(&second));
    let verdict = first.marker_task.as_ref().expect("the marker task is judged");
    assert_eq!(verdict.task, "grasp");
    assert!(first.frames >= 329 && first.teleop_frames > 300, "{first:?}");
    // The same scenario on the kinematic rig executes other commands: physics is in the loop.
    let demo = root().join("tests/scenarios/demo.toml");
    let kinematic = run_headless(&HeadlessOptions::new(root().join("devices/sim.toml"), demo.clone())).unwrap();
    let physics = run_headless(&HeadlessOptions::new(physics_rig(), demo)).unwrap();
    assert_ne!(kinematic.command_fingerprint, physics.command_fingerprint);
}

/// The marker task's verdicts of the physics scenario `name` (whose seed is 3) run at `seed` as
/// it is and with its event `event` left out.
fn judged_with_and_without(name: &str, seed: u64, event: &str) -> [dexloop::physics::MarkerOutcome; 2] {
    let text = std::fs::read_to_string(root().join("tests/scenarios").join(name)).unwrap();
    assert!(text.contains("seed = 3") && text.contains(event), "{name}");
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join(name);
    let seeded = text.replace("seed = 3", &format!("seed = {seed}"));
    [seeded.clone(), seeded.replace(event, "")].map(|text| {
        std::fs::write(&file, text).unwrap();
        run_headless(&HeadlessOptions::new(physics_rig(), file.clone())).unwrap().marker_task.unwrap()
    })
}

#[test]
fn a_teleoperated_handover_passes_the_transfer_judge_and_fails_it_without_letting_go() {
    // Seed 1: the right hand picks the marker up, carries it between the arms, the left takes it
    // and the right lets go; with the release left out both hands hold it to the end and the
    // judge (the marker's contacts alone) refuses it.
    let release = "[[events]]\nat_s = 16.5\naction = { kind = \"operator_release\", side = \"right\" }\n";
    let [handed_over, held_by_both] = judged_with_and_without("physics_transfer.toml", 1, release);
    assert!(handed_over.task == "transfer" && handed_over.success, "{handed_over:?}");
    assert!(!held_by_both.success && held_by_both.longest_hold_s > 10.0, "{held_by_both:?}");
}

#[test]
fn a_teleoperated_turn_passes_the_rotate_judge_and_the_pick_alone_does_not() {
    // Seed 2: the pick leaves the marker turned about 1.5 rad in the hand; the operator sees it
    // and turns the rest of the way to 0.8 rad. Without the turn the judge (the marker's axis
    // alone) refuses it.
    let turn = "[[events]]\nat_s = 8.0\naction = { kind = \"operator_turn\", side = \"right\", angle_rad = 0.8 }\n";
    let [turned, not_turned] = judged_with_and_without("physics_rotate.toml", 2, turn);
    assert!(turned.task == "rotate" && turned.success, "{turned:?}");
    assert!((turned.final_turn_rad - 0.8).abs() < 0.3, "{turned:?}");
    assert!(!not_turned.success && not_turned.longest_hold_s > 10.0, "{not_turned:?}");
    assert!((not_turned.final_turn_rad - 0.8).abs() > 0.3, "{not_turned:?}");
}

#[test]
fn a_robot_that_does_nothing_never_grasps_the_marker() {
    let dir = tempfile::tempdir().unwrap();
    for seed in 1..=5 {
        let scenario = dir.path().join(format!("idle_{seed}.toml"));
        let text = format!("name = \"idle\"\nseed = {seed}\nduration_s = 4.0\nmarker_task = {{ kind = \"grasp\" }}\n");
        std::fs::write(&scenario, text).unwrap();
        let summary = run_headless(&HeadlessOptions::new(physics_rig(), scenario)).unwrap();
        let verdict = summary.marker_task.unwrap();
        assert!(!verdict.success, "seed {seed}: {verdict:?}");
        assert!(verdict.max_lift_m < 0.005 && verdict.longest_hold_s == 0.0, "seed {seed}: {verdict:?}");
    }
}

#[test]
fn a_marker_task_on_the_kinematic_rig_is_refused_by_name() {
    let options =
        HeadlessOptions::new(root().join("devices/sim.toml"), root().join("tests/scenarios/physics_grasp.toml"));
    let err = run_headless(&options).unwrap_err().to_string();
    assert!(err.contains("marker_task") && err.contains("physics"), "{err}");
}

#[test]
fn a_turn_beyond_the_wrist_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(root().join("tests/scenarios/physics_rotate.toml")).unwrap();
    let file = dir.path().join("wild_turn.toml");
    std::fs::write(&file, text.replace("side = \"right\", angle_rad = 0.8", "side = \"right\", angle_rad = 9.0"))
        .unwrap();
    let err = format!("{:#}", run_headless(&HeadlessOptions::new(physics_rig(), file)).unwrap_err());
    assert!(err.contains("events[2].action.angle_rad"), "{err}");
}

#[test]
fn recording_replay_and_export_work_on_the_physics_rig() {
    let dir = tempfile::tempdir().unwrap();
    let mut options = HeadlessOptions::new(physics_rig(), root().join("tests/scenarios/record_session.toml"));
    options.out = Some(dir.path().to_path_buf());
    let summary = run_headless(&options).unwrap();
    assert!(summary.recordings.iter().all(|r| r.dropped == 0), "{:?}", summary.recordings);
    let session_dir = dir.path().join("record_session");
    let index = SessionIndex::load(&session_dir).unwrap().unwrap();
    assert!(index.episodes.len() >= 4);
    let first = &index.episodes[0];
    let frames = read_frames(&session_dir.join(&first.file)).unwrap();
    assert_eq!(frames.len() as u64, first.frames);
    let rig = LoadedRig::load(&physics_rig()).unwrap();
    let report =
        dexloop::session::episode_replay::replay(&session_dir.join("0000.mcap"), &rig, &Default::default()).unwrap();
    assert!(report.identical, "{report:?}");
    let export = ExportOptions::new(&session_dir, &dir.path().join("lerobot"), ImageStorage::Images);
    let exported = export_lerobot(&export).unwrap();
    assert!(exported.frames > 0, "{exported:?}");
}
