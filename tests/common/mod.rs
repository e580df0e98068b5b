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

/// The Python interpreter that has the conformance peers (the official readers and reference
/// clients of `.ci/python-peers.txt`), when `DEXLOOP_PY_CONFORMANCE=1`; `DEXLOOP_PYTHON` names
/// it (default `python3`). Without the flag the check is skipped and says so, naming `check`.
pub fn python_peers(check: &str) -> Option<String> {
    if std::env::var("DEXLOOP_PY_CONFORMANCE").as_deref() == Ok("1") {
        return Some(std::env::var("DEXLOOP_PYTHON").unwrap_or_else(|_| "python3".into()));
    }
    skipped(check, "DEXLOOP_PY_CONFORMANCE=1 DEXLOOP_PYTHON=<python>, from `source .ci/python-peers.sh`");
    None
}

/// The Python interpreter with the `lerobot` that reads `format` ("v3.0": 0.4.4 from
/// `DEXLOOP_LEROBOT_PYTHON`; "v2.1": 0.3.3 from `DEXLOOP_LEROBOT_V21_PYTHON`), or a skip naming `check`.
pub fn lerobot_python(format: &str, check: &str) -> Option<String> {
    let var = if format == "v2.1" { "DEXLOOP_LEROBOT_V21_PYTHON" } else { "DEXLOOP_LEROBOT_PYTHON" };
    match std::env::var(var) {
        Ok(python) if !python.is_empty() => Some(python),
        _ => {
            skipped(check, &format!("{var}=<python with lerobot>, from `source .ci/python-peers.sh`"));
            None
        }
    }
}

/// Says on the terminal which check did not run and what it needs. Written to stderr directly:
/// libtest swallows `println!` and `eprintln!` of a passing test, and a skip must show. Under
/// `DEXLOOP_REQUIRE_ALL_CHECKS=1` (`.ci/run`) a skip is a failure instead.
pub fn skipped(check: &str, needs: &str) {
    use std::io::Write;
    let message = format!("check skipped: {check} (needs {needs}; `.ci/run` sets up every peer)");
    assert!(std::env::var("DEXLOOP_REQUIRE_ALL_CHECKS").as_deref() != Ok("1"), "{message}");
    let _ = writeln!(std::io::stderr(), "{message}");
}

/// A link key file in `dir` (one line of 32 bytes `byte`, readable by its owner only, as the
/// station and the bridges require), and the key as the station loads it.
pub fn key_file(dir: &Path, name: &str, byte: u8) -> (PathBuf, dexloop::drivers::link_auth::LinkKey) {
    use std::os::unix::fs::PermissionsExt;
    let path = dir.join(name);
    std::fs::write(&path, format!("# test key\n{}\n", format!("{byte:02x}").repeat(32))).unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
    let key = dexloop::drivers::link_auth::LinkKey::load(&path).unwrap();
    (path, key)
}

/// A child process killed when the test lets go of it, however the test ends, so that a failing
/// test never leaves one behind (holding the test's output open, and the run with it).
pub struct Reaper(pub std::process::Child);

impl Drop for Reaper {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl std::ops::Deref for Reaper {
    type Target = std::process::Child;
    fn deref(&self) -> &std::process::Child {
        &self.0
    }
}

impl std::ops::DerefMut for Reaper {
    fn deref_mut(&mut self) -> &mut std::process::Child {
        &mut self.0
    }
}
