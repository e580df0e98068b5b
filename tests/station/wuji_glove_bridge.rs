//! The Wuji Glove bridge (`devices/bridges/wuji_glove_udp_bridge.py`) with Wuji's official SDK
//! (`wuji-sdk`, in the conformance venv): with no glove attached it reports each glove absent in
//! the SDK's own words, tries again and never fails; recorded hand landmarks go through the SDK's
//! own retargeter and reach the station's UDP glove receiver as Wuji joint angles, in dexloop's
//! joint order, within the official hand's limits, with the glove's own time stamps, over a keyed
//! link; its device reports reach the station, and a calibration request gets the SDK's answer.

use crate::common;
use dexloop::clock::{Clock, RealClock};
use dexloop::devices::Gloves;
use dexloop::drivers::glove_link::GloveLink;
use dexloop::drivers::udp_glove::udp_gloves;
use dexloop::layout::{Side, wuji_hand_limits};
use std::process::Command;
use std::sync::Arc;
use std::time::{Duration, Instant};

fn bridge() -> std::path::PathBuf {
    common::root().join("devices/bridges/wuji_glove_udp_bridge.py")
}

/// Wait until `f` gives something, or fail with what the link saw.
fn wait_for<T>(link: &GloveLink, what: &str, mut f: impl FnMut() -> Option<T>) -> T {
    let t0 = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "{what}: {:?}", link.stats.snapshot());
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn an_absent_wuji_glove_is_reported_in_the_sdks_words_tried_again_and_cannot_be_calibrated() {
    let Some(python) = common::python_peers("the Wuji Glove bridge against the official wuji-sdk") else { return };
    let clock: Arc<dyn Clock> = Arc::new(RealClock::default());
    let gloves = udp_gloves("127.0.0.1:0", None, clock).unwrap();
    let link = gloves.link.clone().unwrap();
    let to = gloves.local_addr.unwrap().to_string();
    let child = Command::new(python)
        .arg(bridge())
        .args(["--to", &to, "--seconds", "2.5", "--retry-s", "0.3"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The station hears each glove reported absent, in the SDK's words.
    for side in ["left", "right"] {
        let r = wait_for(&link, "an absent report", || {
            link.stats.snapshot().reported.into_iter().find(|r| r.side.as_deref() == Some(side))
        });
        assert_eq!(r.state, "absent", "{r:?}");
        assert!(r.message.as_deref().unwrap_or("").contains("Device not found"), "{r:?}");
    }
    // Asked to calibrate, the bridge says why it cannot.
    let id = link.request_calibration(Side::Left).unwrap();
    let answer = wait_for(&link, "a calibration answer", || link.calibration(Side::Left, id));
    assert_eq!(answer.state, "failed", "{answer:?}");
    let why = answer.result.unwrap_or_default();
    assert!(why.contains("the left glove is absent: Device not found"), "{why}");
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(!stderr.contains("Traceback"), "{stderr}");
    for side in ["left", "right"] {
        let tries = stderr.matches(&format!("glove {side}: absent: Device not found")).count();
        assert!(tries >= 2, "the {side} glove is tried again: {stderr}");
    }
    assert!(stderr.contains("sent {'left': 0, 'right': 0}"), "{stderr}");
    assert_eq!(link.stats.snapshot().samples, 0);
}

/// MediaPipe's 21 landmarks (m, wrist at the origin, fingers along +y) of a flat hand or a fist,
/// mirrored for the left hand.
fn landmarks(side: Side, fist: bool) -> Vec<[f64; 3]> {
    let mut k = vec![[0.0; 3]; 21];
    let xs = [-0.03, -0.02, 0.0, 0.02, 0.04];
    for (finger, base) in [1usize, 5, 9, 13, 17].into_iter().enumerate() {
        let x = xs[finger];
        for j in 0..4 {
            k[base + j] = if finger == 0 {
                [x + 0.01 * j as f64, 0.03 + 0.025 * j as f64, 0.0]
            } else {
                [x, 0.03 + 0.025 * (j + 1) as f64, 0.0]
            };
        }
        if fist && finger > 0 {
            k[base..base + 4].copy_from_slice(&[[x, 0.08, 0.0], [x, 0.08, -0.03], [x, 0.06, -0.04], [x, 0.05, -0.02]]);
        }
    }
    if side == Side::Left {
        for p in &mut k {
            p[0] = -p[0];
        }
    }
    k
}

#[test]
fn wuji_landmarks_reach_the_station_as_wuji_joint_angles() {
    let Some(python) = common::python_peers("the Wuji Glove bridge against the official wuji-sdk") else { return };
    let clock: Arc<dyn Clock> = Arc::new(RealClock::default());
    let dir = tempfile::tempdir().unwrap();
    let (key_path, key) = common::key_file(dir.path(), "gloves.key", 0x3c);
    let mut gloves = udp_gloves("127.0.0.1:0", Some(key), clock.clone()).unwrap();
    let to = gloves.local_addr.unwrap();
    let stats = gloves.drivers[0].1.stats.clone();
    let link = gloves.link.clone().unwrap();
    // The right hand ends closed, the left one open.
    let mut frames = Vec::new();
    for (side, name, last_fist) in [(Side::Right, "right", true), (Side::Left, "left", false)] {
        for k in 0..20 {
            let fist = (k >= 10) == last_fist;
            let t_us = 5_000_000 + 1000 * frames.len() as u64;
            frames.push(serde_json::json!({"side": name, "keypoints": landmarks(side, fist), "timestamp_us": t_us}));
        }
    }
    let file = dir.path().join("frames.json");
    std::fs::write(&file, serde_json::to_vec(&frames).unwrap()).unwrap();
    let child = Command::new(python)
        .arg(bridge())
        .args(["--to", &to.to_string(), "--replay"])
        .arg(&file)
        .args(["--rate", "400", "--seconds", "1.5", "--auth-key"])
        .arg(&key_path)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    wait_for(&link, "40 frames", || (stats.snapshot().samples >= 40).then_some(()));
    // Sealed both ways: the bridge answers a sealed request and refuses an unsealed one.
    let id = link.request_calibration(Side::Right).unwrap();
    let answer = wait_for(&link, "a calibration answer", || link.calibration(Side::Right, id));
    assert_eq!(answer.state, "failed", "{answer:?}");
    assert!(answer.result.as_deref().unwrap_or("").contains("no glove: calibration cannot run"), "{answer:?}");
    let unsealed = dexloop::drivers::device_report::CalibrateRequest { side: Side::Left, request_id: 99 }.encode();
    std::net::UdpSocket::bind("127.0.0.1:0").unwrap().send_to(&unsealed, link.peer().unwrap()).unwrap();
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("request refused: unauthenticated datagram"), "{stderr}");
    assert!(link.calibration(Side::Left, 99).is_none());
    let s = stats.snapshot();
    assert_eq!((s.samples, s.malformed, s.crc_errors, s.gaps, s.rejected_auth), (40, 0, 0, 0, 0), "{s:?}");
    let reported: Vec<_> = s.reported.iter().map(|r| (r.side.clone().unwrap_or_default(), r.state.clone())).collect();
    assert!(reported.contains(&("left".into(), "connected".into())), "{reported:?}");
    let limits = wuji_hand_limits();
    let now = clock.now_ns();
    let right = gloves.latest(Side::Right, now).unwrap().value;
    let left = gloves.latest(Side::Left, now).unwrap().value;
    for (hand, name) in [(&right, "right"), (&left, "left")] {
        for (j, (lo, hi)) in limits.iter().enumerate() {
            let a = hand.angles_rad[j];
            assert!(a >= lo - 1e-3 && a <= hi + 1e-3, "{name} joint {j}: {a} outside [{lo}, {hi}]");
        }
        assert!(hand.confidence.iter().all(|c| *c == 1.0));
    }
    // The glove's own clock rides along (the last frame of each hand), next to the station's.
    assert_eq!((right.device_time_us, left.device_time_us), (Some(5_019_000), Some(5_039_000)));
    // Index to little fingers (joints 4..20, four each): joint1 flexes the knuckle, joint2 spreads,
    // joints 3 and 4 curl; the fist bends them all, the flat hand none.
    for finger in 1..5 {
        let (flex, curl) = (finger * 4, finger * 4 + 2);
        assert!(
            right.angles_rad[flex] > 1.0 && right.angles_rad[curl] > 1.0,
            "fist finger {finger}: {:?}",
            right.angles_rad
        );
        assert!(
            left.angles_rad[flex] < 0.4 && left.angles_rad[curl] < 0.4,
            "flat finger {finger}: {:?}",
            left.angles_rad
        );
        assert!(right.angles_rad[flex + 1].abs() < 0.37, "spread stays in its range");
    }
}

/// A rig like devices/example_wuji.toml with simulated trackers and robot, its gloves a Wuji
/// Glove bridge's UDP link on `port`, written into `dir`.
fn wuji_rig(dir: &std::path::Path, port: u16) -> std::path::PathBuf {
    let devices = common::root().join("devices");
    let sim = std::fs::read_to_string(devices.join("sim.toml")).unwrap();
    let sim = sim.replace("\"kinematics/", &format!("\"{}/kinematics/", devices.display()));
    let gloves = format!("[gloves]\nkind = \"wuji\"\nbind = \"127.0.0.1:{port}\"\n");
    let rig = sim.replace("[gloves]\nkind = \"sim\"\nrate_hz = 120.0\n", &gloves);
    assert!(rig.contains("kind = \"wuji\""), "devices/sim.toml's [gloves] changed: mend this test");
    let path = dir.join("wuji.toml");
    std::fs::write(&path, rig).unwrap();
    path
}

fn calibrate_cli(rig: &std::path::Path, out: &std::path::Path, side: Option<&str>) -> std::process::Child {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_dexloop"));
    cmd.arg("--rig").arg(rig).arg("calibrate").arg("--out").arg(out);
    if let Some(side) = side {
        cmd.args(["--side", side]);
    }
    cmd.stderr(std::process::Stdio::piped()).spawn().unwrap()
}

#[test]
fn dexloop_calibrate_runs_the_bridges_flow_and_says_why_an_absent_glove_cannot() {
    let Some(python) = common::python_peers("the Wuji Glove bridge against the official wuji-sdk") else { return };
    let dir = tempfile::tempdir().unwrap();
    let port = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let rig = wuji_rig(dir.path(), port);
    let out = dir.path().join("gloves.toml");
    let station = calibrate_cli(&rig, &out, Some("left"));
    std::thread::sleep(Duration::from_millis(300));
    let bridge = Command::new(python)
        .arg(bridge())
        .args(["--to", &format!("127.0.0.1:{port}"), "--seconds", "4", "--retry-s", "0.3"])
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let result = station.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(!result.status.success(), "{stderr}");
    assert!(
        stderr.contains("the left glove's calibration failed: the left glove is absent: Device not found"),
        "{stderr}"
    );
    assert!(!out.exists(), "nothing is saved after a failed calibration");
    bridge.wait_with_output().unwrap();
}

#[test]
fn dexloop_calibrate_follows_a_bridge_through_its_steps_and_saves_the_identity() {
    // The station's side of the flow, against a peer that answers as the bridge does (the bridge's
    // own side runs against the real SDK above, where no glove can complete it).
    use dexloop::drivers::device_report::{CalibrateRequest, CalibrationProgress, ReportedDevice, encode_report};
    let dir = tempfile::tempdir().unwrap();
    let port = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let rig = wuji_rig(dir.path(), port);
    let out = dir.path().join("gloves.toml");
    let station = calibrate_cli(&rig, &out, None);
    let peer = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    peer.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
    let to = format!("127.0.0.1:{port}");
    let report = |side: &str, serial: &str, calibration: Option<CalibrationProgress>| ReportedDevice {
        device: "wuji_glove".into(),
        side: Some(side.into()),
        state: if calibration.is_some() { "calibrating" } else { "connected" }.into(),
        serial: Some(serial.into()),
        firmware: Some("2.1.0".into()),
        calibration,
        ..Default::default()
    };
    let mut answered = Vec::new();
    let t0 = Instant::now();
    while answered.len() < 2 && t0.elapsed() < Duration::from_secs(10) {
        for (side, serial) in [("left", "WG-L-01"), ("right", "WG-R-02")] {
            peer.send_to(&encode_report(&report(side, serial, None)), &to).unwrap();
        }
        let mut buf = [0u8; 64];
        let Ok((n, _)) = peer.recv_from(&mut buf) else { continue };
        let request = CalibrateRequest::decode(&buf[..n]).unwrap();
        let (side, serial) = if request.side == Side::Left { ("left", "WG-L-01") } else { ("right", "WG-R-02") };
        for (step, state) in [(0, "running"), (1, "running"), (1, "done")] {
            let progress = CalibrationProgress {
                request_id: request.request_id,
                state: state.into(),
                step_index: step,
                step_total: 2,
                step_name: ["open hand", "fist"][step as usize].into(),
                progress: 0.5,
                result: (state == "done").then(|| "5 poses, hand model /tmp/cal.urdf".into()),
                ..Default::default()
            };
            peer.send_to(&encode_report(&report(side, serial, Some(progress))), &to).unwrap();
            std::thread::sleep(Duration::from_millis(120));
        }
        answered.push(request.side);
    }
    let result = station.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(result.status.success(), "{stderr}");
    assert_eq!(answered, vec![Side::Left, Side::Right], "left, then right: {stderr}");
    assert!(stderr.contains("Left glove: running step 2/2 fist"), "{stderr}");
    assert!(stderr.contains("right glove done: 5 poses, hand model /tmp/cal.urdf"), "{stderr}");
    let saved = dexloop::retarget::glove::GloveCalibration::load(&out).unwrap();
    assert_eq!(saved.glove, "wuji-glove WG-L-01 WG-R-02");
    assert_eq!(saved, dexloop::retarget::glove::GloveCalibration::identity("wuji-glove WG-L-01 WG-R-02"));
}
