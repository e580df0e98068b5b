//! A recorded session end to end: the episode lifecycle (keep, label later, discard, re-record,
//! correction), the session index, resuming after a restart, the official MCAP reader, and
//! record-then-replay giving the identical executed-command stream.

use dexloop::record::{EpisodeKind, Outcome, SessionIndex, read_frames};
use dexloop::session::headless::{HeadlessOptions, run_headless};
use dexloop::session::station::LoadedRig;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

fn record(out: &Path) -> dexloop::session::summary::RunSummary {
    let mut options =
        HeadlessOptions::new(root().join("devices/sim.toml"), root().join("tests/scenarios/record_session.toml"));
    options.out = Some(out.to_path_buf());
    run_headless(&options).unwrap()
}

#[test]
fn session_lifecycle_index_resume_and_replay() {
    let dir = tempfile::tempdir().unwrap();
    let summary = record(dir.path());
    let session_dir = dir.path().join("record_session");
    let index = SessionIndex::load(&session_dir).unwrap().unwrap();
    let got: Vec<(u32, EpisodeKind, Outcome, u32)> =
        index.episodes.iter().map(|e| (e.index, e.kind, e.outcome, e.dagger_round)).collect();
    assert_eq!(
        got,
        vec![
            (0, EpisodeKind::Demonstration, Outcome::Success, 0),
            (1, EpisodeKind::Policy, Outcome::Failure, 0),
            (2, EpisodeKind::Demonstration, Outcome::Discarded, 0),
            (3, EpisodeKind::Demonstration, Outcome::Discarded, 0),
            (4, EpisodeKind::Demonstration, Outcome::Success, 0),
            (5, EpisodeKind::Correction, Outcome::Success, 1),
        ]
    );
    assert!(summary.recordings.iter().all(|r| r.dropped == 0), "{:?}", summary.recordings);
    for e in index.episodes.iter().filter(|e| e.outcome != Outcome::Discarded) {
        let frames = read_frames(&session_dir.join(&e.file)).unwrap();
        assert_eq!(frames.len() as u64, e.frames, "episode {}", e.index);
        assert!(frames.windows(2).all(|w| w[1].tick == w[0].tick + 1), "no frame lost in episode {}", e.index);
    }
    assert!(!session_dir.join("0002.mcap").exists() && !session_dir.join("0003.mcap").exists());

    // The official reader validates every file and the per-topic counts.
    if let Some(python) = crate::common::python_peers("the recorded session read by the official mcap reader") {
        let status = std::process::Command::new(python)
            .arg(root().join("tests/conformance/check_mcap.py"))
            .arg(&session_dir)
            .status()
            .unwrap();
        assert!(status.success(), "official mcap reader rejected the session");
    }

    // Record-then-replay: the demonstration, replayed through the core, executes the same commands.
    let rig = LoadedRig::load(&root().join("devices/sim.toml")).unwrap();
    let report =
        dexloop::session::episode_replay::replay(&session_dir.join("0000.mcap"), &rig, &Default::default()).unwrap();
    assert!(report.identical, "{report:?}");
    assert!(report.recorded_frames > 80);

    // The correction's DAgger events are in the recording, as Foxglove log lines.
    let mut names = Vec::new();
    dexloop::record::reader::for_each_message(&session_dir.join("0005.mcap"), |m| {
        if m.topic == "/events" {
            let log: serde_json::Value = serde_json::from_slice(m.data).unwrap();
            names.push(log["name"].as_str().unwrap().to_string());
        }
        Ok(())
    })
    .unwrap();
    for needed in ["control.rollback_started", "control.rollback_reached", "control.takeover", "control.blend_complete"]
    {
        assert!(names.iter().any(|n| n == needed), "{needed} missing from the recording: {names:?}");
    }

    // The round-1 manifest: the correction is supervision from its takeover on and makes up
    // alpha_new = 0.5 of each batch; the policy rollout and the pre-takeover segments are excluded.
    let manifest = dexloop::dataset::manifest::build_manifest(&[session_dir.clone()], 1, 0.5).unwrap();
    let share = |i: u32| manifest.episodes.iter().find(|e| e.index == i).unwrap().batch_share;
    assert!((share(5) - 0.5).abs() < 1e-9);
    assert!((share(0) + share(4) - 0.5).abs() < 1e-9);
    assert_eq!(share(1), 0.0);
    let correction = manifest.episodes.iter().find(|e| e.index == 5).unwrap();
    assert!(correction.rolled_back);
    let last = correction.segments.last().unwrap();
    assert_eq!(last.reason, "correction from takeover");
    assert!(correction.segments.iter().any(|s| s.reason == "pre-takeover policy segment"));
    let total: f64 = manifest.episodes.iter().map(|e| e.batch_share).sum();
    assert!((total - 1.0).abs() < 1e-9);

    // A restart resumes the session: numbering continues and nothing is overwritten.
    let before = std::fs::read(session_dir.join("0005.mcap")).unwrap();
    record(dir.path());
    let index = SessionIndex::load(&session_dir).unwrap().unwrap();
    assert_eq!(index.episodes.len(), 12);
    assert_eq!(index.episodes.last().unwrap().index, 11);
    assert_eq!(std::fs::read(session_dir.join("0005.mcap")).unwrap(), before);
}
