//! The same scenario and seed give a byte-identical executed-command log, run after run.

use dexloop::session::headless::{HeadlessOptions, run_headless};
use dexloop::session::station::ClockKind;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

fn run(scenario: &str, log: &Path) -> dexloop::session::summary::RunSummary {
    let options = HeadlessOptions {
        rig: root().join("devices/sim.toml"),
        session: None,
        scenario: root().join("tests/scenarios").join(scenario),
        clock: ClockKind::Virtual,
        command_log: Some(log.to_path_buf()),
        policy_url: None,
        out: None,
        session_name: None,
        progress: false,
    };
    run_headless(&options).unwrap()
}

#[test]
fn same_scenario_gives_identical_command_bytes() {
    let dir = tempfile::tempdir().unwrap();
    for scenario in ["demo.toml", "teleop_dropouts.toml"] {
        let (a, b) = (dir.path().join("a.bin"), dir.path().join("b.bin"));
        let sa = run(scenario, &a);
        let sb = run(scenario, &b);
        let (ba, bb) = (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
        assert_eq!(ba.len(), sa.frames as usize * 54 * 8);
        assert!(ba == bb, "{scenario}: command logs differ");
        assert_eq!(sa, sb);
    }
}
