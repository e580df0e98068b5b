//! The OpenVR tracker bridge (`devices/bridges/openvr_udp_bridge.py`) with the real OpenVR bindings
//! (`openvr`, in the conformance venv) and no SteamVR: it reports the trackers absent in OpenVR's
//! own words, tries again, and exits cleanly.

use crate::common;
use std::process::Command;

#[test]
fn without_steamvr_the_tracker_bridge_reports_absent_and_tries_again() {
    let Some(python) = common::python_peers("the OpenVR tracker bridge against the real openvr bindings") else {
        return;
    };
    let home = tempfile::tempdir().unwrap();
    let out = Command::new(python)
        .arg(common::root().join("devices/bridges/openvr_udp_bridge.py"))
        .args(["--to", "127.0.0.1:9", "--seconds", "1.0", "--retry-s", "0.2"])
        // No SteamVR install: OpenVR looks for its path registry under $HOME.
        .env("HOME", home.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(!stderr.contains("Traceback"), "{stderr}");
    let tries = stderr.matches("trackers: absent: InitError_").count();
    assert!(tries >= 2, "tried again: {stderr}");
}
