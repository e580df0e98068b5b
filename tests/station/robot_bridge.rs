//! The robot bridge over loopback: the station's client and the sim endpoint, with the control core
//! driven on the real clock. Link killed, link delayed, state stale: each ends in a hold within the
//! configured timeout; and the endpoint holds the robot when commands stop.

use dexloop::clock::{Clock, RealClock, ns_to_secs, secs_to_ns};
use dexloop::config::{RigConfig, RobotConfig, SessionConfig, SimRobotConfig};
use dexloop::control::{ControlCore, ControlInputs, ControlRequest, Mode};
use dexloop::devices::Robot;
use dexloop::drivers::link_auth::LinkKey;
use dexloop::drivers::robot_bridge::{BridgeClientConfig, BridgeRobot};
use dexloop::drivers::sim_robot_endpoint::{EndpointConfig, LinkFaults, SimRobotEndpoint};
use dexloop::layout::{JointVector, Side};
use dexloop::retarget::Retargeter;
use dexloop::session::rig::{DeviceSet, build_devices, start_posture};
use dexloop::sim::robot::{SharedRobot, SimRobot};
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

const WATCHDOG_S: f64 = 0.2;
const COMMAND_TIMEOUT_S: f64 = 0.25;

struct Rig {
    config: RigConfig,
    retarget: Retargeter,
    clock: Arc<dyn Clock>,
}

fn rig() -> Rig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("devices/sim.toml");
    let (config, dir) = RigConfig::load(&path).unwrap();
    let retarget = Retargeter::from_rig(&config, &dir).unwrap();
    Rig { config, retarget, clock: Arc::new(RealClock::default()) }
}

fn endpoint(r: &Rig, lag_s: f64) -> SimRobotEndpoint {
    keyed_endpoint(r, lag_s, None)
}

fn keyed_endpoint(r: &Rig, lag_s: f64, key: Option<LinkKey>) -> SimRobotEndpoint {
    let limits = r.retarget.joint_limits();
    let start = start_posture(&r.config, &limits);
    let cfg = SimRobotConfig { lag_s, noise_rad: 0.0, state_rate_hz: 100.0 };
    let robot = SharedRobot::new(SimRobot::new(cfg, 1, limits, start, r.clock.now_ns()));
    let config =
        EndpointConfig { bind: "127.0.0.1:0".into(), command_timeout_s: COMMAND_TIMEOUT_S, state_rate_hz: 100.0, key };
    SimRobotEndpoint::spawn(config, robot, r.clock.clone()).unwrap()
}

fn client_config(addr: &str, key: Option<LinkKey>) -> BridgeClientConfig {
    BridgeClientConfig { addr: addr.to_string(), heartbeat_s: 0.05, watchdog_s: WATCHDOG_S, key }
}

/// Sim operator devices with the robot behind the bridge, built the way a station builds them.
fn devices(r: &Rig, addr: std::net::SocketAddr) -> DeviceSet {
    let mut config = r.config.clone();
    config.robot =
        RobotConfig::Bridge { addr: addr.to_string(), heartbeat_s: 0.05, watchdog_s: WATCHDOG_S, auth_key: None };
    build_devices(&config, &r.retarget.joint_limits(), 1, r.clock.clone()).unwrap()
}

struct Loop {
    core: ControlCore,
    devices: DeviceSet,
    clock: Arc<dyn Clock>,
    next_ns: u64,
    period_ns: u64,
}

impl Loop {
    fn new(r: &Rig, devices: DeviceSet) -> Loop {
        let session = SessionConfig::default();
        let period_ns = session.control.period_ns();
        let core = ControlCore::new(session, r.retarget.clone());
        Loop { core, devices, clock: r.clock.clone(), next_ns: r.clock.now_ns(), period_ns }
    }

