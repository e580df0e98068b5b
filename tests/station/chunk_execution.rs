//! Chunk execution modes through the whole station (issue: chunks without stalls): every mode
//! against a server that does not know the real-time chunking keys (openpi's own behaviour), the
//! rtc prefix over the real websocket to a server that continues it, the per-tick latency budget
//! in a recording read back by the official MCAP reader and by `dexloop inspect`, and the
//! chunking experiment on the physics rig.

use crate::common;
use dexloop::config::ChunkExecution;
use dexloop::control::{EventKind, Frame, Mode};
use dexloop::layout::{JOINT_DIM, JointVector};
use dexloop::policy::{InferOutput, Observation, ScriptedSimPolicy, ServeOptions, ServerMetadata, SimPolicy, serve};
use dexloop::session::collector::Collected;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

fn session_file(dir: &Path, mode: ChunkExecution) -> PathBuf {
    let path = dir.join(format!("{}.toml", mode.name()));
    std::fs::write(&path, format!("[policy]\nexecution = \"{}\"\n", mode.name())).unwrap();
    path
}

/// Policy-mode ticks without a chunk frame once the first chunk has started.
fn holds_after_first_chunk(frames: &[Frame]) -> usize {
    let first = frames.iter().position(|f| f.policy_frame.is_some()).expect("a chunk ran");
    frames[first..].iter().filter(|f| f.mode == Mode::Policy && f.policy_frame.is_none()).count()
}

fn faults(c: &Collected) -> Vec<String> {
    c.events
        .iter()
        .filter_map(|e| match &e.kind {
            EventKind::PolicyFault { message, .. } => Some(message.clone()),
            _ => None,
        })
        .collect()
}

#[test]
fn every_mode_runs_against_a_server_that_does_not_know_the_rtc_keys() {
    let dir = tempfile::tempdir().unwrap();
    let server =
        serve("127.0.0.1:0".parse().unwrap(), Box::new(ScriptedSimPolicy::new("hold", 1)), ServeOptions::default())
            .unwrap();
    for mode in ChunkExecution::ALL {
        let mut headless = common::options("remote_policy.toml");
        headless.policy_url = Some(server.url());
        headless.session = Some(session_file(dir.path(), mode));
        let (summary, c) = common::run_collected(&headless);
        assert!(faults(&c).is_empty(), "{mode:?}: {:?}", faults(&c));
        assert!(summary.policy_chunks >= 10, "{mode:?}: {} chunks", summary.policy_chunks);
        assert!(c.frames.iter().all(|f| f.executed.is_finite()));
        assert!(summary.max_command_step_rad <= std::f64::consts::PI / 18.0 + 1e-9);
        let holds = holds_after_first_chunk(&c.frames);
        match mode {
            // Every query tick holds.
            ChunkExecution::Sync => assert!(holds >= summary.policy_chunks as usize - 1, "{holds} holds"),
            _ => assert_eq!(holds, 0, "{mode:?} holds once running"),
        }
    }
    server.shutdown();
}

/// Continues a prefix when it gets one, and ramps arm joint 0 at a fixed step otherwise; remembers
/// the prefix lengths it was sent.
struct Continuing {
    prefixes: Arc<Mutex<Vec<usize>>>,
}

const RAMP_RAD: f64 = 0.004;

impl SimPolicy for Continuing {
    fn metadata(&self) -> ServerMetadata {
        ServerMetadata::default()
    }

    fn infer(&mut self, obs: &Observation) -> Result<InferOutput, String> {
        let state = JointVector::from_slice(&obs.state).ok_or("state")?;
        let prefix = obs.rtc.as_ref().map(|r| r.commands.clone()).unwrap_or_default();
        self.prefixes.lock().unwrap().push(prefix.len());
        let mut rows: Vec<JointVector> = prefix.iter().take(32).copied().collect();
        let mut q = rows.last().copied().unwrap_or(state);
        while rows.len() < 32 {
            q[0] += RAMP_RAD;
            rows.push(q);
        }
        let actions = rows.iter().map(|r| (0..JOINT_DIM).map(|j| (r[j] - state[j]) as f32).collect()).collect();
        Ok(InferOutput { actions, rl_token: None })
    }
}

/// The largest deviation from the ramp's step of joint 0's requested command, once running.
fn ramp_deviation(frames: &[Frame]) -> f64 {
    let first = frames.iter().position(|f| f.policy_frame.is_some()).unwrap();
    let running: Vec<&Frame> = frames[first..].iter().filter(|f| f.policy_frame.is_some()).collect();
    running.windows(2).map(|w| (w[1].requested[0] - w[0].requested[0] - RAMP_RAD).abs()).fold(0.0, f64::max)
}

