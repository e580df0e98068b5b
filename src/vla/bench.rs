//! `dexloop bench policy`: one chunk of inference as the station runs it (three 224 x 224 views
//! downsampled, the prefix, 10 Euler steps of the expert, the codec's decoding), and one training
//! update of the same network at the configured batch (forward, eq. sft-loss with the frozen
//! decoder, backward, global clip, AdamW, EMA), each timed by its median. Also writes the
//! reference chunk that `bench/pytorch_policy.py check` reproduces.

use super::loss::{BatchTensors, SftObjective};
use super::net::{PolicyNet, PolicyShape};
use super::params::{clip_global_norm, ema_update, read_values};
use super::policy::TrainedPolicy;
use super::samples::{ActionSpace, HostBatch, Normalization};
use crate::codec::ActionCodec;
use crate::codec::init::Init;
use crate::config::SftConfig;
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
    let mut updates = SyntheticUpdates::new(
        &shape,
        &config,
        policy.card.action_space,
        &policy.card.normalization,
        codec,
        &Device::flex(),
        3,
    );
    let train_step = timed(3.0, || updates.run(1e-4).map(|_| ()))?;
    Ok(PolicyBench {
        parameters: updates.parameters(),
        threads: rayon::current_num_threads(),
        cameras: shape.cameras.len(),
        euler_steps: config.euler_steps,
        infer_chunk,
        batch_size: config.batch_size,
        train_step,
    })
}

/// Training updates of a fresh network on one fixed batch of random values, each as `policy
/// train` runs it: forward, eq. sft-loss with the frozen decoder, backward, global clip, AdamW,
/// EMA. For timing, and for checking one device against another.
pub struct SyntheticUpdates {
    /// Always `Some` between calls; taken by value for the optimizer step.
    net: Option<PolicyNet>,
    objective: SftObjective,
    optim: burn::optim::ModuleOptimizer,
    ema: super::params::NamedValues,
    host: HostBatch,
    shape: PolicyShape,
    config: SftConfig,
    device: Device,
}

impl SyntheticUpdates {
    /// A network of `shape` from `seed` on `device` (autodiff is added here), and its batch.
    pub fn new(
        shape: &PolicyShape,
        config: &SftConfig,
        space: ActionSpace,
        norm: &Normalization,
        codec: Option<&ActionCodec>,
        device: &Device,
        seed: u64,
    ) -> Self {
        let device = device.clone().autodiff();
        let net = PolicyNet::init(shape, seed, &device);
        let ema = read_values(&net);
        let host = HostBatch::random(shape, config.batch_size, &mut Init::new(seed.wrapping_add(1)));
        SyntheticUpdates {
            net: Some(net),
            objective: SftObjective::new(space, config, norm, codec, &device),
            optim: super::train::optimizer(config),
            ema,
            host,
            shape: shape.clone(),
            config: config.clone(),
            device,
        }
    }

    /// One update at learning rate `lr`; returns the loss it stepped on.
    pub fn run(&mut self, lr: f64) -> anyhow::Result<f64> {
        let model = self.net.take().ok_or_else(|| anyhow::anyhow!("lost the network"))?;
        let (h, a) = (self.shape.horizon, self.shape.action_dim);
        let v = self.host.velocity(&model, &self.shape, &self.device);
        let (total, _, _) = self.objective.loss(v, &BatchTensors::new(&self.host, h, a, &self.device));
        let loss = total.clone().into_data().try_to_vec::<f32>().map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let mut grads = GradientsParams::from_grads(total.backward(), &model);
        clip_global_norm(&model, &mut grads, self.config.grad_clip_norm);
        let model = self.optim.step(lr, model, grads);
        ema_update(&mut self.ema, &read_values(&model), self.config.ema_decay);
        self.net = Some(model);
        Ok(loss.first().copied().map_or(f64::NAN, f64::from))
    }

    /// The network's weights on the host (name to shape and values).
    pub fn weights(&self) -> super::params::NamedValues {
        self.net.as_ref().map(read_values).unwrap_or_default()
    }

    pub fn parameters(&self) -> usize {
        self.weights().values().map(|(_, v)| v.len()).sum()
    }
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
