//! The reference robot-bridge endpoint: [`crate::sim::robot::SimRobot`] behind the protocol of
//! [`super::robot_bridge`]. `dexloop sim-robot` runs it; tests start it on a loopback port.
//!
//! It applies each command, reports state at the robot's state rate to the address the newest
//! command came from, and holds the robot (commands it to stay where it is) when no command or
//! heartbeat arrived for `command_timeout_s`. Faults can be injected to test the client: drop all
//! traffic (a dead link) or delay every state datagram.

use super::link_auth::{LinkKey, Opener, Sealer, admit, seal_if};
use super::robot_bridge::{CommandMsg, FLAG_NO_COMMAND, StateMsg};
use super::stats::StatsHandle;
use super::thread::{DriverError, DriverThread};
use super::udp_glove::bind_udp;
use crate::clock::{Clock, secs_to_ns};
use crate::devices::Robot;
use crate::sim::robot::SharedRobot;
use std::collections::VecDeque;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Endpoint settings.
#[derive(Clone, Debug)]
pub struct EndpointConfig {
    pub bind: String,
    /// Hold the robot when no command arrived for this long (s).
    pub command_timeout_s: f64,
    /// State datagrams per second.
    pub state_rate_hz: f64,
    /// Accept only authenticated commands and seal every state (devices/PROTOCOLS.md).
    pub key: Option<LinkKey>,
}

impl Default for EndpointConfig {
    fn default() -> Self {
        EndpointConfig { bind: "127.0.0.1:9870".into(), command_timeout_s: 0.25, state_rate_hz: 100.0, key: None }
    }
}

/// Faults a test can inject into the link.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LinkFaults {
    /// Ignore every command and send no state (the link is cut).
    pub mute: bool,
    /// Send every state datagram this late.
    pub state_delay_s: f64,
}

/// What the endpoint is doing, for tests and the CLI.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EndpointStatus {
    pub commands: u64,
    pub holding: bool,
    /// Times the command watchdog tripped.
    pub holds: u64,
}

/// A running endpoint; dropping it stops the thread (the link goes silent).
pub struct SimRobotEndpoint {
    pub local_addr: SocketAddr,
    pub robot: SharedRobot,
    pub faults: Arc<Mutex<LinkFaults>>,
    pub status: Arc<Mutex<EndpointStatus>>,
    pub thread: DriverThread,
}

impl SimRobotEndpoint {
    pub fn spawn(config: EndpointConfig, robot: SharedRobot, clock: Arc<dyn Clock>) -> Result<Self, DriverError> {
        let socket = bind_udp(&config.bind, Duration::from_millis(1))?;
        let local_addr = socket.local_addr().map_err(|source| DriverError::Socket {
            what: "reading the address of",
            addr: config.bind.clone(),
            source,
        })?;
        let faults = Arc::new(Mutex::new(LinkFaults::default()));
        let status = Arc::new(Mutex::new(EndpointStatus::default()));
        let (r, f, s) = (robot.clone(), faults.clone(), status.clone());
        let thread = DriverThread::spawn("sim-robot-endpoint", move |stop, stats| {
            endpoint_loop(&socket, &config, &r, &f, &s, clock.as_ref(), &stop, &stats)
        })?;
        Ok(SimRobotEndpoint { local_addr, robot, faults, status, thread })
    }

    pub fn set_faults(&self, faults: LinkFaults) {
        *self.faults.lock().unwrap_or_else(|p| p.into_inner()) = faults;
    }

    pub fn status(&self) -> EndpointStatus {
        self.status.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }
}

