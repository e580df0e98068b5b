//! End-to-end input latency: a glove frame written on a pseudo-terminal, read by the serial driver,
//! retargeted by the control core into the robot command. Prints median and p99 of
//! write -> slot (driver) and write -> command (driver + one control step). The control loop's
//! 30 Hz phase adds 0..33 ms on top (mean 16.7 ms), which is the loop's design, not the driver's.
//! `cargo bench --bench glove_latency`; `DEXLOOP_LATENCY_N` sets the sample count (default 300).

use dexloop::clock::{Clock, RealClock};
use dexloop::config::{RigConfig, SerialPortConfig, SessionConfig};
use dexloop::control::{ControlCore, ControlInputs, ControlRequest, Mode};
use dexloop::drivers::glove_frame::GloveFrame;
use dexloop::drivers::glove_sink::GloveSlot;
use dexloop::drivers::serial_glove::spawn_serial_glove;
use dexloop::layout::{Block, Side};
use dexloop::retarget::Retargeter;
use dexloop::session::rig::build_devices;
use std::fs::File;
use std::io::Write;
use std::os::fd::{FromRawFd, OwnedFd};
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

fn open_pty() -> (File, OwnedFd, String) {
    let (mut m, mut s) = (0, 0);
    let rc = unsafe { libc::openpty(&mut m, &mut s, std::ptr::null_mut(), std::ptr::null(), std::ptr::null()) };
    assert_eq!(rc, 0);
    unsafe {
        let mut t: libc::termios = std::mem::zeroed();
        libc::tcgetattr(s, &mut t);
        libc::cfmakeraw(&mut t);
        libc::tcsetattr(s, libc::TCSANOW, &t);
    }
    let mut name = vec![0 as libc::c_char; 128];
    assert_eq!(unsafe { libc::ttyname_r(s, name.as_mut_ptr(), name.len()) }, 0);
    let path = unsafe { std::ffi::CStr::from_ptr(name.as_ptr()) }.to_string_lossy().to_string();
    unsafe { (File::from_raw_fd(m), OwnedFd::from_raw_fd(s), path) }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    let n: usize = std::env::var("DEXLOOP_LATENCY_N").ok().and_then(|v| v.parse().ok()).unwrap_or(300);
    let rig_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("devices/sim.toml");
    let (rig, dir) = RigConfig::load(&rig_path).unwrap();
    let retarget = Retargeter::from_rig(&rig, &dir).unwrap();
    let clock: Arc<dyn Clock> = Arc::new(RealClock::default());
    // Sim operator, robot and left glove; the right glove is the real driver on a pty.
    let mut devices = build_devices(&rig, &retarget.joint_limits(), 1, clock.clone()).unwrap();
    let (mut master, _slave, path) = open_pty();
    let slot = GloveSlot::default();
    let driver = spawn_serial_glove(
        SerialPortConfig { path: path.into(), baud: 921_600 },
        Side::Right,
        slot.clone(),
        clock.clone(),
    )
    .unwrap();
    let t0 = Instant::now();
    while !driver.stats.snapshot().connected {
        assert!(t0.elapsed() < Duration::from_secs(3));
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut core = ControlCore::new(SessionConfig::default(), retarget);
    let (mut to_slot, mut to_cmd) = (Vec::new(), Vec::new());
    let (mut changed, mut last_hand) = (0usize, None::<Vec<f64>>);
    let mut seq = 0u32;
    let warmup = 60;
    for k in 0..warmup + n {
        let now = clock.now_ns();
        // The frame carries what the sim operator's right glove reads now.
        let sample = devices.gloves.latest(Side::Right, now).unwrap().value;
        let frame = GloveFrame {
            hand: Side::Right,
            sequence: seq,
            angles_rad: std::array::from_fn(|i| sample.angles_rad[i] as f32),
            confidence: std::array::from_fn(|i| sample.confidence[i] as f32),
            device_time_us: None,
        };
        seq += 1;
        let bytes = frame.encode();
        let (before, _) = slot.get_with_count();
        let t_write = Instant::now();
        master.write_all(&bytes).unwrap();
        while slot.get_with_count().0 == before {
            assert!(t_write.elapsed() < Duration::from_secs(1), "frame never arrived");
            std::hint::spin_loop();
        }
        let t_slot = t_write.elapsed();
        let now = clock.now_ns();
        let mut inputs = ControlInputs { robot: devices.robot.state(now), ..Default::default() };
        inputs.trackers[0] = devices.trackers.latest(Side::Left, now);
        inputs.trackers[1] = devices.trackers.latest(Side::Right, now);
        inputs.gloves[0] = devices.gloves.latest(Side::Left, now);
        inputs.gloves[1] = slot.get();
        if k == 5 {
            inputs.requests.push(ControlRequest::EngageTeleop);
        }
        let out = core.step(&inputs, now);
        let t_cmd = t_write.elapsed();
        if let Some(cmd) = out.command {
            devices.robot.send_command(&cmd, now);
            if k >= warmup {
                assert_eq!(core.mode(), Mode::Teleop);
                let hand = cmd.block(Block::hand(Side::Right)).to_vec();
                if last_hand.as_ref().is_some_and(|h| *h != hand) {
                    changed += 1;
                }
                last_hand = Some(hand);
                to_slot.push(t_slot.as_secs_f64() * 1e3);
                to_cmd.push(t_cmd.as_secs_f64() * 1e3);
            }
        }
        std::thread::sleep(Duration::from_micros(8_333)); // 120 Hz
    }
    assert_eq!(to_cmd.len(), n);
    assert!(changed > n * 8 / 10, "the command followed the glove in only {changed} of {n} ticks");
    to_slot.sort_by(f64::total_cmp);
    to_cmd.sort_by(f64::total_cmp);
    let (s50, s99) = (percentile(&to_slot, 0.5), percentile(&to_slot, 0.99));
    let (c50, c99) = (percentile(&to_cmd, 0.5), percentile(&to_cmd, 0.99));
    println!(
        "glove latency over {n} frames: pty write -> slot median {s50:.3} ms p99 {s99:.3} ms; -> retargeted command median {c50:.3} ms p99 {c99:.3} ms (plus the 30 Hz loop phase, 0..33 ms)"
    );
}
