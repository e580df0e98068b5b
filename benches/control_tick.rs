//! Compute time of one control tick in teleop: retarget both gloves, clutch + IK for both arms, and
//! the safety stage. Criterion gives the distribution; a second pass prints median and p99 directly.
//! Run: `cargo bench --bench control_tick`.

use criterion::{Criterion, criterion_group, criterion_main};
use dexloop::config::{RigConfig, SessionConfig};
use dexloop::control::{ControlCore, ControlInputs, ControlRequest};
use dexloop::devices::{Gloves, Robot, WristTrackers};
use dexloop::layout::Side;
use dexloop::retarget::Retargeter;
use dexloop::session::rig::build_devices;
use std::hint::black_box;
use std::path::Path;
use std::time::Instant;

/// A teleop core plus a recorded stream of realistic sim inputs.
fn setup() -> (ControlCore, Vec<(ControlInputs, u64)>) {
    let rig_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("devices/sim.toml");
    let (rig, dir) = RigConfig::load(&rig_path).expect("sim rig");
    let retarget = Retargeter::from_rig(&rig, &dir).expect("retarget");
    let limits = retarget.joint_limits();
    let session = SessionConfig::default();
    let period = session.control.period_ns();
    let mut core = ControlCore::new(session, retarget);
    let mut devices = build_devices(&rig, &limits, 1, 0);
    let mut stream = Vec::new();
    for k in 0..2000u64 {
        let now = k * period;
        let mut inputs = ControlInputs {
            robot: devices.robot.state(now),
            ..Default::default()
        };
        for side in Side::BOTH {
            inputs.trackers[side.index()] = devices.trackers.latest(side, now);
            inputs.gloves[side.index()] = devices.gloves.latest(side, now);
        }
        if k == 1 {
            inputs.requests.push(ControlRequest::EngageTeleop);
        }
        let out = core.step(&inputs, now);
        if let Some(cmd) = out.command {
            devices.robot.send_command(&cmd, now);
        }
        inputs.requests.clear();
        stream.push((inputs, now));
    }
    (core, stream)
}

fn bench_tick(c: &mut Criterion) {
    let (mut core, stream) = setup();
    let n = stream.len() as u64;
    let period = stream[1].1 - stream[0].1;
    let mut k = 0u64;
    c.bench_function("control_tick_teleop", |b| {
        b.iter(|| {
            let (inputs, now) = &stream[(k % n) as usize];
            // Keep time moving forward so stale checks behave as in a live loop.
            let t = now + (k / n) * n * period;
            k += 1;
            black_box(core.step(black_box(inputs), t))
        })
    });

    let mut samples = Vec::with_capacity(20_000);
    for i in 0..20_000u64 {
        let (inputs, now) = &stream[(i % n) as usize];
        let t = now + (k / n + 1 + i / n) * n * period;
        let start = Instant::now();
        black_box(core.step(inputs, t));
        samples.push(start.elapsed().as_nanos() as f64 / 1e3);
    }
    samples.sort_by(f64::total_cmp);
    let q = |p: f64| samples[((samples.len() - 1) as f64 * p) as usize];
    println!(
        "control_tick_teleop: median {:.1} us, p99 {:.1} us, max {:.1} us over {} ticks",
        q(0.5),
        q(0.99),
        q(1.0),
        samples.len()
    );
}

criterion_group!(benches, bench_tick);
criterion_main!(benches);
