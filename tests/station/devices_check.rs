//! `dexloop devices check` as a user runs it: the binary, a rig file, the report and exit code.

use dexloop::clock::{Clock, RealClock};
use dexloop::config::SimRobotConfig;
use dexloop::drivers::sim_robot_endpoint::{EndpointConfig, SimRobotEndpoint};
use dexloop::layout::{JointLimits, JointVector};
use dexloop::sim::robot::{SharedRobot, SimRobot};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

fn devices_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("devices")
}

/// `devices/example_real.toml` with absolute kinematics paths and the given edits, in a temp dir.
fn write_rig(dir: &Path, edit: impl Fn(String) -> String) -> PathBuf {
    let d = devices_dir();
    let text = std::fs::read_to_string(d.join("example_real.toml"))
        .unwrap()
        .replace("\"kinematics/", &format!("\"{}/kinematics/", d.display()))
        .replace("\"calibration/", &format!("\"{}/calibration/", d.display()));
    let path = dir.join("rig.toml");
    std::fs::write(&path, edit(text)).unwrap();
    path
}

fn unused_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

#[test]
fn absent_devices_give_a_clear_report_and_a_failing_exit() {
    let dir = tempfile::tempdir().unwrap();
    let port = unused_udp_port();
    let rig = write_rig(dir.path(), |t| {
        t.replace("/dev/serial/by-id/usb-dexglove-left-if00", "/nonexistent/glove-left")
            .replace("/dev/serial/by-id/usb-dexglove-right-if00", "/nonexistent/glove-right")
            .replace("0.0.0.0:9871", "127.0.0.1:0")
            .replace("127.0.0.1:9870", &format!("127.0.0.1:{port}"))
    });
    let t0 = std::time::Instant::now();
    let out = Command::new(env!("CARGO_BIN_EXE_dexloop"))
        .args(["devices", "check", "--listen-s", "1", "--rig"])
        .arg(&rig)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "must fail:\n{stdout}\n{stderr}");
    let required = ["gloves.left", "gloves.right", "trackers.left_wrist", "trackers.right_wrist", "robot.bridge"];
    for name in required.into_iter().chain(["camera.head", "camera.wrist_left", "camera.wrist_right"]) {
        let line = stdout.lines().find(|l| l.starts_with(name)).unwrap_or_else(|| panic!("{name} missing:\n{stdout}"));
        assert!(line.contains("ABSENT") && line.contains("never"), "{line}");
    }
    let glove = stdout.lines().find(|l| l.starts_with("gloves.left")).unwrap();
    assert!(glove.contains("/nonexistent/glove-left"), "the open error names the path: {glove}");
    let camera = stdout.lines().find(|l| l.starts_with("camera.head")).unwrap();
    assert!(camera.contains("/dev/v4l/by-id/usb-Logitech_BRIO_head-video-index0"), "names the device: {camera}");
    let chest = stdout.lines().find(|l| l.starts_with("trackers.chest_reference")).unwrap();
    assert!(chest.contains(" no "), "chest is optional: {chest}");
    assert!(stderr.contains("required device(s) missing") && stderr.contains("gloves.left"), "{stderr}");
    assert!(!stderr.contains("trackers.chest_reference"), "optional devices do not fail the check: {stderr}");
    assert!(t0.elapsed().as_secs_f64() < 10.0);
}

