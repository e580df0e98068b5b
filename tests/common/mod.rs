//! Helpers shared by the integration tests.
#![allow(dead_code)]

use dexloop::session::collector::{Collected, FrameCollector};
use dexloop::session::headless::{HeadlessOptions, run_headless_with};
use dexloop::session::summary::RunSummary;
use std::path::{Path, PathBuf};

pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

/// Headless options for `tests/scenarios/<scenario>` on the sim rig.
pub fn options(scenario: &str) -> HeadlessOptions {
    HeadlessOptions::new(root().join("devices/sim.toml"), root().join("tests/scenarios").join(scenario))
}

/// Run a scenario, keeping every frame and event.
pub fn run_collected(options: &HeadlessOptions) -> (RunSummary, Collected) {
    let (collector, collected) = FrameCollector::new();
    let summary = run_headless_with(options, vec![Box::new(collector)]).unwrap();
    let c = collected.lock().unwrap().clone();
    (summary, c)
}

/// Run `tests/scenarios/<scenario>` on the sim rig, keeping every frame and event.
pub fn run(scenario: &str) -> (RunSummary, Collected) {
    run_collected(&options(scenario))
}

#[cfg(feature = "codec")]
pub mod rl;
