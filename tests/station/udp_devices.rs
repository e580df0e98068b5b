//! UDP gloves and trackers over loopback: reordered, duplicated, malformed, forged and replayed
//! datagrams.

use dexloop::clock::{Clock, RealClock};
use dexloop::config::{MountPose, OneEuroConfig, TrackerRole, TrackerRoleConfig};
use dexloop::devices::{Gloves, WristTrackers};
use dexloop::drivers::glove_frame::GloveFrame;
use dexloop::drivers::link_auth::{LinkKey, Sealer, seal_with};
use dexloop::drivers::stats::{DriverStats, StatsHandle};
use dexloop::drivers::udp_glove::udp_gloves;
use dexloop::drivers::udp_trackers::{TrackerDatagram, udp_trackers};
use dexloop::layout::Side;
use std::net::UdpSocket;
use std::sync::Arc;
use std::time::{Duration, Instant};

fn clock() -> Arc<dyn Clock> {
    Arc::new(RealClock::default())
}

fn wait_for(stats: &StatsHandle, what: &str, ok: impl Fn(&DriverStats) -> bool) -> DriverStats {
    let t0 = Instant::now();
    loop {
        let s = stats.snapshot();
        if ok(&s) {
            return s;
        }
        assert!(t0.elapsed() < Duration::from_secs(3), "timed out waiting for {what}: {s:?}");
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn glove(hand: Side, seq: u32) -> Vec<u8> {
    let mut f = GloveFrame { hand, sequence: seq, angles_rad: [0.1; 20], confidence: [1.0; 20], device_time_us: None };
    f.angles_rad[0] = seq as f32;
    f.encode()
}

#[test]
fn udp_gloves_drop_old_and_duplicate_and_count_malformed() {
    let mut gloves = udp_gloves("127.0.0.1:0", None, clock()).unwrap();
    let to = gloves.local_addr.unwrap();
    let stats = gloves.drivers[0].1.stats.clone();
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut bad_crc = glove(Side::Left, 9);
    bad_crc[20] ^= 1;
    let datagrams: Vec<Vec<u8>> = vec![
        glove(Side::Left, 0),
        glove(Side::Left, 1),
        glove(Side::Right, 100),
        glove(Side::Left, 2),
        glove(Side::Left, 5), // gap of 2
        glove(Side::Left, 3), // reordered: older, dropped
        glove(Side::Left, 5), // duplicate, dropped
        vec![1, 2, 3, 4, 5],  // malformed
        bad_crc,
        glove(Side::Left, 0)[..100].to_vec(), // truncated datagram: malformed
        glove(Side::Right, 101),
    ];
    for d in &datagrams {
        tx.send_to(d, to).unwrap();
        std::thread::sleep(Duration::from_millis(1));
    }
    let s = wait_for(&stats, "all datagrams", |s| s.samples + s.stale_dropped + s.malformed + s.crc_errors >= 11);
    assert_eq!(s.samples, 6, "{s:?}");
    assert_eq!(s.stale_dropped, 2, "{s:?}");
    assert_eq!((s.gaps, s.lost), (1, 2), "{s:?}");
    assert_eq!((s.malformed, s.crc_errors), (2, 1), "{s:?}");
    assert!(s.last_error.is_some());
    assert_eq!(gloves.latest(Side::Left, 0).unwrap().value.angles_rad[0], 5.0);
    assert_eq!(gloves.latest(Side::Right, 0).unwrap().value.angles_rad[0], 101.0);
}

fn pose(serial: &str, t_us: u64, xyz: [f64; 3], q: [f64; 4], valid: bool) -> Vec<u8> {
    TrackerDatagram { serial: serial.into(), valid, device_time_us: t_us, position_m: xyz, quaternion_xyzw: q }.encode()
}

#[test]
fn udp_trackers_bind_roles_apply_offsets_and_reject_bad_datagrams() {
    let roles = vec![
        TrackerRoleConfig {
            serial: "LHR-LEFT".into(),
            role: TrackerRole::LeftWrist,
            mounting_offset: MountPose::default(),
            required: true,
        },
        TrackerRoleConfig {
            serial: "LHR-RIGHT".into(),
            role: TrackerRole::RightWrist,
            mounting_offset: MountPose { xyz_m: [0.0, 0.0, 0.1], rpy_rad: [0.0, 0.0, 0.0] },
            required: true,
        },
    ];
    let mut t = udp_trackers("127.0.0.1:0", None, &roles, OneEuroConfig::default(), clock()).unwrap();
    let to = t.local_addr.unwrap();
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let s = std::f64::consts::FRAC_1_SQRT_2;
    // Right tracker rotated 90 degrees about x: the wrist 0.1 m along the tracker's z lands at -y.
    let rot_x = [s, 0.0, 0.0, s];
    let mut bad_crc = pose("LHR-LEFT", 9_000, [0.0; 3], [0.0, 0.0, 0.0, 1.0], true);
    bad_crc[30] ^= 0x80;
    let datagrams = vec![
        pose("LHR-RIGHT", 1_000, [0.5, 0.0, 0.0], rot_x, true),
        pose("LHR-LEFT", 1_000, [0.1, 0.2, 0.3], [0.0, 0.0, 0.0, 1.0], true),
        pose("LHR-LEFT", 2_000, [0.1, 0.2, 0.3], [0.0, 0.0, 0.0, 1.0], true),
        pose("LHR-LEFT", 1_500, [9.0, 9.0, 9.0], [0.0, 0.0, 0.0, 1.0], true), // reordered
        pose("LHR-LEFT", 2_000, [9.0, 9.0, 9.0], [0.0, 0.0, 0.0, 1.0], true), // duplicate
        pose("LHR-OTHER", 3_000, [0.0; 3], [0.0, 0.0, 0.0, 1.0], true),       // unbound
        pose("LHR-LEFT", 3_000, [f64::NAN, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], true), // non-finite
        pose("LHR-LEFT", 3_000, [0.0; 3], [0.0; 4], true),                    // zero quaternion
        b"DXTK".to_vec(),                                                     // short
        bad_crc,
        pose("LHR-RIGHT", 2_000, [0.5, 0.0, 0.0], rot_x, false), // lost tracking
    ];
    for d in &datagrams {
        tx.send_to(d, to).unwrap();
        std::thread::sleep(Duration::from_millis(1));
    }
    let left = t.roles[0].2.clone();
    let right = t.roles[1].2.clone();
    let sock = t.socket.stats.clone();
    wait_for(&sock, "socket counters", |s| s.malformed >= 3 && s.crc_errors >= 1 && s.unbound >= 1);
    let l = wait_for(&left, "left", |s| s.samples >= 2 && s.stale_dropped >= 2);
    let r = wait_for(&right, "right", |s| s.samples >= 2);
    assert_eq!((l.samples, l.stale_dropped), (2, 2), "{l:?}");
    assert_eq!(r.samples, 2);
    let so = sock.snapshot();
    assert_eq!((so.malformed, so.crc_errors, so.unbound), (3, 1, 1), "{so:?}");
    let lp = t.latest(Side::Left, 0).unwrap().value;
    assert!(lp.valid && (lp.position_m - nalgebra::Vector3::new(0.1, 0.2, 0.3)).norm() < 1e-9, "{lp:?}");
    let rp = t.latest(Side::Right, 0).unwrap().value;
    assert!(!rp.valid, "lost tracking is reported");
    assert!((rp.position_m - nalgebra::Vector3::new(0.5, -0.1, 0.0)).norm() < 1e-9, "held pose {rp:?}");
}

#[test]
fn one_euro_smooths_tracker_jitter_end_to_end() {
    let roles = vec![
        TrackerRoleConfig {
            serial: "A".into(),
            role: TrackerRole::LeftWrist,
            mounting_offset: MountPose::default(),
            required: true,
        },
        TrackerRoleConfig {
            serial: "B".into(),
            role: TrackerRole::RightWrist,
            mounting_offset: MountPose::default(),
            required: true,
        },
    ];
    let cfg = OneEuroConfig { min_cutoff: 1.0, beta: 0.0, d_cutoff: 1.0 };
    let mut t = udp_trackers("127.0.0.1:0", None, &roles, cfg, clock()).unwrap();
    let to = t.local_addr.unwrap();
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut max_out: f64 = 0.0;
    for k in 0..200u64 {
        let x = if k % 2 == 0 { 0.002 } else { -0.002 };
        tx.send_to(&pose("A", 1_000 + k * 11_111, [x, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], true), to).unwrap();
        if k > 100 {
            let s = t.roles[0].2.clone();
            wait_for(&s, "sample", |s| s.samples > k);
            max_out = max_out.max(t.latest(Side::Left, 0).unwrap().value.position_m.x.abs());
        }
    }
    assert!(max_out < 0.0005, "jitter of 2 mm filtered to {max_out} m");
}

fn left_only() -> Vec<TrackerRoleConfig> {
    vec![TrackerRoleConfig {
        serial: "LHR-LEFT".into(),
        role: TrackerRole::LeftWrist,
        mounting_offset: MountPose::default(),
        required: true,
    }]
}

#[test]
fn a_forged_future_time_and_a_restarted_bridge_clock_do_not_lock_a_tracker_out() {
    let mut t = udp_trackers("127.0.0.1:0", None, &left_only(), OneEuroConfig::default(), clock()).unwrap();
    let (to, tx) = (t.local_addr.unwrap(), UdpSocket::bind("127.0.0.1:0").unwrap());
    let id = [0.0, 0.0, 0.0, 1.0];
    let stats = t.roles[0].2.clone();
    let send = |d: Vec<u8>| {
        tx.send_to(&d, to).unwrap();
        std::thread::sleep(Duration::from_millis(1));
    };
    for k in 0..5u64 {
        send(pose("LHR-LEFT", 10_000 + k * 10_000, [0.1, 0.2, 0.3], id, true));
    }
    // A stranger's datagram from the far future: every genuine time is now "older".
    send(pose("LHR-LEFT", u64::MAX / 2, [0.1, 0.2, 0.3], id, true));
    let genuine = 8;
    for k in 0..genuine {
        send(pose("LHR-LEFT", 60_000 + k * 10_000, [0.4, 0.5, 0.6], id, true));
    }
    let s = wait_for(&stats, "the genuine stream back", |s| s.restarts >= 1 && s.samples >= 7);
    assert_eq!(s.restarts, 1, "{s:?}");
    assert_eq!(s.stale_dropped, genuine - 1, "{s:?}");
    // After the run the stream is followed again, sample by sample.
    send(pose("LHR-LEFT", 60_000 + genuine * 10_000, [0.4, 0.5, 0.6], id, true));
    let s = wait_for(&stats, "the next sample", |s| s.samples >= 8);
    assert_eq!((s.samples, s.restarts), (8, 1), "{s:?}");
    let p = t.latest(Side::Left, 0).unwrap().value;
    assert!(p.valid && p.position_m.iter().all(|v| v.is_finite()), "{p:?}");
    assert!((p.position_m - nalgebra::Vector3::new(0.4, 0.5, 0.6)).norm() < 0.2, "{p:?}");
}

#[test]
fn a_huge_finite_tracker_position_is_refused_and_the_filter_stays_finite() {
    let mut t = udp_trackers("127.0.0.1:0", None, &left_only(), OneEuroConfig::default(), clock()).unwrap();
    let (to, tx) = (t.local_addr.unwrap(), UdpSocket::bind("127.0.0.1:0").unwrap());
    let id = [0.0, 0.0, 0.0, 1.0];
    for (k, xyz) in [[0.1, 0.2, 0.3], [1e300, 0.0, 0.0], [0.1, -1e200, 0.3], [0.1, 0.2, 0.3]].into_iter().enumerate() {
        tx.send_to(&pose("LHR-LEFT", 1_000 + k as u64 * 10_000, xyz, id, true), to).unwrap();
        std::thread::sleep(Duration::from_millis(1));
    }
    let sock = wait_for(&t.socket.stats.clone(), "two refusals", |s| s.malformed >= 2);
    assert!(sock.last_error.as_deref().is_some_and(|e| e.contains("outside the tracking range")), "{sock:?}");
    let s = wait_for(&t.roles[0].2.clone(), "the good samples", |s| s.samples >= 2);
    assert_eq!(s.samples, 2, "{s:?}");
    let p = t.latest(Side::Left, 0).unwrap().value;
    assert!(p.position_m.iter().all(|v| v.is_finite()), "{p:?}");
    assert!((p.position_m - nalgebra::Vector3::new(0.1, 0.2, 0.3)).norm() < 1e-6, "{p:?}");
}

#[test]
fn a_udp_glove_follows_a_restarted_sequence_instead_of_dropping_it() {
    let mut gloves = udp_gloves("127.0.0.1:0", None, clock()).unwrap();
    let (to, tx) = (gloves.local_addr.unwrap(), UdpSocket::bind("127.0.0.1:0").unwrap());
    let stats = gloves.drivers[0].1.stats.clone();
    let mut frames: Vec<u32> = (500..505).collect();
    frames.extend(0..8); // the glove rebooted: its sequence starts at 0 again
    for seq in frames {
        tx.send_to(&glove(Side::Left, seq), to).unwrap();
        std::thread::sleep(Duration::from_millis(1));
    }
    let s = wait_for(&stats, "the restarted stream", |s| s.restarts >= 1);
    assert_eq!((s.samples, s.restarts, s.stale_dropped), (6, 1, 7), "{s:?}");
    assert_eq!(gloves.latest(Side::Left, 0).unwrap().value.angles_rad[0], 7.0);
}

fn key(byte: u8) -> LinkKey {
    LinkKey::from_bytes(&[byte; 32]).unwrap()
}

#[test]
fn a_keyed_tracker_link_reads_only_sealed_fresh_datagrams() {
    let link = key(7);
    let mut t =
        udp_trackers("127.0.0.1:0", Some(link.clone()), &left_only(), OneEuroConfig::default(), clock()).unwrap();
    let (to, tx) = (t.local_addr.unwrap(), UdpSocket::bind("127.0.0.1:0").unwrap());
    let id = [0.0, 0.0, 0.0, 1.0];
    let send = |d: &[u8]| {
        tx.send_to(d, to).unwrap();
        std::thread::sleep(Duration::from_millis(1));
    };
    let mut sealer = Sealer::new(link.clone());
    let genuine = sealer.seal(&pose("LHR-LEFT", 10_000, [0.1, 0.2, 0.3], id, true));
    send(&genuine);
    // A stranger who knows the serial but not the key, one with the wrong key, and a replay.
    send(&pose("LHR-LEFT", 20_000, [0.9, 0.9, 0.9], id, true));
    send(&seal_with(&key(8), u64::MAX, &pose("LHR-LEFT", 30_000, [0.9, 0.9, 0.9], id, true)));
    send(&genuine);
    let sock = wait_for(&t.socket.stats.clone(), "three refusals", |s| s.rejected_auth >= 3);
    assert_eq!(sock.rejected_auth, 3, "{sock:?}");
    send(&sealer.seal(&pose("LHR-LEFT", 40_000, [0.1, 0.2, 0.3], id, true)));
    let s = wait_for(&t.roles[0].2.clone(), "the genuine samples", |s| s.samples >= 2);
    assert_eq!((s.samples, s.stale_dropped), (2, 0), "{s:?}");
    let p = t.latest(Side::Left, 0).unwrap().value;
    assert!((p.position_m - nalgebra::Vector3::new(0.1, 0.2, 0.3)).norm() < 1e-6, "moved by a stranger: {p:?}");
    let sock = t.socket.stats.snapshot();
    assert!(sock.last_error.as_deref().is_some_and(|e| e.contains("replayed")), "{sock:?}");
}

#[test]
fn a_keyed_glove_link_refuses_unauthenticated_frames_and_follows_a_restarted_sender() {
    let link = key(9);
    let mut gloves = udp_gloves("127.0.0.1:0", Some(link.clone()), clock()).unwrap();
    let (to, tx) = (gloves.local_addr.unwrap(), UdpSocket::bind("127.0.0.1:0").unwrap());
    let stats = gloves.drivers[0].1.stats.clone();
    let send = |d: &[u8]| {
        tx.send_to(d, to).unwrap();
        std::thread::sleep(Duration::from_millis(1));
    };
    let mut sealer = Sealer::new(link.clone());
    send(&sealer.seal(&glove(Side::Left, 500)));
    send(&glove(Side::Left, 501));
    let s = wait_for(&stats, "one sample, one refusal", |s| s.samples >= 1 && s.rejected_auth >= 1);
    assert_eq!((s.samples, s.rejected_auth), (1, 1), "{s:?}");
    // The glove restarts: a new sealer counts on from a later wall clock, its sequence from 0.
    std::thread::sleep(Duration::from_millis(2));
    let mut restarted = Sealer::new(link);
    for seq in 0..8 {
        send(&restarted.seal(&glove(Side::Left, seq)));
    }
    let s = wait_for(&stats, "the restarted glove", |s| s.restarts >= 1);
    assert_eq!(s.rejected_auth, 1, "{s:?}");
    assert_eq!(gloves.latest(Side::Left, 0).unwrap().value.angles_rad[0], 7.0);
}
