//! The OpenVR tracker bridge (`devices/bridges/openvr_udp_bridge.py`) with the real OpenVR bindings
//! (`openvr`, in the conformance venv) and no SteamVR: it reports the trackers absent in OpenVR's
//! own words, to its stderr and to the station as a sealed device report, tries again, and exits
//! cleanly; its fake mode's poses reach the station through the keyed link.

use crate::common;
use dexloop::clock::{Clock, RealClock};
use dexloop::config::{OneEuroConfig, TrackerRole, TrackerRoleConfig};
use dexloop::drivers::udp_trackers::udp_trackers;
use std::process::Command;
use std::sync::Arc;

#[test]
fn without_steamvr_the_tracker_bridge_reports_absent_and_tries_again() {
    let Some(python) = common::python_peers("the OpenVR tracker bridge against the real openvr bindings") else {
        return;
    };
    let home = tempfile::tempdir().unwrap();
    let (key_path, key) = common::key_file(home.path(), "trackers.key", 0xa7);
    let clock: Arc<dyn Clock> = Arc::new(RealClock::default());
    let roles = [TrackerRoleConfig {
        serial: "LHR-FAKE0001".into(),
        role: TrackerRole::LeftWrist,
        mounting_offset: Default::default(),
        required: true,
    }];
    let trackers = udp_trackers("127.0.0.1:0", Some(key), &roles, OneEuroConfig::default(), clock).unwrap();
    let to = trackers.local_addr.unwrap().to_string();
    let out = Command::new(&python)
        .arg(common::root().join("devices/bridges/openvr_udp_bridge.py"))
        .args(["--to", &to, "--seconds", "1.0", "--retry-s", "0.2", "--auth-key"])
        .arg(&key_path)
        // No SteamVR install: OpenVR looks for its path registry under $HOME.
        .env("HOME", home.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(!stderr.contains("Traceback"), "{stderr}");
    let tries = stderr.matches("trackers: absent: InitError_").count();
    assert!(tries >= 2, "tried again: {stderr}");
    std::thread::sleep(std::time::Duration::from_millis(100));
    let s = trackers.socket.stats.snapshot();
    let r = s.reported.iter().find(|r| r.device == "openvr").unwrap_or_else(|| panic!("reported: {s:?}"));
    assert_eq!(r.state, "absent");
    assert!(r.message.as_deref().unwrap_or("").starts_with("InitError_"), "{r:?}");
    assert_eq!((s.rejected_auth, s.malformed), (0, 0), "{s:?}");

    // Fake poses through the same keyed link.
    let out = Command::new(python)
        .arg(common::root().join("devices/bridges/openvr_udp_bridge.py"))
        .args(["--to", &to, "--seconds", "0.3", "--rate", "100", "--fake", "LHR-FAKE0001", "--auth-key"])
        .arg(&key_path)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    std::thread::sleep(std::time::Duration::from_millis(100));
    let role = trackers.roles[0].2.snapshot();
    assert!(role.samples >= 10, "{role:?}");
    assert_eq!(trackers.socket.stats.snapshot().rejected_auth, 0);
}
