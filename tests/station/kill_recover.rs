//! Crash safety: a headless recording child on the real clock (as at the robot) is killed with
//! SIGKILL at a random moment, 20 times; `recover` must then give a valid file holding every frame
//! except at most the last second.

use dexloop::record::{read_frames, recover};
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Kill after this many progress lines (one per second of run time), plus a few milliseconds.
fn kill_point(k: u64) -> (u64, u64) {
    let h = k.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 33;
    (2 + h % 3, h % 1000)
}

/// A headless run of `tests/scenarios/<scenario>.toml` on the real clock, recording under `out`,
/// with one progress line per second on its stderr.
fn recording_child(scenario: &str, out: &Path) -> std::process::Child {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    Command::new(env!("CARGO_BIN_EXE_dexloop"))
        .args(["headless", "--clock", "real", "--progress", "--scenario"])
        .arg(root.join(format!("tests/scenarios/{scenario}.toml")))
        .arg("--rig")
        .arg(root.join("devices/sim.toml"))
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

#[test]
fn sigkill_then_recover_loses_at_most_the_last_second() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = crate::common::python_peers("the recovered files read by the official mcap reader");
    for k in 0..20u64 {
        let dir = tempfile::tempdir().unwrap();
        let mut child = recording_child("kill_long", dir.path());
        let (lines_before_kill, extra_ms) = kill_point(k);
        let stderr = BufReader::new(child.stderr.take().unwrap());
        let mut last_tick = 0u64;
        let mut seen = 0;
        let started = Instant::now();
        for line in stderr.lines() {
            let line = line.unwrap();
            if let Some(rest) = line.strip_prefix("progress tick=") {
                last_tick = rest.split_whitespace().next().unwrap().parse().unwrap();
                seen += 1;
                if seen >= lines_before_kill {
                    break;
                }
            }
            assert!(started.elapsed() < Duration::from_secs(120), "child made no progress");
        }
        std::thread::sleep(Duration::from_millis(extra_ms));
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();

        let partial = dir.path().join("kill_long/0000.mcap.partial");
        assert!(partial.exists(), "run {k}: no partial file");
        let report = recover(&partial).unwrap_or_else(|e| panic!("run {k}: recover failed: {e}"));
        let frames = read_frames(&report.output).unwrap_or_else(|e| panic!("run {k}: recovered file unreadable: {e}"));
        assert!(frames.windows(2).all(|w| w[1].tick == w[0].tick + 1), "run {k}: a hole in the recovered frames");
        let last = frames.last().map(|f| f.tick).unwrap_or(0);
        // The loop had produced at least `last_tick` frames; at most one second (30 frames) may be lost.
        assert!(last + 30 >= last_tick, "run {k}: recovered up to tick {last}, child had reached {last_tick}");
        if let Some(python) = &python {
            let ok = Command::new(python)
                .arg(root.join("tests/conformance/check_mcap.py"))
                .arg(dir.path().join("kill_long"))
                .status()
                .unwrap()
                .success();
            assert!(ok, "run {k}: the official reader rejected the recovered file");
        }
    }
}