    fn tick(&mut self, requests: Vec<ControlRequest>) {
        self.clock.sleep_until_ns(self.next_ns);
        self.next_ns += self.period_ns;
        let now = self.clock.now_ns();
        let mut inputs = ControlInputs { robot: self.devices.robot.state(now), requests, ..Default::default() };
        for side in Side::BOTH {
            inputs.trackers[side.index()] = self.devices.trackers.latest(side, now);
            inputs.gloves[side.index()] = self.devices.gloves.latest(side, now);
        }
        let out = self.core.step(&inputs, now);
        if let Some(cmd) = out.command {
            self.devices.robot.send_command(&cmd, now);
        }
    }

    /// Run ticks until `done` or `limit_s`; returns the seconds it took.
    fn until(&mut self, limit_s: f64, mut done: impl FnMut(&mut Loop) -> bool) -> Option<f64> {
        let t0 = self.clock.now_ns();
        while ns_to_secs(self.clock.now_ns() - t0) < limit_s {
            self.tick(Vec::new());
            if done(self) {
                return Some(ns_to_secs(self.clock.now_ns() - t0));
            }
        }
        None
    }

    fn engage_teleop(&mut self) {
        for _ in 0..10 {
            self.tick(Vec::new());
        }
        self.tick(vec![ControlRequest::EngageTeleop]);
        let t = self.until(2.0, |l| l.core.mode() == Mode::Teleop);
        assert!(t.is_some(), "teleop did not engage over the bridge");
        for _ in 0..15 {
            self.tick(Vec::new());
        }
        assert_eq!(self.core.mode(), Mode::Teleop);
    }
}

/// Budget from a link fault to the hold: the client watchdog plus two control ticks and scheduling slack.
fn budget_s() -> f64 {
    WATCHDOG_S + 2.0 / 30.0 + 0.1
}

#[test]
fn link_killed_holds_within_the_watchdog() {
    let r = rig();
    let ep = endpoint(&r, 0.05);
    let mut l = Loop::new(&r, devices(&r, ep.local_addr));
    l.engage_teleop();
    assert!(ep.status().commands > 10);
    drop(ep); // the endpoint process dies: no more state
    let t_hold = l.until(2.0, |l| l.core.mode() == Mode::Hold).expect("core never held");
    assert!(t_hold <= budget_s(), "held after {t_hold:.3} s");
    let now = l.clock.now_ns();
    let state = l.devices.robot.state(now).unwrap();
    assert!(state.value.fault.as_deref().is_some_and(|f| f.contains("no state")), "{:?}", state.value.fault);
    // The client's watchdog and the core's staleness check share the 0.2 s budget; give the
    // driver thread a few polls to publish its verdict.
    let stats = l.devices.status[0].stats.clone();
    let t0 = std::time::Instant::now();
    while stats.snapshot().watchdog_trips == 0 && t0.elapsed() < Duration::from_millis(100) {
        std::thread::sleep(Duration::from_millis(2));
    }
    let s = stats.snapshot();
    assert!(!s.connected && s.watchdog_trips == 1, "{s:?}");
    eprintln!("link killed: hold after {t_hold:.3} s (budget {:.3} s)", budget_s());
}

#[test]
fn link_delayed_goes_stale_and_holds_then_recovers() {
    let r = rig();
    let ep = endpoint(&r, 0.05);
    let mut l = Loop::new(&r, devices(&r, ep.local_addr));
    l.engage_teleop();
    ep.set_faults(LinkFaults { mute: false, state_delay_s: 0.5 });
    let t_hold = l.until(2.0, |l| l.core.mode() == Mode::Hold).expect("core never held");
    assert!(t_hold <= budget_s(), "held after {t_hold:.3} s");
    // Delayed states keep arriving but are reported stale with a fault.
    l.until(0.8, |_| false);
    let now = l.clock.now_ns();
    let st = l.devices.robot.state(now).unwrap();
    assert!(st.age_ns(now) > secs_to_ns(WATCHDOG_S), "delayed state looks fresh: {} ms", st.age_ns(now) / 1_000_000);
    assert!(st.value.fault.as_deref().is_some_and(|f| f.contains("delayed") || f.contains("no state")));
    assert_eq!(l.core.mode(), Mode::Hold);
    // The link recovers: fresh states again.
    ep.set_faults(LinkFaults::default());
    let t_fresh = l
        .until(2.0, |l| {
            let now = l.clock.now_ns();
            l.devices.robot.state(now).is_some_and(|s| s.age_ns(now) < secs_to_ns(0.05) && s.value.fault.is_none())
        })
        .expect("state never fresh again");
    eprintln!("link delayed: hold after {t_hold:.3} s, fresh again {t_fresh:.3} s after the delay ended");
}

