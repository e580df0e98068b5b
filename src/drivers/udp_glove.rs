//! A glove pair streaming [`super::glove_frame`] frames as UDP datagrams (one frame per datagram,
//! both hands on one port). Datagrams may be reordered or repeated: a frame whose sequence number is
//! not newer than the last one published for its hand is dropped and counted; a datagram that is
//! not exactly one valid frame is counted as a CRC error or malformed. A vendor bridge's device
//! reports arrive on the same port, and its calibration flow is requested back through it
//! ([`GloveLink`]).

use super::device_report::is_report;
use super::glove_frame::{FrameError, decode};
use super::glove_link::GloveLink;
use super::glove_sink::{GloveSink, GloveSlot, SlotGloves};
use super::link_auth::{LinkKey, Opener, Sealer, admit};
use super::stats::{SequenceTracker, StatsHandle};
use super::thread::{DriverError, DriverThread};
use crate::clock::Clock;
use crate::layout::Side;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Receive timeout; bounds how long a stop request waits.
const RECV_TIMEOUT: Duration = Duration::from_millis(20);
/// Silence after which the driver reports itself disconnected.
const SILENT_NS: u64 = crate::clock::NS_PER_S;

/// Bind `bind` and start the receiver thread `glove-udp`; with `key`, only authenticated datagrams
/// are read.
pub fn udp_gloves(bind: &str, key: Option<LinkKey>, clock: Arc<dyn Clock>) -> Result<SlotGloves, DriverError> {
    let socket = bind_udp(bind, RECV_TIMEOUT)?;
    let local_addr = socket.local_addr().ok();
    let back =
        socket.try_clone().map_err(|source| DriverError::Socket { what: "sharing", addr: bind.to_string(), source })?;
    let peer = Arc::new(Mutex::new(None));
    let (l, r) = (GloveSlot::default(), GloveSlot::default());
    let (ls, rs, heard) = (l.clone(), r.clone(), peer.clone());
    let opener = key.clone().map(Opener::new);
    let thread = DriverThread::spawn("glove-udp", move |stop, stats| {
        udp_loop(&socket, opener, [&ls, &rs], &heard, clock.as_ref(), &stop, &stats)
    })?;
    let link = GloveLink::new(back, peer, key.map(Sealer::new), thread.stats.clone());
    Ok(SlotGloves { left: l, right: r, drivers: vec![("gloves.udp".into(), thread)], local_addr, link: Some(link) })
}

/// Bind a UDP socket with a receive timeout, naming the address on failure.
pub(crate) fn bind_udp(bind: &str, timeout: Duration) -> Result<UdpSocket, DriverError> {
    let err = |what, source| DriverError::Socket { what, addr: bind.to_string(), source };
    let socket = UdpSocket::bind(bind).map_err(|e| err("binding", e))?;
    socket.set_read_timeout(Some(timeout)).map_err(|e| err("setting a timeout on", e))?;
    Ok(socket)
}

fn udp_loop(
    socket: &UdpSocket,
    mut opener: Option<Opener>,
    slots: [&GloveSlot; 2],
    peer: &Mutex<Option<SocketAddr>>,
    clock: &dyn Clock,
    stop: &AtomicBool,
    stats: &StatsHandle,
) {
    let mut sinks = [Side::Left, Side::Right].map(|hand| GloveSink {
        hand,
        sequence: SequenceTracker::default(),
        accept_restarts: false,
    });
    let mut buf = vec![0u8; 2048];
    while !stop.load(Ordering::Relaxed) {
        match socket.recv_from(&mut buf) {
            Ok((n, from)) => {
                let now_ns = clock.now_ns();
                let Some(bytes) = buf.get(..n) else { continue };
                let Some(bytes) = admit(opener.as_mut(), bytes, from, stats) else { continue };
                *peer.lock().unwrap_or_else(|p| p.into_inner()) = Some(from);
                if is_report(bytes) {
                    stats.receive_report(bytes, from, now_ns);
                    continue;
                }
                match decode(bytes) {
                    Ok(frame) => {
                        let i = usize::from(frame.hand == Side::Right);
                        sinks[i].publish(&frame, slots[i], now_ns, stats);
                    }
                    Err(e) => stats.update(|s| {
                        match e {
                            FrameError::Crc { .. } => s.crc_errors += 1,
                            _ => s.malformed += 1,
                        }
                        s.last_error = Some(format!("datagram from {from}: {e}"));
                    }),
                }
            }
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                let now_ns = clock.now_ns();
                stats.update(|s| {
                    if s.connected && now_ns.saturating_sub(s.last_sample_ns) > SILENT_NS {
                        s.connected = false;
                    }
                });
            }
            Err(e) => {
                stats.error(format!("receiving glove datagrams: {e}"));
                super::thread::sleep_unless_stopped(stop, RECV_TIMEOUT);
            }
        }
    }
}
