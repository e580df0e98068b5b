//! Rerun logging: a headless scenario logged live to an `.rrd`, and a recorded episode replayed
//! into one. The files are read back with the `rerun-sdk` Python package (DEXLOOP_PY_CONFORMANCE=1)
//! and the rows per entity path are compared with what the run did.
#![cfg(feature = "viz")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::common;

use dexloop::layout::Block;
use dexloop::session::headless::run_headless_with;
use dexloop::session::station::LoadedRig;
use dexloop::viz::{LiveViz, RerunTarget};
use std::collections::BTreeMap;
use std::path::Path;

fn rig() -> LoadedRig {
    LoadedRig::load(&common::root().join("devices/sim.toml")).unwrap()
}

/// Read the file back with rerun-sdk and compare rows per entity with `expect`.
fn check_rrd(rrd: &Path, expect: &BTreeMap<String, u64>) {
    let Some(python) = common::python_peers("the .rrd read back by rerun-sdk") else {
        return;
    };
    let expect_file = rrd.with_extension("expect.json");
    std::fs::write(&expect_file, serde_json::to_vec_pretty(expect).unwrap()).unwrap();
    let status = std::process::Command::new(python)
        .arg(common::root().join("tests/conformance/check_rerun.py"))
        .arg(rrd)
        .arg(&expect_file)
        .status()
        .unwrap();
    assert!(status.success(), "rerun-sdk read-back of {} failed", rrd.display());
}

fn per_block(expect: &mut BTreeMap<String, u64>, which: &str, rows: u64) {
    for block in Block::ALL {
        expect.insert(format!("commands/{which}/{}", block.name()), rows);
    }
}

#[test]
fn a_live_scenario_logs_skeletons_cameras_commands_and_events() {
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("live.rrd");
    let viz = LiveViz::start(&RerunTarget::Save(rrd.clone()), &rig(), true).unwrap();
    let (collector, collected) = dexloop::session::collector::FrameCollector::new();
    let options = common::options("dagger_round.toml");
    let summary = run_headless_with(&options, vec![Box::new(collector), viz.observer().unwrap()]).unwrap();
    let stats = viz.finish().unwrap();
    let c = collected.lock().unwrap().clone();
    let frames = c.frames.len() as u64;
    assert_eq!(stats["ticks_logged"], frames);
    assert_eq!(stats["dropped"], 0);
    assert_eq!(stats["log_errors"], 0, "{stats}");
    assert!(frames > 400 && summary.frames == frames);
    // Three 30 Hz cameras over the run.
    assert!(stats["images_logged"].as_u64().unwrap() >= 3 * (frames - 3), "{stats}");

    let measured = c.frames.iter().filter(|f| f.measured.is_some()).count() as u64;
    let policy = c.frames.iter().filter(|f| f.policy_frame.is_some()).count() as u64;
    let blend = c.frames.iter().filter(|f| f.blend_alpha.is_some()).count() as u64;
    let frame_times: std::collections::HashSet<u64> = c.frames.iter().map(|f| f.time_ns).collect();
    let shown: Vec<_> = c.events.iter().filter(|e| frame_times.contains(&e.time_ns)).collect();
    let alarms = shown
        .iter()
        .filter(|e| e.is_alarm() || matches!(e.kind, dexloop::control::EventKind::AlarmCleared { .. }))
        .count() as u64;
    assert!(policy > 0 && blend > 0, "the scenario runs the policy and a takeover blend");
    assert_eq!(stats["texts_logged"], shown.len() as u64);

    let mut expect = BTreeMap::new();
    per_block(&mut expect, "executed", frames);
    per_block(&mut expect, "operator", frames);
    per_block(&mut expect, "policy", policy);
    for side in ["left", "right"] {
        for (root, rows) in [("world/robot", measured), ("world/operator", frames)] {
            for leaf in ["arm", "flange", "flange/hand"] {
                expect.insert(format!("{root}/{side}/{leaf}"), rows);
            }
        }
    }
    expect.insert("control/blend_alpha".into(), blend);
    // The latency budget: a hold flag at every policy-mode tick, a turnaround at every reply.
    let policy_mode = c.frames.iter().filter(|f| f.mode == dexloop::control::Mode::Policy).count() as u64;
    let chunks =
        shown.iter().filter(|e| matches!(e.kind, dexloop::control::EventKind::PolicyChunkStarted { .. })).count();
    assert!(chunks > 0);
    expect.insert("latency/hold".into(), policy_mode);
    expect.insert("latency/turnaround_ms".into(), chunks as u64);
    expect.insert("latency/robot_age_ms".into(), measured);
    expect.insert("log/events".into(), shown.len() as u64 - alarms);
    expect.insert("log/alarms".into(), alarms);
    expect.insert("cameras/head".into(), stats["images_logged"].as_u64().unwrap() / 3);
    check_rrd(&rrd, &expect);
}

