//! Residual-RL benchmarks on the paper-sized nets (Table model_zoo (d)): one joint-phase TD3 step
//! at batch 128 (twin critics + actor + Polyak; the learner runs 200 of them after each episode)
//! and actor inference for one chunk on the serving path (the plain-Rust snapshot). Compare with
//! `python3 bench/pytorch_rl.py --threads 2` in the same sitting; run this with
//! `RAYON_NUM_THREADS=2 cargo bench --bench rl`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use burn::tensor::Device;
use criterion::Criterion;
use dexloop::codec::init::Init;
use dexloop::codec::train::keep_freed_memory;
use dexloop::config::{ChunkConfig, RlConfig};
use dexloop::rl::ResidualSpace;
use dexloop::rl::snapshot::ActorSnapshot;
use dexloop::rl::update::{Batch, LearnerDims, Td3};
use std::hint::black_box;

fn batch(rl: &RlConfig, chunk: &ChunkConfig) -> Batch {
    let b = rl.batch_size;
    let mut r = Init::new(3);
    let cw = chunk.horizon * 32;
    Batch {
        size: b,
        token: r.normal(b * rl.rl_token_dim),
        state: r.normal(b * 54),
        reference: r.normal(b * cw),
        residual: r.normal(b * cw).iter().map(|v| 0.01 * v).collect(),
        reward: (0..b).map(|i| if i % 10 == 0 { -1.0 } else { 0.0 }).collect(),
        done: (0..b).map(|i| if i % 10 == 0 { 1.0 } else { 0.0 }).collect(),
        next_token: r.normal(b * rl.rl_token_dim),
        next_state: r.normal(b * 54),
        next_reference: r.normal(b * cw),
        keep_reference: (0..b).map(|i| (i % 2) as f32).collect(),
    }
}

fn main() {
    keep_freed_memory();
    let mut c = Criterion::default().configure_from_args().sample_size(10);
    let rl = RlConfig::default();
    let chunk = ChunkConfig::default();
    let space = ResidualSpace::latent(&rl, &chunk);
    let dims = LearnerDims { token: rl.rl_token_dim, state: 54 };
    let mut td3 = Td3::new(space, dims, &rl, 1, &Device::flex());
    let b = batch(&rl, &chunk);
    for _ in 0..3 {
        td3.step(&b, true).unwrap();
    }
    c.bench_function("td3 joint step b128 (x200 per episode)", |bench| {
        bench.iter(|| black_box(td3.step(&b, true).unwrap()))
    });
    c.bench_function("td3 warm-up step b128 (critics only)", |bench| {
        bench.iter(|| black_box(td3.step(&b, false).unwrap()))
    });
    let snapshot = ActorSnapshot::from_actor(td3.actor().unwrap(), 1).unwrap();
    let mut r = Init::new(4);
    let (token, state, reference) = (r.normal(rl.rl_token_dim), r.normal(54), r.normal(chunk.executed * 32));
    c.bench_function("actor snapshot inference, one chunk (b1)", |bench| {
        bench.iter(|| black_box(snapshot.forward(&token, &state, &reference).unwrap()))
    });
    c.final_summary();
}
