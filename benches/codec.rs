//! Hand codec benchmarks: decode and encode latency for one chunk (batch 1) and batch 64, one
//! training step at batch 256 and 4096, and peak memory. Compare with
//! `python3 bench/pytorch_codec.py bench --threads 2` in the same sitting (same thread count:
//! run this with `RAYON_NUM_THREADS=2`).
//!
//! `cargo bench --bench codec` (criterion for latencies; training steps are timed by hand since
//! one batch-4096 step takes seconds). `CODEC_BENCH_TRAIN=0` skips the training part;
//! `CODEC_BENCH_ENGINE=cpu|burn|cpu,burn` picks the training path (the CPU path's hand-written
//! gradients, or burn's autodiff on the same CPU); `CODEC_BENCH_LATENCY=0` skips the latencies.
//! `bench/codec_train_vs_pytorch.sh` runs each configuration in its own process, so each peak
//! memory is its own.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use burn::tensor::Device;
use criterion::Criterion;
use dexloop::codec::data::StepBatch;
use dexloop::codec::init::Init;
use dexloop::codec::train::Trainer;
use dexloop::codec::{ActionCodec, Architecture};
use dexloop::config::CodecConfig;
use dexloop::layout::{HAND_DOF, JointVector, LATENT_DIM, Side};
use std::hint::black_box;
use std::time::Instant;

fn arch() -> Architecture {
    Architecture::from_config(&CodecConfig::default(), 32)
}

fn latency(c: &mut Criterion, codec: &ActionCodec) {
    let a = arch();
    let (h, l) = (a.horizon, a.latent_dim);
    let mut rng = Init::new(7);
    let hand = codec.hand(Side::Right);
    for b in [1usize, 64] {
        let q0 = rng.normal(b * HAND_DOF);
        let z = rng.normal(b * h * l);
        let actions: Vec<f32> = rng.normal(b * h * HAND_DOF).iter().map(|v| 0.1 * v).collect();
        c.bench_function(&format!("hand decode b{b}"), |bench| {
            bench.iter(|| black_box(hand.decode(&q0, &z, true).unwrap()))
        });
        c.bench_function(&format!("hand encode b{b}"), |bench| {
            bench.iter(|| black_box(hand.encode(&q0, &actions).unwrap()))
        });
    }
    let q0 = JointVector([0.3; dexloop::layout::JOINT_DIM]);
    let latent: Vec<[f32; LATENT_DIM]> =
        (0..h).map(|t| std::array::from_fn(|i| ((t * 7 + i) as f32 * 0.1).sin())).collect();
    c.bench_function("action codec decode_chunk (both hands, b1)", |bench| {
        bench.iter(|| black_box(codec.decode_chunk(&latent, &q0).unwrap()))
    });
    let commands = codec.decode_chunk(&latent, &q0).unwrap();
    c.bench_function("action codec encode_chunk (both hands, b1)", |bench| {
        bench.iter(|| black_box(codec.encode_chunk(&q0, &commands).unwrap()))
    });
}

fn train_steps() {
    let a = arch();
    // CODEC_BENCH_MICRO=4096 runs a batch-4096 step in one pass (the default accumulates passes
    // of `codec.micro_batch`).
    let micro_batch = std::env::var("CODEC_BENCH_MICRO")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(CodecConfig::default().micro_batch);
    let config = CodecConfig { micro_batch, ..CodecConfig::default() };
    let (h, l) = (a.horizon, a.latent_dim);
    let batches: Vec<usize> = std::env::var("CODEC_BENCH_BATCHES")
        .ok()
        .map(|v| v.split(',').filter_map(|b| b.parse().ok()).collect())
        .unwrap_or_else(|| vec![256, 4096]);
    let engines = std::env::var("CODEC_BENCH_ENGINE").unwrap_or_else(|_| "cpu,burn".into());
    for engine in engines.split(',') {
        for &b in &batches {
            let iters = if b >= 1024 { 3 } else { 10 };
            let device = Device::flex();
            let (mut trainer, label) = match engine {
                "burn" => {
                    (Trainer::on_burn(&a, &config, 0, &device), format!("burn autodiff, passes of {micro_batch}"))
                }
                _ => (Trainer::new(&a, &config, 0, &device), "cpu path (hand-written gradients)".to_string()),
            };
            let mut rng = Init::new(b as u64);
            let x = rng.normal(b * h * HAND_DOF);
            let q = rng.normal(b * HAND_DOF);
            let mut times = Vec::new();
            for i in 0..=iters {
                let eps = rng.normal(b * h * l);
                let t0 = Instant::now();
                let (recon, _) = trainer.step(StepBatch { x: &x, q0: &q, eps: &eps, windows: b }, 3e-4, 0.0).unwrap();
                // Force the lazy loss so the whole step is inside the timing.
                let _ = black_box(recon.into_data());
                if i > 0 {
                    times.push(t0.elapsed().as_secs_f64() * 1e3);
                }
            }
            times.sort_by(f64::total_cmp);
            println!(
                "train step b{b} ({label}): median {:.1} ms, min {:.1} ms over {iters} steps ({:.0} windows/s)",
                times[times.len() / 2],
                times[0],
                b as f64 / (times[times.len() / 2] / 1e3)
            );
        }
    }
}

fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

fn main() {
    dexloop::codec::train::keep_freed_memory();
    let codec = ActionCodec::untrained(arch(), 0).unwrap();
    if std::env::var("CODEC_BENCH_LATENCY").map_or(true, |v| v != "0") {
        let mut c = Criterion::default().configure_from_args().warm_up_time(std::time::Duration::from_millis(500));
        latency(&mut c, &codec);
        c.final_summary();
    }
    if std::env::var("CODEC_BENCH_TRAIN").map_or(true, |v| v != "0") {
        train_steps();
    }
    if let Some(mib) = peak_rss_mib() {
        println!("peak memory (VmHWM): {mib:.0} MiB");
    }
}
