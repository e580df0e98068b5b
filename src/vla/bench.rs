//! `dexloop bench policy`: one chunk of inference as the station runs it (three 224 x 224 views
//! downsampled, the prefix, 10 Euler steps of the expert, the codec's decoding), and one training
//! update of the same network at the configured batch (forward, eq. sft-loss with the frozen
//! decoder, backward, global clip, AdamW, EMA), each timed by its median. Also writes the
//! reference chunk that `bench/pytorch_policy.py check` reproduces.

use super::loss::{BatchTensors, SftObjective};
use super::net::PolicyNet;
use super::params::{clip_global_norm, ema_update, read_values};
use super::policy::TrainedPolicy;
use super::samples::HostBatch;
use crate::codec::ActionCodec;
use crate::codec::init::Init;
use crate::devices::Image;
use crate::latent::LatentDecoder;
use crate::layout::JointVector;
use burn::optim::GradientsParams;
use burn::tensor::Device;
use serde::Serialize;
use std::sync::Arc;
use std::time::Instant;

/// Median and minimum of repeated runs.
#[derive(Clone, Debug, Serialize)]
pub struct Timing {
    pub median_ms: f64,
    pub min_ms: f64,
    pub iters: usize,
}

fn timed(min_seconds: f64, mut f: impl FnMut() -> anyhow::Result<()>) -> anyhow::Result<Timing> {
    f()?;
    let (start, mut times) = (Instant::now(), Vec::new());
    while times.len() < 5 || start.elapsed().as_secs_f64() < min_seconds {
        let t = Instant::now();
        f()?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    Ok(Timing { median_ms: times[times.len() / 2], min_ms: times[0], iters: times.len() })
}

#[derive(Clone, Debug, Serialize)]
pub struct PolicyBench {
    pub parameters: usize,
    pub threads: usize,
    pub cameras: usize,
    pub euler_steps: usize,
    /// Views, prefix, Euler steps and decoding of one chunk.
    pub infer_chunk: Timing,
    pub batch_size: usize,
    pub train_step: Timing,
}

/// Random `224 x 224` camera frames, one per camera the policy reads.
fn frames(policy: &TrainedPolicy, rng: &mut Init) -> Vec<(String, Arc<Image>)> {
    policy
        .card
        .architecture
        .cameras
        .iter()
        .map(|name| {
            let rgb = (0..224 * 224 * 3).map(|_| rng.index(256) as u8).collect();
            (name.clone(), Arc::new(Image { width: 224, height: 224, rgb: Arc::new(rgb) }))
        })
        .collect()
}

/// Time inference and a training update of `policy`'s network.
pub fn bench_policy(policy: &TrainedPolicy, codec: Option<&ActionCodec>) -> anyhow::Result<PolicyBench> {
    let shape = policy.card.architecture.clone();
    let config = policy.card.training.config.clone();
    let mut rng = Init::new(1);
    let images = frames(policy, &mut rng);
    let q0 = JointVector::default();
    let decoder: &dyn LatentDecoder = match codec {
        Some(c) => c,
        None => &crate::latent::ArmsOnlyDecoder,
    };
    let infer_chunk = timed(1.0, || {
        let views = policy.views(&images)?;
        let chunk = policy.chunk(&views, &q0, "pick up the marker", 7)?;
        policy.commands(&chunk, &q0, decoder).map(|_| ())
    })?;
    let device = Device::flex().autodiff();
    let mut net = PolicyNet::init(&shape, 3, &device);
    let objective = SftObjective::new(policy.card.action_space, &config, &policy.card.normalization, codec, &device);
    let mut optim = super::train::optimizer(&config);
    let mut ema = read_values(&net);
    let b = config.batch_size;
    let (h, a) = (shape.horizon, shape.action_dim);
    let host = HostBatch::random(&shape, b, &mut rng);
    let mut slot = Some(net);
    let train_step = timed(3.0, || {
        let model = slot.take().ok_or_else(|| anyhow::anyhow!("lost the network"))?;
        let v = host.velocity(&model, &shape, &device);
        let (total, _, _) = objective.loss(v, &BatchTensors::new(&host, h, a, &device));
        let mut grads = GradientsParams::from_grads(total.backward(), &model);
        clip_global_norm(&model, &mut grads, config.grad_clip_norm);
        let model = optim.step(1e-4, model, grads);
        ema_update(&mut ema, &read_values(&model), config.ema_decay);
        slot = Some(model);
        Ok(())
    })?;
    net = slot.ok_or_else(|| anyhow::anyhow!("lost the network"))?;
    Ok(PolicyBench {
        parameters: read_values(&net).values().map(|(_, v)| v.len()).sum(),
        threads: rayon::current_num_threads(),
        cameras: shape.cameras.len(),
        euler_steps: config.euler_steps,
        infer_chunk,
        batch_size: b,
        train_step,
    })
}

/// The inputs and output of one chunk, for the PyTorch check: prefix rows, the Euler noise, and
/// the normalised chunk the integration ends at (before de-normalisation).
#[derive(Clone, Debug, Serialize)]
pub struct ChunkReference {
    pub patches: Vec<f32>,
    pub state: Vec<f32>,
    pub prompt: Vec<f32>,
    pub noise: Vec<f32>,
    pub euler_steps: usize,
    pub chunk: Vec<f32>,
}

/// One chunk of `policy` on random views, with everything needed to recompute it.
pub fn chunk_reference(policy: &TrainedPolicy) -> anyhow::Result<ChunkReference> {
    let mut rng = Init::new(5);
    let views = policy.views(&frames(policy, &mut rng))?;
    let q = JointVector::default();
    let rows = policy.rows(&views, &q, "pick up the marker with the right hand");
    let seed = 11;
    let shape = &policy.card.architecture;
    let noise = Init::new(seed).normal(shape.horizon * shape.action_dim);
    let mut chunk = policy.chunk(&views, &q, "pick up the marker with the right hand", seed)?.values;
    policy.card.normalization.normalize_actions(&mut chunk);
    Ok(ChunkReference {
        patches: rows.patches,
        state: rows.state,
        prompt: rows.prompt,
        noise,
        euler_steps: policy.card.training.config.euler_steps,
        chunk,
    })
}
