//! Wrist trackers from a tracking bridge (SteamVR/OpenVR, libsurvive) as UDP datagrams, version 1:
//!
//! ```text
//! offset size field
//!      0    4 magic           "DXTK"
//!      4    1 version         1
//!      5    1 flags           bit 0: pose valid (tracked); other bits 0
//!      6    1 serial_len      n, 1..=64
//!      7    1 reserved        0
//!      8    8 device_time_us  u64 LE, the bridge's monotonic capture time (microseconds)
//!     16   24 position_m      x, y, z as f64 LE, tracking space
//!     40   32 orientation     quaternion x, y, z, w as f64 LE (normalised by the receiver)
//!     72    n serial          UTF-8 tracker serial number
//!   72+n    4 crc32           u32 LE, CRC-32 of bytes 0..72+n
//! ```
//!
//! Roles are bound by serial in the rig (`trackers.roles`). A position farther than
//! [`MAX_POSITION_M`] from the tracking origin is refused as malformed (a huge finite value would
//! overflow the filter). Per tracker: a datagram whose device time is not newer than the last
//! accepted one is dropped (reordered or repeated), unless `stats::RESTART_RUN` (8) of them in a row count
//! up among themselves: the bridge restarted its clock (or one forged time ran the stream ahead),
//! and the stream is followed from there instead of locked out. The mounting
//! offset is applied (`space_from_wrist = space_from_tracker * tracker_from_wrist`) and the pose is
//! One-Euro filtered on device time. The sample's `capture_ns` is the station time of arrival.

use super::link_auth::{LinkKey, Opener, admit};
use super::one_euro::PoseFilter;
use super::stats::{BehindRun, StatsHandle};
use super::thread::{DriverError, DriverThread};
use super::udp_glove::bind_udp;
use crate::clock::Clock;
use crate::config::{OneEuroConfig, TrackerRole, TrackerRoleConfig};
use crate::devices::slot::LatestSlot;
use crate::devices::{Stamped, TrackerPose, WristTrackers};
use crate::layout::Side;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use std::net::UdpSocket;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

pub(crate) const MAGIC: [u8; 4] = *b"DXTK";
pub(crate) const VERSION: u8 = 1;
pub(crate) const FIXED_LEN: usize = 72;
pub(crate) const MAX_SERIAL_LEN: usize = 64;
/// The farthest a tracker can be from the tracking space's origin (lighthouse volumes are a few
/// metres across).
pub const MAX_POSITION_M: f64 = 100.0;
const RECV_TIMEOUT: Duration = Duration::from_millis(20);

/// One decoded tracker datagram.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackerDatagram {
    pub serial: String,
    pub valid: bool,
    pub device_time_us: u64,
    pub position_m: [f64; 3],
    /// x, y, z, w.
    pub quaternion_xyzw: [f64; 4],
}

/// Why a datagram was rejected.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum TrackerDatagramError {
    #[error("tracker datagram of {0} bytes is too short or its serial length does not match")]
    Size(usize),
    #[error("tracker datagram magic is not DXTK")]
    Magic,
    #[error("tracker datagram version {0} is not supported (want {VERSION})")]
    Version(u8),
    #[error("tracker datagram CRC mismatch")]
    Crc,
    #[error("tracker serial is empty, longer than {MAX_SERIAL_LEN} bytes or not UTF-8")]
    Serial,
    #[error("tracker pose has a non-finite value or a zero quaternion")]
    BadPose,
    #[error("tracker position {0:?} m is outside the tracking range (|x|, |y|, |z| <= {MAX_POSITION_M} m)")]
    OutOfRange([f64; 3]),
}

fn f64_at(b: &[u8], at: usize) -> f64 {
    let mut a = [0u8; 8];
    if let Some(s) = b.get(at..at + 8) {
        a.copy_from_slice(s);
    }
    f64::from_le_bytes(a)
}

