//! The robot bridge: the station (client) drives a robot endpoint over UDP. A vendor controller is
//! attached by a small adapter that speaks this protocol; `dexloop sim-robot` is the reference
//! endpoint ([`super::sim_robot_endpoint`]).
//!
//! Command datagram, client to endpoint, version 1 (456 bytes):
//!
//! ```text
//! offset size field
//!      0    4 magic           "DXRC"
//!      4    1 version         1
//!      5    1 flags           bit 0: heartbeat (repeat of the last command); bit 1: no command yet
//!                             (q is zeros and must be ignored)
//!      6    2 reserved        0
//!      8    4 sequence        u32 LE, +1 per datagram
//!     12    8 client_time_ns  u64 LE, station clock at send
//!     20  432 q               54 x f64 LE joint targets (layout order, radians)
//!    452    4 crc32           u32 LE, CRC-32 of bytes 0..452
//! ```
//!
//! State datagram, endpoint to client (the address the newest command came from), version 1:
//!
//! ```text
//!      0    4 magic           "DXRS"
//!      4    1 version         1
//!      5    1 flags           bit 0: e-stop engaged; bit 1: holding (command watchdog tripped)
//!      6    2 fault_len       u16 LE, n (0 = no fault)
//!      8    4 sequence        u32 LE, +1 per datagram
//!     12    4 command_seq     u32 LE, newest command sequence received
//!     16    8 state_time_ns   u64 LE, endpoint clock at measurement
//!     24  432 q               54 x f64 LE measured joint positions
//!    456    n fault           UTF-8 fault text
//!  456+n    4 crc32           u32 LE, CRC-32 of bytes 0..456+n
//! ```
//!
//! The client sends every command the control loop hands it (30 Hz) and a heartbeat whenever
//! nothing was sent for `heartbeat_s`. If no state arrives for `watchdog_s` the client reports the
//! link down (stats, and a fault in the state it returns); the returned state keeps its old capture
//! time, so the control core's staleness check holds the robot. A state is stamped with its arrival
//! time, unless the command it echoes (`command_seq`) was sent more than `watchdog_s` before: then
//! the link is delayed, the state is stamped with that command's send time (so it is stale) and
//! carries a fault. No clock synchronisation between the hosts is needed. The endpoint holds the robot when
//! no command or heartbeat arrived within its own timeout.

use super::link_auth::{LinkKey, Opener, Sealer, admit, seal_if};
use super::stats::StatsHandle;
use super::thread::{DriverError, DriverThread, sleep_unless_stopped};
use crate::clock::{Clock, ns_to_secs, secs_to_ns};
use crate::devices::slot::LatestSlot;
use crate::devices::{Robot, RobotState, Stamped};
use crate::layout::{JOINT_DIM, JointVector};
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

pub(crate) const COMMAND_MAGIC: [u8; 4] = *b"DXRC";
pub(crate) const STATE_MAGIC: [u8; 4] = *b"DXRS";
pub(crate) const VERSION: u8 = 1;
pub(crate) const COMMAND_LEN: usize = 20 + JOINT_DIM * 8 + 4;
pub(crate) const STATE_FIXED_LEN: usize = 24 + JOINT_DIM * 8;
pub(crate) const FLAG_HEARTBEAT: u8 = 1;
pub(crate) const FLAG_NO_COMMAND: u8 = 2;
pub(crate) const FLAG_ESTOP: u8 = 1;
pub(crate) const FLAG_HOLDING: u8 = 2;
const POLL: Duration = Duration::from_millis(2);
/// Send times kept for round-trip measurement (at 30 Hz plus heartbeats, several seconds).
const SENT_RING: usize = 256;

/// A command datagram.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct CommandMsg {
    pub flags: u8,
    pub sequence: u32,
    pub client_time_ns: u64,
    pub q: JointVector,
}

/// A state datagram.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct StateMsg {
    pub estop: bool,
    pub holding: bool,
    pub sequence: u32,
    pub command_seq: u32,
    pub state_time_ns: u64,
    pub q: JointVector,
    pub fault: Option<String>,
}

/// Why a bridge datagram was rejected.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub(crate) enum BridgeMsgError {
    #[error("bridge datagram of {0} bytes has the wrong size")]
    Size(usize),
    #[error("bridge datagram has the wrong magic")]
    Magic,
    #[error("bridge datagram version {0} is not supported (want {VERSION})")]
    Version(u8),
    #[error("bridge datagram CRC mismatch")]
    Crc,
    #[error("bridge datagram has a non-finite joint value")]
    NonFinite,
    #[error("bridge fault text is not UTF-8")]
    Fault,
}

