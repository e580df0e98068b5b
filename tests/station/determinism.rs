//! The same scenario and seed give a byte-identical executed-command log, run after run.

use crate::common;
use dexloop::session::headless::run_headless;
use std::path::Path;

fn run(scenario: &str, log: &Path) -> dexloop::session::summary::RunSummary {
    let mut options = common::options(scenario);
    options.command_log = Some(log.to_path_buf());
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