#[test]
fn a_recorded_episode_replays_into_rerun() {
    let dir = tempfile::tempdir().unwrap();
    let mut options = common::options("record_session.toml");
    options.out = Some(dir.path().to_path_buf());
    dexloop::session::headless::run_headless(&options).unwrap();
    let episode = dir.path().join("record_session/0000.mcap");
    let frames = dexloop::record::read_frames(&episode).unwrap();
    let cameras = dexloop::record::cameras::read_cameras(&episode).unwrap();
    let (first, last) = (frames[0].time_ns, frames[frames.len() - 1].time_ns);

    let rrd = dir.path().join("replay.rrd");
    let viz = LiveViz::start(&RerunTarget::Save(rrd.clone()), &rig(), true).unwrap();
    assert_eq!(viz.send_recording(&episode).unwrap(), frames.len() as u64);
    let stats = viz.finish().unwrap();
    assert_eq!(stats["ticks_logged"], frames.len() as u64);
    assert_eq!(stats["dropped"], 0);

    let mut expect = BTreeMap::new();
    per_block(&mut expect, "executed", frames.len() as u64);
    for (name, track) in &cameras {
        let shown = track.capture_ns.iter().filter(|&&t| t <= last).count() as u64;
        expect.insert(format!("cameras/{name}"), shown);
    }
    let robot = frames.iter().filter(|f| f.measured.is_some()).count() as u64;
    expect.insert("world/robot/left/arm".into(), robot);
    // A tracker shows at each frame with a new sample since the previous one (transform + point).
    let trackers = &dexloop::record::inputs::read_inputs(&episode).unwrap().trackers[0];
    let mut previous: Option<u64> = None;
    let mut tracker_frames = 0;
    for f in &frames {
        if trackers.iter().any(|s| previous.is_none_or(|p| s.capture_ns > p) && s.capture_ns <= f.time_ns) {
            tracker_frames += 1;
        }
        previous = Some(f.time_ns);
    }
    assert!(first < last && tracker_frames > 0);
    expect.insert("world/trackers/left".into(), 2 * tracker_frames);
    check_rrd(&rrd, &expect);

    // Bad input is named: a file that is not a recording.
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not an mcap").unwrap();
    let viz = LiveViz::start(&RerunTarget::Save(dir.path().join("junk.rrd")), &rig(), true).unwrap();
    let err = format!("{:#}", viz.send_recording(&junk).unwrap_err());
    assert!(err.contains("junk.mcap"), "{err}");
    viz.finish().unwrap();
}

#[test]
fn rl_progress_logs_critic_values_and_success_rates() {
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("rl.rrd");
    let logger = dexloop::viz::VizLogger::start(&RerunTarget::Save(rrd.clone()), &rig(), 8, true).unwrap();
    let sender = logger.sender().unwrap();
    // A critic value every chunk of an episode, and a success rate after each evaluation.
    for chunk in 0..5u64 {
        let success_rate = (chunk % 2 == 1).then_some(0.5 + 0.1 * chunk as f64);
        let tick = chunk * 25;
        sender.send_rl(dexloop::viz::message::RlMetrics {
            tick,
            time_ns: tick * 33_333_333,
            critic_value: Some(-0.2 * chunk as f64),
            success_rate,
        });
    }
    drop(sender);
    let stats = logger.finish().unwrap();
    assert_eq!(stats.dropped, 0);
    assert_eq!(stats.log_errors, 0, "{:?}", stats.first_error);
    let expect = BTreeMap::from([("rl/critic_value".to_string(), 5), ("rl/success_rate".to_string(), 2)]);
    check_rrd(&rrd, &expect);
}