fn push_q(out: &mut Vec<u8>, q: &JointVector) {
    for v in q.as_slice() {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

fn read_q(b: &[u8]) -> Result<JointVector, BridgeMsgError> {
    let mut q = JointVector::zeros();
    for (i, c) in b.chunks_exact(8).take(JOINT_DIM).enumerate() {
        let mut a = [0u8; 8];
        a.copy_from_slice(c);
        q.0[i] = f64::from_le_bytes(a);
    }
    if q.is_finite() { Ok(q) } else { Err(BridgeMsgError::NonFinite) }
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    let mut a = [0u8; 4];
    if let Some(s) = b.get(at..at + 4) {
        a.copy_from_slice(s);
    }
    u32::from_le_bytes(a)
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    if let Some(s) = b.get(at..at + 8) {
        a.copy_from_slice(s);
    }
    u64::from_le_bytes(a)
}

fn check(b: &[u8], magic: [u8; 4], body_len: usize) -> Result<(), BridgeMsgError> {
    if b.len() < 8 || b.len() != body_len + 4 {
        return Err(BridgeMsgError::Size(b.len()));
    }
    if b[..4] != magic {
        return Err(BridgeMsgError::Magic);
    }
    if b[4] != VERSION {
        return Err(BridgeMsgError::Version(b[4]));
    }
    if crc32fast::hash(&b[..body_len]) != u32_at(b, body_len) {
        return Err(BridgeMsgError::Crc);
    }
    Ok(())
}

impl CommandMsg {
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(COMMAND_LEN);
        out.extend_from_slice(&COMMAND_MAGIC);
        out.extend_from_slice(&[VERSION, self.flags, 0, 0]);
        out.extend_from_slice(&self.sequence.to_le_bytes());
        out.extend_from_slice(&self.client_time_ns.to_le_bytes());
        push_q(&mut out, &self.q);
        let crc = crc32fast::hash(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        out
    }

    pub fn decode(b: &[u8]) -> Result<CommandMsg, BridgeMsgError> {
        check(b, COMMAND_MAGIC, COMMAND_LEN - 4)?;
        Ok(CommandMsg {
            flags: b[5],
            sequence: u32_at(b, 8),
            client_time_ns: u64_at(b, 12),
            q: read_q(&b[20..COMMAND_LEN - 4])?,
        })
    }
}

/// The longest fault text a state message carries (bytes); longer text is cut.
pub(crate) const MAX_FAULT_LEN: usize = 1024;

impl StateMsg {
    pub fn encode(&self) -> Vec<u8> {
        let fault = self.fault.as_deref().unwrap_or("");
        // Cut at a character boundary: half a UTF-8 character would make the message undecodable.
        let mut end = fault.len().min(MAX_FAULT_LEN);
        while !fault.is_char_boundary(end) {
            end -= 1;
        }
        let fault = &fault.as_bytes()[..end];
        let mut out = Vec::with_capacity(STATE_FIXED_LEN + fault.len() + 4);
        out.extend_from_slice(&STATE_MAGIC);
        let flags = (if self.estop { FLAG_ESTOP } else { 0 }) | (if self.holding { FLAG_HOLDING } else { 0 });
        out.extend_from_slice(&[VERSION, flags]);
        out.extend_from_slice(&(fault.len() as u16).to_le_bytes());
        out.extend_from_slice(&self.sequence.to_le_bytes());
        out.extend_from_slice(&self.command_seq.to_le_bytes());
        out.extend_from_slice(&self.state_time_ns.to_le_bytes());
        push_q(&mut out, &self.q);
        out.extend_from_slice(fault);
        let crc = crc32fast::hash(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        out
    }

    pub fn decode(b: &[u8]) -> Result<StateMsg, BridgeMsgError> {
        let n = if b.len() >= 8 { usize::from(u16::from_le_bytes([b[6], b[7]])) } else { 0 };
        check(b, STATE_MAGIC, STATE_FIXED_LEN + n)?;
        let fault = std::str::from_utf8(&b[STATE_FIXED_LEN..STATE_FIXED_LEN + n]).map_err(|_| BridgeMsgError::Fault)?;
        Ok(StateMsg {
            estop: b[5] & FLAG_ESTOP != 0,
            holding: b[5] & FLAG_HOLDING != 0,
            sequence: u32_at(b, 8),
            command_seq: u32_at(b, 12),
            state_time_ns: u64_at(b, 16),
            q: read_q(&b[24..STATE_FIXED_LEN])?,
            fault: (n > 0).then(|| fault.to_string()),
        })
    }
}

/// Client settings (from `[robot] kind = "bridge"`).
#[derive(Clone, Debug)]
pub struct BridgeClientConfig {
    pub addr: String,
    pub heartbeat_s: f64,
    pub watchdog_s: f64,
    /// Seal commands and accept only authenticated states (devices/PROTOCOLS.md).
    pub key: Option<LinkKey>,
}

/// The station side of the bridge: a [`Robot`] whose I/O runs on the `robot-bridge` thread.
pub struct BridgeRobot {
    commands: LatestSlot<JointVector>,
    state: LatestSlot<Stamped<RobotState>>,
    watchdog_ns: u64,
    pub thread: DriverThread,
}

impl BridgeRobot {
    pub fn connect(config: BridgeClientConfig, clock: Arc<dyn Clock>) -> Result<BridgeRobot, DriverError> {
        let err = |what, source| DriverError::Socket { what, addr: config.addr.clone(), source };
        // A loopback endpoint gets a loopback socket: nothing off this machine can reach it.
        let local = match config.addr.to_socket_addrs().map(|mut a| a.next()) {
            Ok(Some(a)) if a.ip().is_loopback() => SocketAddr::new(a.ip(), 0),
            Ok(Some(a)) if a.is_ipv6() => SocketAddr::from((std::net::Ipv6Addr::UNSPECIFIED, 0)),
            _ => SocketAddr::from((std::net::Ipv4Addr::UNSPECIFIED, 0)),
        };
        let socket = UdpSocket::bind(local).map_err(|e| err("binding a socket for", e))?;
        socket.connect(&config.addr).map_err(|e| err("connecting to", e))?;
        socket.set_read_timeout(Some(POLL)).map_err(|e| err("setting a timeout on", e))?;
        let commands = LatestSlot::default();
        let state = LatestSlot::default();
        let (c, s) = (commands.clone(), state.clone());
        let watchdog_ns = secs_to_ns(config.watchdog_s);
        let thread = DriverThread::spawn("robot-bridge", move |stop, stats| {
            client_loop(&socket, &config, &c, &s, clock.as_ref(), &stop, &stats)
        })?;
        Ok(BridgeRobot { commands, state, watchdog_ns, thread })
    }
}

impl Robot for BridgeRobot {
    fn state(&mut self, now_ns: u64) -> Option<Stamped<RobotState>> {
        let mut s = self.state.get()?;
        let age_ns = s.age_ns(now_ns);
        if age_ns > self.watchdog_ns {
            s.value.fault = Some(format!("robot bridge: no state for {:.0} ms", ns_to_secs(age_ns) * 1e3));
        }
        Some(s)
    }

    fn send_command(&mut self, q: &JointVector, _now_ns: u64) {
        self.commands.put(*q);
    }
}

fn client_loop(
    socket: &UdpSocket,
    config: &BridgeClientConfig,
    commands: &LatestSlot<JointVector>,
    state: &LatestSlot<Stamped<RobotState>>,
    clock: &dyn Clock,
    stop: &AtomicBool,
    stats: &StatsHandle,
) {
    let heartbeat_ns = secs_to_ns(config.heartbeat_s);
    let watchdog_ns = secs_to_ns(config.watchdog_s);
    let mut sequence = 0u32;
    let mut sent_count = 0u64;
    let mut last_send_ns = 0u64;
    let mut last_state_ns = clock.now_ns();
    let mut link_up = false;
    let mut last_state_seq = None::<u32>;
    let mut restart = super::stats::BehindRun::default();
    // Send times of recent datagrams by sequence, to measure the round trip a state echoes.
    let mut sent_ns = vec![0u64; SENT_RING];
    let mut delayed = false;
    let mut sealer = config.key.clone().map(Sealer::new);
    let mut opener = config.key.clone().map(Opener::new);
    let mut buf = vec![0u8; 4096];
    while !stop.load(Ordering::Relaxed) {
        let now_ns = clock.now_ns();
        let (count, q) = commands.get_with_count();
        let fresh = count != sent_count;
        if fresh || now_ns.saturating_sub(last_send_ns) >= heartbeat_ns {
            let flags = match (fresh, q.is_some()) {
                (_, false) => FLAG_HEARTBEAT | FLAG_NO_COMMAND,
                (true, true) => 0,
                (false, true) => FLAG_HEARTBEAT,
            };
            let msg = CommandMsg { flags, sequence, client_time_ns: now_ns, q: q.unwrap_or_else(JointVector::zeros) };
            if let Some(slot) = sent_ns.get_mut(sequence as usize % SENT_RING) {
                *slot = now_ns;
            }
            sequence = sequence.wrapping_add(1);
            sent_count = count;
            last_send_ns = now_ns;
            let bytes = seal_if(sealer.as_mut(), msg.encode());
            if let Err(e) = socket.send(&bytes) {
                stats.error(format!("sending to {}: {e}", config.addr));
            }
        }
        match socket.recv(&mut buf) {
            Ok(n) => {
                let authentic = buf.get(..n).and_then(|b| admit(opener.as_mut(), b, &config.addr, stats));
                if let Some(report) = authentic.filter(|b| super::device_report::is_report(b)) {
                    stats.receive_report(report, &config.addr, clock.now_ns());
                    continue;
                }
                match authentic.map(StateMsg::decode) {
                    Some(Ok(m)) => {
                        let rx_ns = clock.now_ns();
                        let behind = last_state_seq
                            .is_some_and(|l| m.sequence.wrapping_sub(l) > u32::MAX / 2 || m.sequence == l);
                        // A restarted endpoint counts from 0 again: followed after a short run,
                        // not locked out until it passes its old numbers.
                        let restarted = behind && restart.behind(u64::from(m.sequence), |prev, s| s == prev + 1);
                        if restarted {
                            stats.update(|s| {
                                s.restarts += 1;
                                s.last_error =
                                    Some(format!("endpoint sequence started over at {}: following it", m.sequence));
                            });
                        } else if !behind {
                            restart.clear();
                        }
                        if behind && !restarted {
                            stats.update(|s| s.stale_dropped += 1);
                        } else {
                            last_state_seq = Some(m.sequence);
                            last_state_ns = rx_ns;
                            // The round trip of the newest command the endpoint had seen. Within
                            // SENT_RING datagrams of ours, the echo is recent enough to look up.
                            let echoed_ns = (sequence.wrapping_sub(m.command_seq) < SENT_RING as u32)
                                .then(|| sent_ns.get(m.command_seq as usize % SENT_RING).copied())
                                .flatten();
                            let round_trip_ns = echoed_ns.map(|t| rx_ns.saturating_sub(t)).unwrap_or(0);
                            let mut fault = match (m.fault, m.holding) {
                                (Some(f), _) => Some(f),
                                (None, true) => Some("endpoint holding: its command watchdog tripped".to_string()),
                                (None, false) => None,
                            };
                            // A state that answers a command older than the watchdog is as old as that
                            // command: stamp it so, and the control core sees it stale.
                            let mut capture_ns = rx_ns;
                            if round_trip_ns > watchdog_ns {
                                capture_ns = echoed_ns.unwrap_or(rx_ns);
                                let msg = format!(
                                    "robot bridge: link delayed, round trip {:.0} ms",
                                    ns_to_secs(round_trip_ns) * 1e3
                                );
                                if !delayed {
                                    delayed = true;
                                    stats.update(|s| {
                                        s.watchdog_trips += 1;
                                        s.last_error = Some(msg.clone());
                                    });
                                }
                                fault.get_or_insert(msg);
                            } else {
                                delayed = false;
                            }
                            state.put(Stamped::new(capture_ns, RobotState { q: m.q, estop: m.estop, fault }));
                            stats.sample(rx_ns);
                            if !link_up {
                                link_up = true;
                            }
                        }
                    }
                    Some(Err(e)) => stats.update(|s| {
                        s.malformed += 1;
                        s.last_error = Some(format!("state from {}: {e}", config.addr));
                    }),
                    None => {}
                }
            }
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
            Err(e) => {
                // On loopback an absent endpoint shows up as "connection refused"; keep trying.
                stats.error(format!("receiving from {}: {e}", config.addr));
                sleep_unless_stopped(stop, POLL);
            }
        }
        let silent_ns = clock.now_ns().saturating_sub(last_state_ns);
        if silent_ns > watchdog_ns {
            if link_up {
                link_up = false;
                stats.update(|s| {
                    s.watchdog_trips += 1;
                    s.last_error = Some(format!(
                        "robot bridge watchdog: no state from {} for {:.3} s",
                        config.addr,
                        ns_to_secs(silent_ns)
                    ));
                });
            }
            stats.update(|s| s.connected = false);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_long_fault_text_is_cut_at_a_character_boundary_and_still_decodes() {
        // 1023 ASCII bytes then a two-byte character: a byte cut at 1024 would split it.
        let text = format!("{}é and more", "x".repeat(MAX_FAULT_LEN - 1));
        let msg = StateMsg {
            estop: false,
            holding: true,
            sequence: 7,
            command_seq: 3,
            state_time_ns: 42,
            q: JointVector::zeros(),
            fault: Some(text),
        };
        let back = StateMsg::decode(&msg.encode()).unwrap();
        assert_eq!(back.fault.as_deref(), Some("x".repeat(MAX_FAULT_LEN - 1).as_str()));
        assert_eq!((back.sequence, back.holding), (7, true));
    }
}