#[test]
fn endpoint_watchdog_holds_the_robot_when_commands_stop() {
    let r = rig();
    // A slow servo, so a robot that keeps following its last target is still moving when we look.
    let ep = endpoint(&r, 3.0);
    let start = ep.robot.with(|rb| *rb.true_q());
    let mut target = start;
    target.0[1] -= 0.6;
    let mut client = BridgeRobot::connect(client_config(&ep.local_addr.to_string(), None), r.clock.clone()).unwrap();
    for _ in 0..6 {
        client.send_command(&target, r.clock.now_ns());
        std::thread::sleep(Duration::from_millis(33));
    }
    assert!(!ep.status().holding);
    // The station's link dies (client gone: no commands, no heartbeats).
    drop(client);
    let t0 = std::time::Instant::now();
    while !ep.status().holding {
        assert!(t0.elapsed() < Duration::from_secs(2), "endpoint never held");
        std::thread::sleep(Duration::from_millis(2));
    }
    let t_hold = t0.elapsed().as_secs_f64();
    assert!(t_hold <= COMMAND_TIMEOUT_S + 0.1, "endpoint held after {t_hold:.3} s");
    let q_a: JointVector = ep.robot.with(|rb| *rb.true_q());
    std::thread::sleep(Duration::from_millis(500));
    let now = r.clock.now_ns();
    ep.robot.with(|rb| rb.state(now));
    let q_b: JointVector = ep.robot.with(|rb| *rb.true_q());
    let moved_before = start.max_abs_diff(&q_a);
    let moved_after = q_a.max_abs_diff(&q_b);
    assert!(moved_before > 0.01, "the robot never moved: {moved_before}");
    // Following the old target for 0.5 s with a 3 s lag would move it about 0.08 rad more.
    assert!(moved_after < 1e-6, "the robot kept moving after the hold: {moved_after}");
    assert_eq!(ep.status().holds, 1);
    eprintln!("endpoint watchdog: hold after {t_hold:.3} s; drift in the next 0.5 s {moved_after:.2e} rad");
}

#[test]
fn the_sim_robot_command_serves_the_bridge() {
    let port = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_dexloop"))
        .args(["sim-robot", "--bind", &format!("127.0.0.1:{port}"), "--seconds", "5"])
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let r = rig();
    let mut client = BridgeRobot::connect(client_config(&format!("127.0.0.1:{port}"), None), r.clock.clone()).unwrap();
    let t0 = std::time::Instant::now();
    let state = loop {
        let now = r.clock.now_ns();
        if let Some(s) = client.state(now).filter(|s| s.age_ns(now) < secs_to_ns(0.05)) {
            break s;
        }
        assert!(t0.elapsed() < Duration::from_secs(4), "no state from dexloop sim-robot");
        std::thread::sleep(Duration::from_millis(10));
    };
    let start = start_posture(&r.config, &r.retarget.joint_limits());
    assert!(state.value.q.max_abs_diff(&start) < 0.01, "starts at the rig's rest posture");
    assert!(!state.value.estop);
    child.kill().ok();
    child.wait().unwrap();
}