#[test]
fn a_present_robot_bridge_passes() {
    let clock: Arc<dyn Clock> = Arc::new(RealClock::default());
    let cfg = SimRobotConfig { lag_s: 0.05, noise_rad: 0.0, state_rate_hz: 100.0 };
    let robot = SharedRobot::new(SimRobot::new(
        cfg,
        1,
        JointLimits { lower: JointVector([-3.0; 54]), upper: JointVector([3.0; 54]) },
        JointVector::zeros(),
        clock.now_ns(),
    ));
    let ep = SimRobotEndpoint::spawn(
        EndpointConfig { bind: "127.0.0.1:0".into(), command_timeout_s: 0.25, state_rate_hz: 100.0, key: None },
        robot,
        clock,
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let rig = write_rig(dir.path(), |t| {
        let t = t.replace("127.0.0.1:9870", &ep.local_addr.to_string());
        // Simulated gloves, trackers and camera: only the robot is real here.
        let start = t.find("[trackers]").unwrap();
        format!(
            "{}[trackers]\nkind = \"sim\"\nrate_hz = 90.0\n\n[gloves]\nkind = \"sim\"\nrate_hz = 120.0\n\n{}",
            &t[..start],
            "[[cameras]]\nname = \"head\"\nsource = { kind = \"sim\", view = \"head\" }\nwidth = 224\nheight = 224\nrate_hz = 30.0\n"
        )
    });
    let out = Command::new(env!("CARGO_BIN_EXE_dexloop"))
        .args(["devices", "check", "--listen-s", "1", "--json", "--rig"])
        .arg(&rig)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let robot = report["devices"]
        .as_array()
        .unwrap()
        .iter()
        .find(|d| d["name"].as_str().unwrap().starts_with("robot.bridge"))
        .unwrap();
    assert_eq!(robot["present"], true);
    let rate = robot["rate_hz"].as_f64().unwrap();
    assert!((70.0..130.0).contains(&rate), "state rate {rate}");
}

#[test]
fn the_wuji_rig_check_shows_what_each_vendor_bridge_reports() {
    // devices/example_wuji.toml with its three bridges running and no hardware: each link is heard,
    // and below it the devices behind it, absent in their SDK's own words.
    let Some(python) = crate::common::python_peers("the Wuji bridges against the official SDKs") else { return };
    let dir = tempfile::tempdir().unwrap();
    let (robot, trackers, gloves) = (unused_udp_port(), unused_udp_port(), unused_udp_port());
    let d = devices_dir();
    let text = std::fs::read_to_string(d.join("example_wuji.toml"))
        .unwrap()
        .replace("\"kinematics/", &format!("\"{}/kinematics/", d.display()))
        .replace("\"calibration/", &format!("\"{}/calibration/", d.display()))
        .replace("127.0.0.1:9870", &format!("127.0.0.1:{robot}"))
        .replace("127.0.0.1:9871", &format!("127.0.0.1:{trackers}"))
        .replace("127.0.0.1:9872", &format!("127.0.0.1:{gloves}"));
    let rig = dir.path().join("wuji.toml");
    std::fs::write(&rig, text).unwrap();
    let bridges = d.join("bridges");
    let spawn = |script: &str, args: Vec<String>| {
        Command::new(&python)
            .arg(bridges.join(script))
            .args(args)
            .env("HOME", dir.path()) // no SteamVR here
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap()
    };
    let s = |v: &str| v.to_string();
    let children = [
        spawn("wuji_glove_udp_bridge.py", vec![s("--to"), format!("127.0.0.1:{gloves}"), s("--seconds"), s("6")]),
        spawn("openvr_udp_bridge.py", vec![s("--to"), format!("127.0.0.1:{trackers}"), s("--seconds"), s("6")]),
        spawn(
            "wuji_hand_endpoint.py",
            vec![s("--bind"), format!("127.0.0.1:{robot}"), s("--arms"), s("127.0.0.1:9"), s("--seconds"), s("6")],
        ),
    ];
    let out = Command::new(env!("CARGO_BIN_EXE_dexloop"))
        .args(["devices", "check", "--listen-s", "3", "--rig"])
        .arg(&rig)
        .output()
        .unwrap();
    for mut c in children {
        c.wait().unwrap();
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the wrist trackers are required and absent:\n{stdout}\n{stderr}");
    for (line, says) in [
        ("    wuji_glove left: absent", "Device not found"),
        ("    wuji_glove right: absent", "Device not found"),
        ("    wuji_hand left: absent", "No device found"),
        ("    wuji_hand right: absent", "No device found"),
        ("    openvr: absent", "InitError_"),
    ] {
        let found = stdout.lines().find(|l| l.starts_with(line)).unwrap_or_else(|| panic!("{line}:\n{stdout}"));
        assert!(found.contains(says), "{found}");
    }
    // The hand endpoint's link itself is present (it answers with states and its faults).
    let bridge = stdout.lines().find(|l| l.starts_with("robot.bridge")).unwrap();
    assert!(bridge.contains("PRESENT"), "{bridge}");
}