#[test]
fn sigkill_during_a_dagger_correction_keeps_it_a_correction() {
    use dexloop::dataset::manifest::build_manifest;
    use dexloop::record::{EpisodeKind, SessionIndex};
    let dir = tempfile::tempdir().unwrap();
    let mut child = recording_child("kill_correction", dir.path());
    // The takeover is at 2 s; kill 3.5 s into the correction. The takeover's durable write starts
    // the file's once-a-second flushes at tick 60, in step with the progress lines, so the kill
    // waits half a second past the line: else it races the flush of that very tick.
    let stderr = BufReader::new(child.stderr.take().unwrap());
    let started = Instant::now();
    for line in stderr.lines().map_while(Result::ok) {
        if line
            .strip_prefix("progress tick=")
            .and_then(|r| r.split_whitespace().next()?.parse::<u64>().ok())
            .is_some_and(|t| t >= 150)
        {
            break;
        }
        assert!(started.elapsed() < Duration::from_secs(120), "child made no progress");
    }
    std::thread::sleep(Duration::from_millis(500));
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();

    let session = dir.path().join("kill_correction");
    // Durable from the takeover on: the index already says so before anything is recovered.
    let index = SessionIndex::load(&session).unwrap().unwrap();
    assert_eq!(index.episodes[0].kind, EpisodeKind::Correction, "{:?}", index.episodes[0]);
    // Had the crash come before that index write, the file itself says so (its takeover record),
    // and so do its frames: set the entry back to "policy" and recover the whole session.
    let json = session.join("session.json");
    let text = std::fs::read_to_string(&json).unwrap();
    assert!(text.contains("\"correction\""), "{text}");
    std::fs::write(&json, text.replacen("\"correction\"", "\"policy\"", 1)).unwrap();
    assert_eq!(SessionIndex::load(&session).unwrap().unwrap().episodes[0].kind, EpisodeKind::Policy);
    let report = dexloop::record::recover_session(&session).unwrap();
    assert_eq!(report.recovered.len(), 1, "{report}");
    assert!(report.recovered[0].index_updated && report.problems.is_empty(), "{report}");
    assert_eq!(SessionIndex::load(&session).unwrap().unwrap().episodes[0].kind, EpisodeKind::Correction);
    let out = Command::new(env!("CARGO_BIN_EXE_dexloop"))
        .args(["inspect", "--json", session.join("0000.mcap").to_str().unwrap()])
        .output()
        .unwrap();
    let inspected: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(inspected["meta"]["kind"], "correction", "the recovered file records the takeover: {inspected}");
    let manifest = build_manifest(&[session.clone()], 1, 0.5).unwrap();
    let episode = &manifest.episodes[0];
    assert_eq!(episode.kind, EpisodeKind::Correction);
    // 90 frames from the takeover to the last flush before the kill (tick 150); a second more
    // may be lost on a loaded machine.
    assert!(episode.supervised_frames > 60, "supervised {} frames", episode.supervised_frames);
    assert_eq!(manifest.new_correction_frames, episode.supervised_frames);
}

#[test]
fn labels_from_many_processes_at_once_are_all_kept() {
    use dexloop::record::{Disposition, EpisodeKind, EpisodeMeta, Outcome, Recorder, RecorderOptions, SessionIndex};
    let dir = tempfile::tempdir().unwrap();
    let rec = Recorder::start(dir.path(), "many", RecorderOptions::default()).unwrap();
    let episodes = 12u32;
    for k in 0..episodes {
        rec.begin_episode(EpisodeMeta::new(EpisodeKind::Demonstration, "t", "", u64::from(k))).unwrap();
        rec.end_episode(Disposition::Keep(Outcome::Unlabelled)).unwrap();
    }
    rec.shutdown().unwrap();
    let session = dir.path().join("many");
    // Every process reads, changes and rewrites the whole index: without a lock across processes
    // most of these labels would be lost to each other's writes.
    let children: Vec<_> = (0..episodes)
        .map(|k| {
            let outcome = if k % 2 == 0 { "success" } else { "failure" };
            Command::new(env!("CARGO_BIN_EXE_dexloop"))
                .args(["label", session.to_str().unwrap(), &k.to_string(), outcome])
                .stdout(Stdio::null())
                .spawn()
                .unwrap()
        })
        .collect();
    for mut c in children {
        assert!(c.wait().unwrap().success());
    }
    let index = SessionIndex::load(&session).unwrap().unwrap();
    for e in &index.episodes {
        let want = if e.index % 2 == 0 { Outcome::Success } else { Outcome::Failure };
        assert_eq!(
            e.outcome,
            want,
            "episode {}: {:?}",
            e.index,
            index.episodes.iter().map(|e| e.outcome).collect::<Vec<_>>()
        );
    }
    let leftovers: Vec<_> = std::fs::read_dir(&session)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}