impl TrackerDatagram {
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(FIXED_LEN + self.serial.len() + 4);
        out.extend_from_slice(&MAGIC);
        out.push(VERSION);
        out.push(u8::from(self.valid));
        out.push(self.serial.len().min(255) as u8);
        out.push(0);
        out.extend_from_slice(&self.device_time_us.to_le_bytes());
        for v in self.position_m.iter().chain(self.quaternion_xyzw.iter()) {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(self.serial.as_bytes());
        let crc = crc32fast::hash(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        out
    }

    pub fn decode(b: &[u8]) -> Result<TrackerDatagram, TrackerDatagramError> {
        if b.len() < FIXED_LEN + 4 {
            return Err(TrackerDatagramError::Size(b.len()));
        }
        if b[..4] != MAGIC {
            return Err(TrackerDatagramError::Magic);
        }
        if b[4] != VERSION {
            return Err(TrackerDatagramError::Version(b[4]));
        }
        let n = usize::from(b[6]);
        if b.len() != FIXED_LEN + n + 4 {
            return Err(TrackerDatagramError::Size(b.len()));
        }
        let (body, crc) = b.split_at(FIXED_LEN + n);
        if crc32fast::hash(body) != u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]) {
            return Err(TrackerDatagramError::Crc);
        }
        if n == 0 || n > MAX_SERIAL_LEN {
            return Err(TrackerDatagramError::Serial);
        }
        let serial = std::str::from_utf8(&body[FIXED_LEN..]).map_err(|_| TrackerDatagramError::Serial)?;
        let mut t = [0u8; 8];
        t.copy_from_slice(&b[8..16]);
        let d = TrackerDatagram {
            serial: serial.to_string(),
            valid: b[5] & 1 == 1,
            device_time_us: u64::from_le_bytes(t),
            position_m: std::array::from_fn(|i| f64_at(b, 16 + 8 * i)),
            quaternion_xyzw: std::array::from_fn(|i| f64_at(b, 40 + 8 * i)),
        };
        let q = d.quaternion_xyzw;
        let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        if d.position_m.iter().chain(q.iter()).any(|v| !v.is_finite()) || norm < 1e-6 {
            return Err(TrackerDatagramError::BadPose);
        }
        if d.position_m.iter().any(|v| v.abs() > MAX_POSITION_M) {
            return Err(TrackerDatagramError::OutOfRange(d.position_m));
        }
        Ok(d)
    }

    fn space_from_tracker(&self) -> Isometry3<f64> {
        let [x, y, z] = self.position_m;
        let [qx, qy, qz, qw] = self.quaternion_xyzw;
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_quaternion(Quaternion::new(qw, qx, qy, qz)),
        )
    }
}

/// The slot a role's pose lands in.
pub(crate) type PoseSlot = LatestSlot<Stamped<TrackerPose>>;

/// Trackers fed by the `trackers-udp` thread.
pub struct UdpTrackers {
    pub left: PoseSlot,
    pub right: PoseSlot,
    pub chest: PoseSlot,
    /// Socket-level counters: `samples` counts every datagram heard; malformed and unbound ones.
    pub socket: DriverThread,
    /// Per-role counters, with the role's name and whether it is required.
    pub roles: Vec<(String, bool, StatsHandle)>,
    /// The bound address.
    pub local_addr: Option<std::net::SocketAddr>,
}

impl WristTrackers for UdpTrackers {
    fn latest(&mut self, side: Side, _now_ns: u64) -> Option<Stamped<TrackerPose>> {
        match side {
            Side::Left => self.left.get(),
            Side::Right => self.right.get(),
        }
    }
}

pub(crate) fn role_name(role: TrackerRole) -> &'static str {
    match role {
        TrackerRole::LeftWrist => "left_wrist",
        TrackerRole::RightWrist => "right_wrist",
        TrackerRole::ChestReference => "chest_reference",
    }
}

struct Bound {
    serial: String,
    tracker_from_wrist: Isometry3<f64>,
    filter: PoseFilter,
    last_device_us: Option<u64>,
    /// Datagrams behind `last_device_us` that count up: a restarted clock, once long enough.
    behind: BehindRun,
    slot: PoseSlot,
    stats: StatsHandle,
}

