//! The serial glove driver through a real pseudo-terminal pair: the driver opens the slave path
//! with `serialport`, the test writes frames into the master. Also a proptest of the frame parser.

use dexloop::clock::{Clock, RealClock};
use dexloop::config::SerialPortConfig;
use dexloop::drivers::glove_frame::{FRAME_LEN, FrameParser, GloveFrame};
use dexloop::drivers::glove_sink::GloveSlot;
use dexloop::drivers::serial_glove::spawn_serial_glove;
use dexloop::drivers::stats::DriverStats;
use dexloop::drivers::thread::DriverThread;
use dexloop::layout::Side;
use proptest::prelude::*;
use std::fs::File;
use std::io::Write;
use std::os::fd::{FromRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// A pty pair in raw mode: the master as a file, the slave fd kept open until dropped.
struct Pty {
    master: File,
    _slave: OwnedFd,
    slave_path: PathBuf,
}

fn open_pty() -> Pty {
    let (mut m, mut s) = (0, 0);
    let rc = unsafe { libc::openpty(&mut m, &mut s, std::ptr::null_mut(), std::ptr::null(), std::ptr::null()) };
    assert_eq!(rc, 0, "openpty: {}", std::io::Error::last_os_error());
    unsafe {
        let mut t: libc::termios = std::mem::zeroed();
        assert_eq!(libc::tcgetattr(s, &mut t), 0);
        libc::cfmakeraw(&mut t);
        assert_eq!(libc::tcsetattr(s, libc::TCSANOW, &t), 0);
    }
    let mut name = vec![0 as libc::c_char; 128];
    let rc = unsafe { libc::ttyname_r(s, name.as_mut_ptr(), name.len()) };
    assert_eq!(rc, 0);
    let path = unsafe { std::ffi::CStr::from_ptr(name.as_ptr()) }.to_string_lossy().to_string();
    Pty {
        master: unsafe { File::from_raw_fd(m) },
        _slave: unsafe { OwnedFd::from_raw_fd(s) },
        slave_path: PathBuf::from(path),
    }
}

fn frame(hand: Side, seq: u32) -> GloveFrame {
    let mut f = GloveFrame { hand, sequence: seq, angles_rad: [0.0; 20], confidence: [0.9; 20], device_time_us: None };
    for (i, a) in f.angles_rad.iter_mut().enumerate() {
        *a = (i as f32) * 0.01;
    }
    // The sequence, readable back from the slot.
    f.angles_rad[0] = seq as f32;
    f
}

fn start(path: &Path, slot: &GloveSlot) -> DriverThread {
    let clock: Arc<dyn Clock> = Arc::new(RealClock::default());
    spawn_serial_glove(SerialPortConfig { path: path.to_path_buf(), baud: 921_600 }, Side::Right, slot.clone(), clock)
        .unwrap()
}

fn wait_for(d: &DriverThread, what: &str, timeout: Duration, ok: impl Fn(&DriverStats) -> bool) -> DriverStats {
    let t0 = Instant::now();
    loop {
        let s = d.stats.snapshot();
        if ok(&s) {
            return s;
        }
        assert!(t0.elapsed() < timeout, "timed out waiting for {what}: {s:?}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Write frames `seqs` at `rate_hz` on an absolute schedule.
fn write_paced(master: &mut File, seqs: impl Iterator<Item = u32>, rate_hz: f64) {
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let t0 = Instant::now();
    for (k, seq) in seqs.enumerate() {
        let due = t0 + period * k as u32;
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        master.write_all(&frame(Side::Right, seq).encode()).unwrap();
    }
    master.flush().unwrap();
}

#[test]
fn clean_stream_at_120_hz() {
    let mut pty = open_pty();
    let slot = GloveSlot::default();
    let d = start(&pty.slave_path, &slot);
    wait_for(&d, "open", Duration::from_secs(3), |s| s.connected);
    write_paced(&mut pty.master, 0..240, 120.0);
    let s = wait_for(&d, "240 samples", Duration::from_secs(3), |s| s.samples >= 240);
    assert_eq!(s.samples, 240);
    assert_eq!((s.gaps, s.lost, s.crc_errors, s.truncated, s.malformed, s.garbage_bytes), (0, 0, 0, 0, 0, 0));
    assert!((s.rate_hz - 120.0).abs() < 15.0, "rate {}", s.rate_hz);
    assert_eq!(slot.get().unwrap().value.angles_rad[0], 239.0);
    assert!(s.last_error.is_none(), "{s:?}");
}

#[test]
fn garbage_crc_errors_truncation_and_gaps_are_counted() {
    let mut pty = open_pty();
    let slot = GloveSlot::default();
    let d = start(&pty.slave_path, &slot);
    wait_for(&d, "open", Duration::from_secs(3), |s| s.connected);
    let mut bytes = Vec::new();
    for seq in 0..10 {
        bytes.extend(frame(Side::Right, seq).encode());
    }
    bytes.extend((0u8..37).collect::<Vec<_>>());
    let mut bad = frame(Side::Right, 10).encode();
    bad[60] ^= 0x04;
    bytes.extend(bad);
    bytes.extend(&frame(Side::Right, 11).encode()[..80]);
    bytes.extend(frame(Side::Right, 12).encode());
    for seq in 16..21 {
        bytes.extend(frame(Side::Right, seq).encode());
    }
    // A frame for the other hand on this port is counted, not published.
    bytes.extend(frame(Side::Left, 21).encode());
    for c in bytes.chunks(97) {
        pty.master.write_all(c).unwrap();
        std::thread::sleep(Duration::from_micros(300));
    }
    let s = wait_for(&d, "16 samples", Duration::from_secs(3), |s| s.samples >= 16 && s.unbound >= 1);
    std::thread::sleep(Duration::from_millis(50));
    let s2 = d.stats.snapshot();
    assert_eq!(s.samples, 16, "{s:?}");
    assert_eq!(s2.samples, 16);
    assert_eq!(s.crc_errors, 1, "{s:?}");
    assert_eq!(s.truncated, 1, "{s:?}");
    assert_eq!((s.gaps, s.lost), (2, 5), "{s:?}");
    assert_eq!(s.unbound, 1);
    assert!(s.garbage_bytes >= 37, "{s:?}");
    assert_eq!(slot.get().unwrap().value.angles_rad[0], 20.0);
}

#[test]
fn unplug_and_replug_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("glove-right");
    let mut pty = open_pty();
    std::os::unix::fs::symlink(&pty.slave_path, &link).unwrap();
    let slot = GloveSlot::default();
    let d = start(&link, &slot);
    wait_for(&d, "open", Duration::from_secs(3), |s| s.connected);
    write_paced(&mut pty.master, 0..50, 500.0);
    wait_for(&d, "50 samples", Duration::from_secs(3), |s| s.samples >= 50);
    // Unplug: the pty disappears and the path dangles.
    drop(pty);
    let t_unplug = Instant::now();
    wait_for(&d, "disconnect", Duration::from_secs(2), |s| !s.connected);
    let lost_after = t_unplug.elapsed();
    std::thread::sleep(Duration::from_millis(700));
    let s = d.stats.snapshot();
    assert!(!s.connected && s.last_error.is_some(), "{s:?}");
    // Re-plug: a new pty behind the same path (the device restarts its sequence).
    let mut pty = open_pty();
    let tmp = dir.path().join("glove-right.new");
    std::os::unix::fs::symlink(&pty.slave_path, &tmp).unwrap();
    std::fs::rename(&tmp, &link).unwrap();
    let t_plug = Instant::now();
    wait_for(&d, "reconnect", Duration::from_secs(3), |s| s.connected && s.reconnects == 1);
    let back_after = t_plug.elapsed();
    write_paced(&mut pty.master, 0..50, 500.0);
    let s = wait_for(&d, "100 samples", Duration::from_secs(3), |s| s.samples >= 100);
    assert_eq!(s.samples, 100);
    assert_eq!(s.reconnects, 1);
    assert_eq!(slot.get().unwrap().value.angles_rad[0], 49.0);
    assert!(back_after < Duration::from_millis(1500), "re-open took {back_after:?}");
    eprintln!("unplug noticed after {lost_after:?}, re-plug opened after {back_after:?}");
}

#[test]
fn soak_at_1_khz_loses_and_repeats_nothing() {
    let seconds: u32 = if std::env::var("DEXLOOP_SOAK").is_ok_and(|v| v == "1") { 600 } else { 5 };
    let n = seconds * 1000;
    let mut pty = open_pty();
    let slot = GloveSlot::default();
    let d = start(&pty.slave_path, &slot);
    wait_for(&d, "open", Duration::from_secs(3), |s| s.connected);
    write_paced(&mut pty.master, 0..n, 1000.0);
    let s = wait_for(&d, "all samples", Duration::from_secs(5), |s| s.samples >= u64::from(n));
    std::thread::sleep(Duration::from_millis(50));
    let s2 = d.stats.snapshot();
    assert_eq!(s2.samples, u64::from(n), "duplicates: {s2:?}");
    assert_eq!((s.gaps, s.lost, s.crc_errors, s.truncated, s.malformed, s.garbage_bytes), (0, 0, 0, 0, 0, 0));
    assert!(s.last_error.is_none(), "{s:?}");
    assert!((s.rate_hz - 1000.0).abs() < 100.0, "rate {}", s.rate_hz);
    assert_eq!(slot.get().unwrap().value.angles_rad[0], (n - 1) as f32 as f64);
}

fn arb_frame() -> impl Strategy<Value = GloveFrame> {
    (any::<bool>(), any::<u32>(), prop::array::uniform20(-4.0f32..4.0), prop::array::uniform20(0.0f32..1.0)).prop_map(
        |(left, sequence, angles_rad, confidence)| GloveFrame {
            hand: if left { Side::Left } else { Side::Right },
            sequence,
            angles_rad,
            confidence,
            device_time_us: None,
        },
    )
}

fn contains(hay: &[u8], needle: &[u8]) -> bool {
    hay.windows(needle.len()).any(|w| w == needle)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// Random bytes: no panic, and any frame yielded is byte-for-byte present in the input (so its
    /// CRC is the one that was sent, and it is valid).
    #[test]
    fn parser_survives_random_bytes(bytes in prop::collection::vec(any::<u8>(), 0..4000), chunk in 1usize..300) {
        let mut p = FrameParser::default();
        let mut out = Vec::new();
        for c in bytes.chunks(chunk) {
            p.push(c, &mut out);
        }
        for f in &out {
            prop_assert!(contains(&bytes, &f.encode()));
        }
    }

    /// Valid frames with random mutations (bit flips, deletions, insertions): every yielded frame
    /// was sent intact, and untouched frames are all recovered.
    #[test]
    fn parser_on_mutated_frames(
        frames in prop::collection::vec(arb_frame(), 1..12),
        edits in prop::collection::vec((any::<prop::sample::Index>(), 0u8..3, any::<u8>()), 0..8),
        chunk in 1usize..400,
    ) {
        let mut bytes: Vec<u8> = frames.iter().flat_map(|f| f.encode()).collect();
        let mut touched = vec![false; frames.len()];
        for (idx, kind, v) in &edits {
            if bytes.is_empty() { break; }
            let i = idx.index(bytes.len());
            if let Some(t) = touched.get_mut(i / FRAME_LEN) { *t = true; }
            match kind {
                0 => bytes[i] ^= v | 1,
                1 => { bytes.remove(i); }
                _ => bytes.insert(i, *v),
            }
            // After a deletion or insertion, frame boundaries shift: mark everything after as touched.
            if *kind != 0 { for t in touched.iter_mut().skip(i / FRAME_LEN) { *t = true; } }
        }
        // A live stream keeps going: two more frames flush a candidate that started inside a
        // damaged frame near the end.
        let tail = GloveFrame { hand: Side::Left, sequence: 7, angles_rad: [9.0; 20], confidence: [1.0; 20], device_time_us: None };
        bytes.extend(tail.encode());
        bytes.extend(tail.encode());
        let mut p = FrameParser::default();
        let mut out = Vec::new();
        for c in bytes.chunks(chunk) {
            p.push(c, &mut out);
        }
        out.retain(|f| *f != tail);
        for f in &out {
            prop_assert!(frames.contains(f), "yielded a frame that was never sent intact");
            prop_assert!(contains(&bytes, &f.encode()));
        }
        for (f, t) in frames.iter().zip(&touched) {
            if !t {
                prop_assert!(out.contains(f), "lost an untouched frame");
            }
        }
    }
}
