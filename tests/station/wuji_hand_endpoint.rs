//! The Wuji Hand endpoint (`devices/bridges/wuji_hand_endpoint.py`) with Wuji's official
//! `wujihandpy` (in the conformance venv), between the station's robot-bridge client and an arm
//! endpoint (dexloop's sim endpoint standing in for the arm vendor's). With no hand attached it
//! reports both hands absent in the SDK's own words as the robot's e-stop, so the station would hold
//! everything; it still relays every command to the arms and their measured state back; when the
//! commands stop, its command watchdog holds and says so; it never fails. Each hand is reported
//! (a device report) in the SDK's words; over keyed links the endpoint opens what the station and
//! the arms send and seals what it sends back, and refuses an unsealed command.

use crate::common;
use dexloop::clock::{Clock, RealClock};
use dexloop::config::{RigConfig, SimRobotConfig};
use dexloop::devices::Robot;
use dexloop::drivers::robot_bridge::{BridgeClientConfig, BridgeRobot};
use dexloop::drivers::sim_robot_endpoint::{EndpointConfig, SimRobotEndpoint};
use dexloop::retarget::Retargeter;
use dexloop::session::rig::start_posture;
use dexloop::sim::robot::{SharedRobot, SimRobot};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[test]
fn the_wuji_hand_endpoint_relays_the_arms_and_reports_absent_hands_as_an_estop() {
    let Some(python) = common::python_peers("the Wuji Hand endpoint against the official wujihandpy") else { return };
    // The mapping: a hand block's 20 joints are wujihandpy's 5 fingers x 4 joints, finger-major
    // (the firmware order wuji-sdk's `WujiHandJointHandle` documents: thumb_joint1 .. pinky_joint4).
    let mapping = Command::new(&python)
        .current_dir(common::root().join("devices/bridges"))
        .args(["-c", "import wuji_hand_endpoint as e; b = list(range(20)); a = e.five_by_four(b); assert a[0] == [0, 1, 2, 3] and a[4] == [16, 17, 18, 19], a; assert e.hand_block(a) == b"])
        .output()
        .unwrap();
    assert!(mapping.status.success(), "{}", String::from_utf8_lossy(&mapping.stderr));
    let Loopback { clock, start, arms, adapter, port, mut bridge, _dir } = loopback(python, None, 4.0);

    // Drive the left shoulder 0.1 rad from where it starts, for a second.
    let mut target = start;
    target[0] += 0.1;
    let t0 = Instant::now();
    let mut seen = None;
    while t0.elapsed() < Duration::from_millis(1200) {
        bridge.send_command(&target, clock.now_ns());
        std::thread::sleep(Duration::from_millis(33));
        seen = bridge.state(clock.now_ns());
    }
    let state = seen.expect("a state through the adapter").value;
    let fault = state.fault.clone().unwrap_or_default();
    for side in ["left", "right"] {
        assert!(fault.contains(&format!("{side} hand: absent: No device found")), "{fault}");
    }
    assert!(state.estop, "absent hands are the robot's e-stop");
    assert!(arms.status().commands > 20, "the arm endpoint got the relayed commands: {:?}", arms.status());
    assert!((state.q[0] - target[0]).abs() < 0.02, "the arm state comes back from the arm endpoint: {}", state.q[0]);
    assert_hands_reported_absent(&bridge);

    // The station stops sending (its client is gone): the adapter's command watchdog holds, and
    // its state says so. Read it on a raw socket, after one command of our own.
    drop(bridge);
    let raw = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    raw.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
    raw.send_to(&command(7, &target), format!("127.0.0.1:{port}")).unwrap();
    let t1 = Instant::now();
    let (mut fresh, mut held) = (false, false);
    let mut buf = [0u8; 8192];
    while t1.elapsed() < Duration::from_millis(900) {
        if let Ok(n) = raw.recv(&mut buf) {
            if &buf[..4] == b"DXDS" {
                continue; // a device report
            }
            let (flags, since) = (buf[5], t1.elapsed());
            assert!(n >= 460 && &buf[..4] == b"DXRS");
            fresh |= since < Duration::from_millis(150) && flags & 2 == 0;
            held |= since > Duration::from_millis(400) && flags & 2 != 0;
        }
    }
    assert!(fresh && held, "holding only once commands stop: fresh {fresh}, held {held}");
    let out = adapter.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success() && !stderr.contains("Traceback"), "{stderr}");
    assert!(stderr.matches("right hand: absent:").count() >= 2, "tried again: {stderr}");
}

/// The station's client, the adapter and the arm endpoint (dexloop's sim endpoint) on loopback.
struct Loopback {
    clock: Arc<dyn Clock>,
    start: dexloop::layout::JointVector,
    arms: SimRobotEndpoint,
    adapter: std::process::Child,
    port: u16,
    bridge: BridgeRobot,
    _dir: tempfile::TempDir,
}