#[test]
fn the_rtc_prefix_reaches_a_server_that_continues_it_and_the_splice_is_seamless() {
    let dir = tempfile::tempdir().unwrap();
    let mut deviation = Vec::new();
    for mode in [ChunkExecution::Async, ChunkExecution::Rtc] {
        let prefixes = Arc::new(Mutex::new(Vec::new()));
        let policy = Continuing { prefixes: prefixes.clone() };
        let server = serve("127.0.0.1:0".parse().unwrap(), Box::new(policy), ServeOptions::default()).unwrap();
        let mut headless = common::options("remote_policy.toml");
        headless.policy_url = Some(server.url());
        headless.session = Some(session_file(dir.path(), mode));
        let (_, c) = common::run_collected(&headless);
        assert!(faults(&c).is_empty(), "{:?}", faults(&c));
        let sent = prefixes.lock().unwrap().clone();
        match mode {
            ChunkExecution::Rtc => {
                // All but the first query (nothing runs yet) carry the frames that will run.
                assert!(sent.len() > 10 && sent[1..].iter().all(|n| *n >= 1), "{sent:?}");
                assert_eq!(sent[0], 0);
            }
            _ => assert!(sent.iter().all(|n| *n == 0), "async sends no prefix: {sent:?}"),
        }
        deviation.push(ramp_deviation(&c.frames));
        server.shutdown();
    }
    // Without the prefix each chunk restarts from the measured state (which lags the command) and
    // the splice fades that offset out; with it, the chunk continues the command exactly.
    assert!(deviation[0] > 1e-4, "async deviates from the ramp at splices: {}", deviation[0]);
    assert!(deviation[1] < 1e-6, "rtc keeps the ramp through every splice: {}", deviation[1]);
}

#[test]
fn a_recorded_async_episode_carries_its_latency_budget_per_tick() {
    let dir = tempfile::tempdir().unwrap();
    let mut headless = common::options("chunking_policy.toml");
    headless.session = Some(session_file(dir.path(), ChunkExecution::Async));
    headless.out = Some(dir.path().join("rec"));
    let (_, c) = common::run_collected(&headless);
    assert_eq!(holds_after_first_chunk(&c.frames), 0, "the scripted server's 300 ms never stalls async");
    let session = dir.path().join("rec/chunking_policy");
    let file = session.join("0000.mcap");
    let mut ticks = Vec::new();
    dexloop::record::reader::for_each_message(&file, |m| {
        if m.topic == "/control/latency" {
            ticks.push(serde_json::from_slice::<serde_json::Value>(m.data).unwrap());
        }
        Ok(())
    })
    .unwrap();
    let frames = dexloop::record::read_frames(&file).unwrap();
    assert_eq!(ticks.len(), frames.len(), "one latency record per frame");
    let turnarounds: Vec<f64> = ticks.iter().filter_map(|t| t["turnaround_ms"].as_f64()).collect();
    assert!(turnarounds.len() >= 10);
    // 300 ms, seen at the first tick at or after it (30 Hz).
    assert!(turnarounds.iter().all(|t| (299.0..335.0).contains(t)), "{turnarounds:?}");
    assert!(ticks.iter().any(|t| t["dropped_frames"].as_u64().is_some_and(|d| d >= 9)));
    assert!(ticks.iter().all(|t| t["glove_age_ms"].is_array() && t["robot_age_ms"].is_number()));

    let out = std::process::Command::new(env!("CARGO_BIN_EXE_dexloop"))
        .args(["inspect", "--json"])
        .arg(&file)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let figures = report["latency"]["figures"].as_array().unwrap();
    let turnaround = figures.iter().find(|f| f[0] == "turnaround_ms").expect("turnaround summarised");
    let median = turnaround[1]["median"].as_f64().unwrap();
    assert!((299.0..335.0).contains(&median), "median turnaround {median}");
    if let Some(python) = common::python_peers("the latency topic read by the official mcap reader") {
        let status = std::process::Command::new(python)
            .arg(common::root().join("tests/conformance/check_mcap.py"))
            .arg(&session)
            .status()
            .unwrap();
        assert!(status.success(), "official mcap reader rejected the recording");
    }
}

#[test]
fn the_chunking_experiment_shows_async_and_rtc_without_stalls() {
    use dexloop::experiment::chunking::{ChunkingPlan, run_experiment};
    let rig = dexloop::session::station::LoadedRig::load(&common::root().join("devices/sim_physics.toml")).unwrap();
    let plan = ChunkingPlan { latency_ms: 300.0, jitter_ms: 50.0, seeds: 2, first_seed: 1 };
    let report = run_experiment(&rig, &plan).unwrap();
    assert!(report.seeds_without_pick.is_empty(), "{:?}", report.seeds_without_pick);
    let by = |name: &str| report.variants.iter().find(|v| v.variant == name).unwrap().clone();
    let sync = by("sync");
    assert!(sync.mean_hold_ticks > 20.0, "sync holds at every chunk: {}", sync.mean_hold_ticks);
    for name in ["async", "rtc", "rtc, server ignores the keys"] {
        let v = by(name);
        assert_eq!(v.max_hold_ticks, 0, "{name}");
        assert!(v.max_splice_step_rad <= v.max_inside_step_rad + 1e-9, "{name}: {v:?}");
        assert!(v.max_inside_step_rad < std::f64::consts::PI / 18.0);
        assert_eq!(v.rate_limited_frames, 0, "{name}: the safety stage hid nothing");
        assert!(v.success_rate >= sync.success_rate, "{name}");
        assert!(v.mean_completion_s.unwrap() < sync.mean_completion_s.unwrap(), "{name}: {v:?} against {sync:?}");
    }
}
