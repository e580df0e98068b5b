//! Residual-RL benchmarks on the paper-sized nets (Table model_zoo (d)): one joint-phase TD3 step
//! at batch 128 (twin critics + actor + Polyak; the learner runs 200 of them after each episode)
//! and actor inference for one chunk on the serving path (the plain-Rust snapshot). Compare with
//! `python3 bench/pytorch_rl.py --threads 2` in the same sitting; run this with
//! `RAYON_NUM_THREADS=2 cargo bench --bench rl`. Also one Adam step over a paper-sized critic,
//! burn's `Adam` against the learner's one-pass `FusedAdam` (same results, bit for bit).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::Device;
use criterion::Criterion;
use dexloop::codec::init::Init;
use dexloop::codec::train::keep_freed_memory;
use dexloop::config::{ChunkConfig, RlConfig};
use dexloop::rl::ResidualSpace;
use dexloop::rl::adam::FusedAdam;
use dexloop::rl::nets::{Critic, NetDims};
use dexloop::rl::snapshot::ActorSnapshot;
use dexloop::rl::td3::{Batch, LearnerDims, Td3};
use std::hint::black_box;
use std::time::{Duration, Instant};

fn main() {
    keep_freed_memory();
    let mut c = Criterion::default().configure_from_args().sample_size(10);
    let rl = RlConfig::default();
    let chunk = ChunkConfig::default();
    let space = ResidualSpace::latent(&rl, &chunk);
    let dims = LearnerDims { token: rl.rl_token_dim, state: 54 };
    let mut td3 = Td3::new(space, dims, &rl, 1, &Device::flex());
    let b = Batch::random(&rl, chunk.horizon, 3);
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
    adam_benches(&mut c, &rl, &chunk);
    c.final_summary();
}

/// One optimizer step over a paper-sized critic (1.01 M parameters), gradients made outside the
/// timed part.
fn adam_benches(c: &mut Criterion, rl: &RlConfig, chunk: &ChunkConfig) {
    let device = Device::flex().autodiff();
    let width = chunk.executed * 32;
    let dims = NetDims { token: rl.rl_token_dim, state: 54, chunk: width, hidden: rl.hidden_dim, out: 1 };
    let mut r = Init::new(5);
    let b = rl.batch_size;
    let (token, state, action) = (r.normal(b * rl.rl_token_dim), r.normal(b * 54), r.normal(b * width));
    let tensor = |v: &[f32], cols: usize| dexloop::codec::model::tensor2(v.to_vec(), [b, cols], &device);
    let grads_of = |critic: &Critic| {
        let q = critic.forward(tensor(&token, rl.rl_token_dim), tensor(&state, 54), tensor(&action, width));
        GradientsParams::from_grads(q.square().mean().backward(), critic)
    };
    let mut timed = |name: &str, step: &mut dyn FnMut(Critic, GradientsParams) -> Critic| {
        let mut critic = Some(Critic::init(&dims, 1, &device));
        c.bench_function(name, |bench| {
            bench.iter_custom(|iters| {
                let mut total = Duration::ZERO;
                for _ in 0..iters {
                    let net = critic.take().unwrap();
                    let grads = grads_of(&net);
                    let start = Instant::now();
                    critic = Some(black_box(step(net, grads)));
                    total += start.elapsed();
                }
                total
            })
        });
    };
    let mut burn_adam = AdamConfig::new().init();
    timed("adam step, one critic: burn Adam", &mut |net, grads| burn_adam.step(rl.critic_lr, net, grads));
    let mut fused = FusedAdam::new(1e-8);
    timed("adam step, one critic: FusedAdam", &mut |net, grads| fused.step(rl.critic_lr, net, grads).unwrap());
}
