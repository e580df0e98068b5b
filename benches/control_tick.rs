//! Compute time of one control tick in teleop: retarget both gloves, clutch + IK for both arms, and
//! the safety stage. Criterion gives the distribution; a second pass prints median and p99 directly.
//! Run: `cargo bench --bench control_tick`.

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use dexloop::config::{RigConfig, SessionConfig};
use dexloop::control::{ControlCore, ControlInputs, ControlRequest};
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
    let clock: std::sync::Arc<dyn dexloop::clock::Clock> =
        std::sync::Arc::new(dexloop::clock::VirtualClock::starting_at(0));
    let mut devices = build_devices(&rig, &limits, 1, clock).expect("sim devices");
    let mut stream = Vec::new();
    for k in 0..2000u64 {
        let now = k * period;
        let mut inputs = ControlInputs { robot: devices.robot.state(now), ..Default::default() };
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

/// Input `k` of an endless stream: the recorded stream replayed with all stamps moved forward, so
/// samples stay fresh and the core keeps doing the full teleop work.
fn input_at(stream: &[(ControlInputs, u64)], k: u64) -> (ControlInputs, u64) {
    let n = stream.len() as u64;
    let period = stream[1].1 - stream[0].1;
    let shift = (k / n) * n * period;
    let (inputs, now) = &stream[(k % n) as usize];
    let mut inputs = inputs.clone();
    if let Some(r) = inputs.robot.as_mut() {
        r.capture_ns += shift;
    }
    for i in 0..2 {
        if let Some(t) = inputs.trackers[i].as_mut() {
            t.capture_ns += shift;
        }
        if let Some(g) = inputs.gloves[i].as_mut() {
            g.capture_ns += shift;
        }
    }
    (inputs, now + shift)
}

fn bench_tick(c: &mut Criterion) {
    let (mut core, stream) = setup();
    let mut k = stream.len() as u64;
    c.bench_function("control_tick_teleop", |b| {
        b.iter_batched(
            || {
                k += 1;
                input_at(&stream, k)
            },
            |(inputs, t)| black_box(core.step(black_box(&inputs), t)),
            BatchSize::SmallInput,
        )
    });

    let mut samples = Vec::with_capacity(20_000);
    for _ in 0..20_000u64 {
        k += 1;
        let (inputs, t) = input_at(&stream, k);
        let start = Instant::now();
        let out = black_box(core.step(&inputs, t));
        samples.push(start.elapsed().as_nanos() as f64 / 1e3);
        assert_eq!(out.frame.map(|f| f.operator_live), Some([true; 4]), "bench left teleop");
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
