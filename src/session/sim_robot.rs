//! `dexloop sim-robot`: the simulated robot of a rig served on the robot-bridge protocol, so a rig
//! with `robot.kind = "bridge"` can be driven end to end without hardware.

use super::station::LoadedRig;
use crate::clock::{Clock, RealClock, secs_to_ns};
use crate::config::{RobotConfig, SimRobotConfig};
use crate::drivers::link_auth::LinkKey;
use crate::drivers::sim_robot_endpoint::{EndpointConfig, SimRobotEndpoint};
use crate::sim::robot::{SharedRobot, SimRobot};
use anyhow::Context;
use std::sync::Arc;

/// Serve until `seconds` have passed (forever with `None`). `on_event` hears the bound address and
/// each change between holding (no commands) and following.
pub(crate) fn serve_sim_robot(
    rig: &LoadedRig,
    bind: &str,
    command_timeout_s: f64,
    seconds: Option<f64>,
    mut on_event: impl FnMut(&str),
) -> anyhow::Result<()> {
    let retarget = crate::retarget::Retargeter::from_rig(&rig.config, &rig.dir)
        .with_context(|| format!("loading kinematics of rig {}", rig.path.display()))?;
    let limits = retarget.joint_limits();
    let clock: Arc<dyn Clock> = Arc::new(RealClock::default());
    let start = super::rig::start_posture(&rig.config, &limits);
    // A rig whose robot is behind the bridge is served by the lag model.
    let robot = match super::rig::sim_robot(&rig.config, 0x5EED, &limits, start, clock.now_ns())? {
        Some(robot) => robot,
        None => {
            let servo = SimRobotConfig { lag_s: 0.05, noise_rad: 0.0005, state_rate_hz: 100.0 };
            SimRobot::new(servo, 0x5EED, limits, start, clock.now_ns())
        }
    };
    let rate = robot.state_rate_hz();
    let robot = SharedRobot::new(robot);
    // The rig's own bridge key keys this end too; off loopback, a key is required.
    let key = match &rig.config.robot {
        RobotConfig::Bridge { auth_key: Some(path), .. } => {
            Some(LinkKey::load(path).context("loading the robot bridge key (robot.auth_key)")?)
        }
        _ => None,
    };
    anyhow::ensure!(
        key.is_some() || crate::config::loopback(bind),
        "--bind {bind} is off this machine: give the rig a robot.auth_key (devices/PROTOCOLS.md) or bind 127.0.0.1"
    );
    let config = EndpointConfig { bind: bind.to_string(), command_timeout_s, state_rate_hz: rate, key };
    let endpoint = SimRobotEndpoint::spawn(config, robot, clock.clone())?;
    on_event(&format!("serving the robot bridge on udp://{}", endpoint.local_addr));
    let deadline = seconds.map(|s| clock.now_ns() + secs_to_ns(s));
    let mut last = endpoint.status();
    loop {
        std::thread::sleep(std::time::Duration::from_millis(100));
        let s = endpoint.status();
        if s.holding != last.holding {
            on_event(if s.holding { "no commands: holding" } else { "commands resumed" });
        }
        last = s;
        if deadline.is_some_and(|d| clock.now_ns() >= d) {
            return Ok(());
        }
    }
}