/// Bind `bind` and start the receiver thread; with `key`, only authenticated datagrams are read.
pub fn udp_trackers(
    bind: &str,
    key: Option<LinkKey>,
    roles: &[TrackerRoleConfig],
    one_euro: OneEuroConfig,
    clock: Arc<dyn Clock>,
) -> Result<UdpTrackers, DriverError> {
    let socket = bind_udp(bind, RECV_TIMEOUT)?;
    let local_addr = socket.local_addr().ok();
    let (left, right, chest) = (PoseSlot::default(), PoseSlot::default(), PoseSlot::default());
    let mut bound = Vec::new();
    let mut role_stats = Vec::new();
    for r in roles {
        let slot = match r.role {
            TrackerRole::LeftWrist => left.clone(),
            TrackerRole::RightWrist => right.clone(),
            TrackerRole::ChestReference => chest.clone(),
        };
        let stats = StatsHandle::default();
        role_stats.push((format!("trackers.{} ({})", role_name(r.role), r.serial), r.required, stats.clone()));
        bound.push(Bound {
            serial: r.serial.clone(),
            tracker_from_wrist: r.mounting_offset.isometry(),
            filter: PoseFilter::new(one_euro),
            last_device_us: None,
            behind: BehindRun::default(),
            slot,
            stats,
        });
    }
    let socket = DriverThread::spawn("trackers-udp", move |stop, stats| {
        tracker_loop(&socket, key.clone().map(Opener::new), &mut bound, clock.as_ref(), &stop, &stats)
    })?;
    Ok(UdpTrackers { left, right, chest, socket, roles: role_stats, local_addr })
}

fn tracker_loop(
    socket: &UdpSocket,
    mut opener: Option<Opener>,
    bound: &mut [Bound],
    clock: &dyn Clock,
    stop: &AtomicBool,
    stats: &StatsHandle,
) {
    let mut buf = vec![0u8; 2048];
    while !stop.load(Ordering::Relaxed) {
        let (n, from) = match socket.recv_from(&mut buf) {
            Ok(r) => r,
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => continue,
            Err(e) => {
                stats.error(format!("receiving tracker datagrams: {e}"));
                super::thread::sleep_unless_stopped(stop, RECV_TIMEOUT);
                continue;
            }
        };
        let Some(bytes) = buf.get(..n) else { continue };
        let Some(bytes) = admit(opener.as_mut(), bytes, from, stats) else { continue };
        let now_ns = clock.now_ns();
        if super::device_report::is_report(bytes) {
            stats.receive_report(bytes, from, now_ns);
            continue;
        }
        // The socket's own counters: every authentic datagram heard, good or bad.
        stats.sample(now_ns);
        let d = match Some(bytes).map(TrackerDatagram::decode) {
            Some(Ok(d)) => d,
            Some(Err(e)) => {
                stats.update(|s| {
                    if e == TrackerDatagramError::Crc {
                        s.crc_errors += 1;
                    } else {
                        s.malformed += 1;
                    }
                    s.last_error = Some(format!("datagram from {from}: {e}"));
                });
                continue;
            }
            None => continue,
        };
        let Some(b) = bound.iter_mut().find(|b| b.serial == d.serial) else {
            stats.update(|s| {
                s.unbound += 1;
                s.last_error = Some(format!("tracker {} is not bound to a role", d.serial));
            });
            continue;
        };
        if b.last_device_us.is_some_and(|t| d.device_time_us <= t) {
            if !b.behind.behind(d.device_time_us, |prev, t| t > prev) {
                b.stats.update(|s| s.stale_dropped += 1);
                continue;
            }
            b.filter.reset();
            b.stats.update(|s| {
                s.restarts += 1;
                s.last_error = Some(format!("device time started over at {} us: following it", d.device_time_us));
            });
        } else {
            b.behind.clear();
        }
        b.last_device_us = Some(d.device_time_us);
        let pose = if d.valid {
            let space_from_wrist = d.space_from_tracker() * b.tracker_from_wrist;
            let f = b.filter.filter(d.device_time_us.saturating_mul(1000), &space_from_wrist);
            TrackerPose { position_m: f.translation.vector, orientation: f.rotation, valid: true }
        } else {
            b.filter.reset();
            let held = b.slot.get().map(|s| s.value);
            TrackerPose {
                position_m: held.map(|p| p.position_m).unwrap_or_else(Vector3::zeros),
                orientation: held.map(|p| p.orientation).unwrap_or_else(UnitQuaternion::identity),
                valid: false,
            }
        };
        b.slot.put(Stamped::new(now_ns, pose));
        b.stats.sample(now_ns);
    }
}