/// A fresh state from `client` within `limit`, if any.
fn fresh_state(client: &mut BridgeRobot, clock: &dyn Clock, limit: Duration) -> Option<JointVector> {
    let t0 = std::time::Instant::now();
    while t0.elapsed() < limit {
        let now = clock.now_ns();
        if let Some(s) = client.state(now).filter(|s| s.age_ns(now) < secs_to_ns(0.05)) {
            return Some(s.value.q);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    None
}

#[test]
fn a_keyed_bridge_obeys_only_its_station() {
    let r = rig();
    let link = LinkKey::from_bytes(&[0x5a; 32]).unwrap();
    let ep = keyed_endpoint(&r, 0.05, Some(link.clone()));
    let addr = ep.local_addr.to_string();
    let start = ep.robot.with(|rb| *rb.true_q());
    let mut away = start;
    away.0[1] -= 0.5;
    // Strangers without the key, and with a wrong one, command the robot away: nothing moves, and
    // they hear no state.
    for key in [None, Some(LinkKey::from_bytes(&[0xa5; 32]).unwrap())] {
        let mut stranger = BridgeRobot::connect(client_config(&addr, key), r.clock.clone()).unwrap();
        for _ in 0..10 {
            stranger.send_command(&away, r.clock.now_ns());
            std::thread::sleep(Duration::from_millis(10));
        }
        assert!(fresh_state(&mut stranger, r.clock.as_ref(), Duration::from_millis(200)).is_none());
    }
    let now = r.clock.now_ns();
    ep.robot.with(|rb| rb.state(now));
    assert!(ep.robot.with(|rb| rb.true_q().max_abs_diff(&start)) < 1e-9, "a stranger moved the robot");
    assert_eq!(ep.status().commands, 0);
    let s = ep.thread.stats.snapshot();
    assert!(s.rejected_auth >= 10, "{s:?}");
    assert!(s.last_error.as_deref().is_some_and(|e| e.contains("forged")), "{s:?}");
    // The station with the key drives it, and reads its sealed state.
    let mut station = BridgeRobot::connect(client_config(&addr, Some(link)), r.clock.clone()).unwrap();
    station.send_command(&start, r.clock.now_ns());
    let q = fresh_state(&mut station, r.clock.as_ref(), Duration::from_secs(2)).expect("no state on the keyed link");
    assert!(q.max_abs_diff(&start) < 0.01);
    assert!(ep.status().commands >= 1);
    assert_eq!(station.thread.stats.snapshot().rejected_auth, 0);
}

#[test]
fn a_restarted_endpoint_is_followed_not_locked_out() {
    let r = rig();
    let first = endpoint(&r, 0.05);
    let addr = first.local_addr;
    let mut client = BridgeRobot::connect(client_config(&addr.to_string(), None), r.clock.clone()).unwrap();
    let start = first.robot.with(|rb| *rb.true_q());
    // Long enough for the endpoint's state sequence to run well past what a new one starts at.
    for _ in 0..100 {
        client.send_command(&start, r.clock.now_ns());
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(fresh_state(&mut client, r.clock.as_ref(), Duration::from_secs(1)).is_some());
    drop(first);
    std::thread::sleep(Duration::from_millis(150));
    assert!(
        fresh_state(&mut client, r.clock.as_ref(), Duration::from_millis(10)).is_none(),
        "the old state went stale"
    );
    // The endpoint process restarts on the same port; its sequence numbers start at 0 again.
    let limits = r.retarget.joint_limits();
    let cfg = SimRobotConfig { lag_s: 0.05, noise_rad: 0.0, state_rate_hz: 100.0 };
    let robot = SharedRobot::new(SimRobot::new(cfg, 1, limits, start, r.clock.now_ns()));
    let config = EndpointConfig {
        bind: addr.to_string(),
        command_timeout_s: COMMAND_TIMEOUT_S,
        state_rate_hz: 100.0,
        key: None,
    };
    let _second = SimRobotEndpoint::spawn(config, robot, r.clock.clone()).unwrap();
    let t0 = std::time::Instant::now();
    let back = loop {
        client.send_command(&start, r.clock.now_ns());
        if fresh_state(&mut client, r.clock.as_ref(), Duration::from_millis(20)).is_some() {
            break t0.elapsed();
        }
        assert!(t0.elapsed() < Duration::from_secs(3), "the restarted endpoint was locked out");
    };
    let s = client.thread.stats.snapshot();
    assert_eq!(s.restarts, 1, "{s:?}");
    // Locked out, it would wait until the new numbers passed the old ones: about 2 s.
    assert!(back < Duration::from_millis(1000), "followed only after {back:?}");
    eprintln!("restarted endpoint followed after {:.0} ms", back.as_secs_f64() * 1e3);
}