#[allow(clippy::too_many_arguments)]
fn endpoint_loop(
    socket: &UdpSocket,
    config: &EndpointConfig,
    robot: &SharedRobot,
    faults: &Mutex<LinkFaults>,
    status: &Mutex<EndpointStatus>,
    clock: &dyn Clock,
    stop: &AtomicBool,
    stats: &StatsHandle,
) {
    let timeout_ns = secs_to_ns(config.command_timeout_s);
    let period_ns = secs_to_ns(1.0 / config.state_rate_hz.max(1.0));
    let mut peer: Option<SocketAddr> = None;
    let mut last_cmd_ns: Option<u64> = None;
    let mut command_seq = 0u32;
    let mut sequence = 0u32;
    let mut next_state_ns = clock.now_ns();
    let mut holding = false;
    let mut last_command: Option<crate::layout::JointVector> = None;
    let mut outbox: VecDeque<(u64, SocketAddr, Vec<u8>)> = VecDeque::new();
    let mut sealer = config.key.clone().map(Sealer::new);
    let mut opener = config.key.clone().map(Opener::new);
    let mut buf = vec![0u8; 2048];
    while !stop.load(Ordering::Relaxed) {
        let f = faults.lock().unwrap_or_else(|p| p.into_inner()).clone();
        match socket.recv_from(&mut buf) {
            Ok((n, from)) if !f.mute => {
                match buf.get(..n).and_then(|b| admit(opener.as_mut(), b, from, stats)).map(CommandMsg::decode) {
                    Some(Ok(cmd)) => {
                        let now_ns = clock.now_ns();
                        peer = Some(from);
                        last_cmd_ns = Some(now_ns);
                        command_seq = cmd.sequence;
                        if cmd.flags & FLAG_NO_COMMAND == 0 {
                            robot.with(|r| r.send_command(&cmd.q, now_ns));
                            last_command = Some(cmd.q);
                            if holding {
                                holding = false;
                            }
                        }
                        stats.sample(now_ns);
                        let mut s = status.lock().unwrap_or_else(|p| p.into_inner());
                        s.commands += 1;
                        s.holding = holding;
                    }
                    Some(Err(e)) => stats.update(|s| {
                        s.malformed += 1;
                        s.last_error = Some(format!("command from {from}: {e}"));
                    }),
                    None => {}
                }
            }
            Ok(_) => {}
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
            Err(e) => stats.error(format!("receiving commands: {e}")),
        }
        let now_ns = clock.now_ns();
        // The command watchdog: a silent link holds the robot where it is.
        if let Some(t) = last_cmd_ns
            && !holding
            && now_ns.saturating_sub(t) > timeout_ns
        {
            holding = true;
            robot.with(|r| {
                // Integrate up to now under the old command, then command the pose reached.
                if let Some(old) = &last_command {
                    r.send_command(old, now_ns);
                }
                let here = *r.true_q();
                r.send_command(&here, now_ns);
            });
            stats.update(|s| {
                s.watchdog_trips += 1;
                s.last_error = Some(format!("no command for {:.3} s: holding", config.command_timeout_s));
            });
            let mut s = status.lock().unwrap_or_else(|p| p.into_inner());
            s.holding = true;
            s.holds += 1;
        }
        if now_ns >= next_state_ns {
            // An absolute schedule keeps the rate; after a long stall, restart it from now.
            next_state_ns =
                if now_ns - next_state_ns > period_ns { now_ns + period_ns } else { next_state_ns + period_ns };
            if let (Some(to), false) = (peer, f.mute)
                && let Some(st) = robot.with(|r| r.state(now_ns))
            {
                let msg = StateMsg {
                    estop: st.value.estop,
                    holding,
                    sequence,
                    command_seq,
                    state_time_ns: st.capture_ns,
                    q: st.value.q,
                    fault: st.value.fault,
                };
                sequence = sequence.wrapping_add(1);
                let bytes = seal_if(sealer.as_mut(), msg.encode());
                outbox.push_back((now_ns + secs_to_ns(f.state_delay_s), to, bytes));
            }
        }
        while outbox.front().is_some_and(|(due, _, _)| *due <= now_ns) {
            if let Some((_, to, bytes)) = outbox.pop_front()
                && let Err(e) = socket.send_to(&bytes, to)
            {
                stats.error(format!("sending state to {to}: {e}"));
            }
        }
    }
}