/// Start the loopback; with `key`, every link is keyed with it (its file given to the adapter).
fn loopback(python: String, key: Option<u8>, seconds: f64) -> Loopback {
    let clock: Arc<dyn Clock> = Arc::new(RealClock::default());
    let (config, dir) = RigConfig::load(&common::root().join("devices/sim.toml")).unwrap();
    let limits = Retargeter::from_rig(&config, &dir).unwrap().joint_limits();
    let start = start_posture(&config, &limits);
    let cfg = SimRobotConfig { lag_s: 0.05, noise_rad: 0.0, state_rate_hz: 100.0 };
    let robot = SharedRobot::new(SimRobot::new(cfg, 1, limits, start, clock.now_ns()));
    let tmp = tempfile::tempdir().unwrap();
    let key = key.map(|byte| {
        let (path, key) = common::key_file(tmp.path(), "robot.key", byte);
        (key, path)
    });
    let arms_config = EndpointConfig {
        bind: "127.0.0.1:0".into(),
        command_timeout_s: 0.25,
        state_rate_hz: 100.0,
        key: key.as_ref().map(|k| k.0.clone()),
    };
    let arms = SimRobotEndpoint::spawn(arms_config, robot, clock.clone()).unwrap();
    let port = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let bind = format!("127.0.0.1:{port}");
    let mut cmd = Command::new(python);
    cmd.arg(common::root().join("devices/bridges/wuji_hand_endpoint.py"))
        .args(["--bind", &bind, "--arms", &arms.local_addr.to_string(), "--retry-s", "0.3"])
        .args(["--seconds", &seconds.to_string()]);
    if let Some((_, path)) = &key {
        cmd.arg("--auth-key").arg(path).arg("--arms-auth-key").arg(path);
    }
    let adapter = cmd.stderr(Stdio::piped()).spawn().unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let client = BridgeClientConfig { addr: bind, heartbeat_s: 0.05, watchdog_s: 0.3, key: key.map(|k| k.0) };
    let bridge = BridgeRobot::connect(client, clock.clone()).unwrap();
    Loopback { clock, start, arms, adapter, port, bridge, _dir: tmp }
}

/// Both hands reported to the client as absent, in wujihandpy's words.
fn assert_hands_reported_absent(bridge: &BridgeRobot) {
    let reported = bridge.thread.stats.snapshot().reported;
    for side in ["left", "right"] {
        let r = reported.iter().find(|r| r.side.as_deref() == Some(side) && r.device == "wuji_hand");
        let r = r.unwrap_or_else(|| panic!("the {side} hand is reported: {reported:?}"));
        assert_eq!(r.state, "absent", "{r:?}");
        assert!(r.message.as_deref().unwrap_or("").contains("No device found"), "{r:?}");
    }
}

#[test]
fn over_keyed_links_the_wuji_hand_endpoint_opens_and_seals_everything_and_refuses_the_unsealed() {
    let Some(python) = common::python_peers("the Wuji Hand endpoint against the official wujihandpy") else { return };
    let Loopback { clock, start, arms, adapter, port, mut bridge, _dir } = loopback(python, Some(0x6b), 2.5);
    let mut target = start;
    target[7] += 0.1;
    let t0 = Instant::now();
    let mut seen = None;
    while t0.elapsed() < Duration::from_millis(1300) {
        bridge.send_command(&target, clock.now_ns());
        std::thread::sleep(Duration::from_millis(33));
        seen = bridge.state(clock.now_ns()).or(seen);
    }
    let state = seen.expect("a sealed state through the adapter").value;
    assert!((state.q[7] - target[7]).abs() < 0.02, "the keyed arm endpoint moved: {}", state.q[7]);
    assert_hands_reported_absent(&bridge);
    let stats = bridge.thread.stats.snapshot();
    assert_eq!(stats.rejected_auth, 0, "{stats:?}");
    assert!(arms.status().commands > 20, "{:?}", arms.status());
    std::net::UdpSocket::bind("127.0.0.1:0").unwrap().send_to(&command(3, &target), ("127.0.0.1", port)).unwrap();
    let out = adapter.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success() && !stderr.contains("Traceback"), "{stderr}");
    assert!(
        stderr.contains("command refused from 127.0.0.1") && stderr.contains("unauthenticated datagram"),
        "{stderr}"
    );
}

/// A robot-bridge command datagram, version 1 (devices/PROTOCOLS.md).
fn command(sequence: u32, q: &dexloop::layout::JointVector) -> Vec<u8> {
    let mut b = b"DXRC".to_vec();
    b.extend_from_slice(&[1, 0, 0, 0]);
    b.extend_from_slice(&sequence.to_le_bytes());
    b.extend_from_slice(&0u64.to_le_bytes());
    for v in q.0 {
        b.extend_from_slice(&v.to_le_bytes());
    }
    let crc = crc32fast::hash(&b);
    b.extend_from_slice(&crc.to_le_bytes());
    b
}
