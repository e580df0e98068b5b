//! Training the policy (paper Step 2, Table sft-schedule): minibatches drawn uniformly over the
//! chunk starts of the training demonstrations (or, for a DAgger round, `alpha_new` of each from
//! the round's new corrections), AdamW with warm-up and cosine decay, the global-norm clip, and
//! the EMA of the weights, which is what gets saved and validated.

use super::card::{DataInfo, PolicyCard, TrainingInfo};
use super::data::DemoSet;
use super::loss::{BatchTensors, LossParts, SftObjective, parts};
use super::net::{PolicyNet, PolicyShape};
use super::params::{NamedValues, clip_global_norm, ema_update, read_values, write_values};
use super::policy::TrainedPolicy;
use super::samples::{ActionSpace, Normalization, Samples, assemble};
use crate::codec::ActionCodec;
use crate::codec::init::Init;
use crate::config::SftConfig;
use burn::optim::{AdamWConfig, GradientsParams};
use burn::tensor::Device;
use std::time::Instant;

/// Validation chunks scored at each evaluation (evenly spaced over the held-out demonstrations).
const VAL_CHUNKS: usize = 256;

/// A DAgger round's mix: which demonstrations are the round's new corrections, and the share of
/// every minibatch drawn from them.
#[derive(Clone, Debug)]
pub struct RoundMix {
    pub round: u32,
    pub new_demos: Vec<usize>,
    pub alpha_new: f64,
}

/// What to train.
pub struct SftRun<'a> {
    pub demos: &'a DemoSet,
    pub space: ActionSpace,
    pub codec: Option<&'a ActionCodec>,
    pub config: SftConfig,
    pub horizon: usize,
    /// Where the network trains (`compute::open`); the saved weights are host values either way.
    pub device: Device,
    pub mix: Option<RoundMix>,
}

/// What a run reports while it runs.
#[derive(Clone, Debug)]
pub struct SftProgress {
    pub step: usize,
    pub steps: usize,
    pub loss: LossParts,
    pub learning_rate: f64,
    pub grad_norm: f64,
    pub val_loss: Option<f64>,
    pub elapsed_s: f64,
    pub eta_s: f64,
}

/// AdamW with Table sft-schedule's betas, epsilon and weight decay (the policy and its readout).
pub(crate) fn optimizer(config: &SftConfig) -> burn::optim::ModuleOptimizer {
    AdamWConfig::new()
        .with_beta_1(config.adam_beta1 as f32)
        .with_beta_2(config.adam_beta2 as f32)
        .with_epsilon(config.adam_epsilon as f32)
        .with_weight_decay(config.weight_decay as f32)
        .init()
}

/// One minibatch of chunk indices: uniform over `train`, or for a DAgger round `alpha_new` of
/// them (in expectation) from the round's new corrections and the rest from the prior data.
pub(crate) fn draw_chunks(
    train: &[usize],
    new: &[usize],
    old: &[usize],
    mix: Option<&RoundMix>,
    n: usize,
    rng: &mut Init,
) -> Vec<usize> {
    (0..n)
        .map(|_| match mix {
            Some(mix) if !new.is_empty() && !old.is_empty() => {
                let pool = if rng.range(0.0, 1.0) < mix.alpha_new { new } else { old };
                pool[rng.index(pool.len())]
            }
            _ => train[rng.index(train.len())],
        })
        .collect()
}

/// Indices of `samples.index` whose demonstration is in `demos` (sorted indices).
fn chunks_of(samples: &Samples<'_>, demos: &[usize]) -> Vec<usize> {
    (0..samples.index.len()).filter(|&i| demos.binary_search(&samples.index[i].0).is_ok()).collect()
}

/// The validation loss of `weights` on `chunks` (fixed noise, no augmentation).
struct Validation<'a> {
    samples: &'a Samples<'a>,
    chunks: Vec<usize>,
    objective: SftObjective,
    device: Device,
}

impl Validation<'_> {
    fn loss(
        &self,
        run: &SftRun<'_>,
        shape: &PolicyShape,
        norm: &Normalization,
        weights: &NamedValues,
    ) -> anyhow::Result<f64> {
        let net = write_values(PolicyNet::init(shape, 0, &self.device), weights).map_err(anyhow::Error::msg)?;
        let mut rng = Init::new(run.config.train_seed ^ 0x5eed);
        let (mut sum, mut n) = (0.0, 0usize);
        for batch in self.chunks.chunks(run.config.batch_size) {
            let host = assemble(self.samples, batch, &run.demos.cameras, &run.config, norm, run.codec, false, &mut rng);
            let v = host.velocity(&net, shape, &self.device);
            let (total, flow, decoded) =
                self.objective.loss(v, &BatchTensors::new(&host, shape.horizon, shape.action_dim, &self.device));
            sum += parts(&total, &flow, &decoded).total * batch.len() as f64;
            n += batch.len();
        }
        Ok(sum / n.max(1) as f64)
    }
}

/// Train a policy; `progress` is called after every update.
pub fn train_policy(
    run: &SftRun<'_>,
    mut progress: impl FnMut(&SftProgress),
) -> anyhow::Result<(TrainedPolicy, NamedValues)> {
    let config = &run.config;
    crate::codec::train::keep_freed_memory();
    let demos = &run.demos.demos;
    let split = crate::codec::data::split_episodes(demos.len(), config.val_fraction, config.split_seed)?;
    let samples = Samples::new(demos, run.space, run.horizon, run.codec)?;
    let norm = samples.normalization(&split.train);
    let train = chunks_of(&samples, &split.train);
    anyhow::ensure!(!train.is_empty(), "the training split has no full-horizon chunk");
    let (pool_new, pool_old) = match &run.mix {
        Some(mix) => {
            let new: Vec<usize> = split.train.iter().copied().filter(|d| mix.new_demos.contains(d)).collect();
            let old: Vec<usize> = split.train.iter().copied().filter(|d| !mix.new_demos.contains(d)).collect();
            (chunks_of(&samples, &new), chunks_of(&samples, &old))
        }
        None => (Vec::new(), Vec::new()),
    };
    let val_all = chunks_of(&samples, &split.val);
    let val_chunks =
        crate::codec::train::evenly_spaced(val_all.len(), VAL_CHUNKS).into_iter().map(|i| val_all[i]).collect();
    let shape = PolicyShape::new(config, run.demos.cameras.clone(), run.space.width(), run.horizon);
    shape.validate().map_err(anyhow::Error::msg)?;
    let device = run.device.clone();
    let ad = device.clone().autodiff();
    let mut net = PolicyNet::init(&shape, config.train_seed, &ad);
    let objective = SftObjective::new(run.space, config, &norm, run.codec, &ad);
    let validation = Validation {
        samples: &samples,
        chunks: val_chunks,
        objective: SftObjective::new(run.space, config, &norm, run.codec, &device),
        device: device.clone(),
    };
    let mut optim = optimizer(config);
    let mut ema = read_values(&net);
    let mut rng = Init::new(config.train_seed.wrapping_add(1));
    let started = Instant::now();
    let (mut train_curve, mut val_curve) = (Vec::new(), Vec::new());
    let (mut since_sum, mut since_n, mut last) = (0.0, 0usize, LossParts::default());
    for step in 0..config.steps {
        let chunks = draw_chunks(&train, &pool_new, &pool_old, run.mix.as_ref(), config.batch_size, &mut rng);
        let host = assemble(&samples, &chunks, &run.demos.cameras, config, &norm, run.codec, true, &mut rng);
        let v = host.velocity(&net, &shape, &ad);
        let (total, flow, decoded) = objective.loss(v, &BatchTensors::new(&host, shape.horizon, shape.action_dim, &ad));
        last = parts(&total, &flow, &decoded);
        anyhow::ensure!(last.total.is_finite(), "the loss became non-finite at step {step} ({last:?})");
        let mut grads = GradientsParams::from_grads(total.backward(), &net);
        let grad_norm = clip_global_norm(&net, &mut grads, config.grad_clip_norm);
        let lr = config.learning_rate_at(step);
        net = optim.step(lr, net, grads);
        ema_update(&mut ema, &read_values(&net), config.ema_decay);
        since_sum += last.total;
        since_n += 1;
        let done = step + 1;
        let val_loss = if done % config.eval_every == 0 || done == config.steps {
            train_curve.push((done, since_sum / since_n as f64));
            (since_sum, since_n) = (0.0, 0);
            let v = validation.loss(run, &shape, &norm, &ema)?;
            val_curve.push((done, v));
            Some(v)
        } else {
            None
        };
        let elapsed_s = started.elapsed().as_secs_f64();
        progress(&SftProgress {
            step: done,
            steps: config.steps,
            loss: last,
            learning_rate: lr,
            grad_norm,
            val_loss,
            elapsed_s,
            eta_s: elapsed_s / done as f64 * (config.steps - done) as f64,
        });
    }
    let episodes: Vec<crate::codec::Episode> = demos.iter().map(|d| d.episode()).collect();
    let data = DataInfo {
        episode_files: run.demos.files.len(),
        demonstrations: demos.len(),
        train_demonstrations: split.train.len(),
        chunks: samples.index.len(),
        data_hash: crate::codec::data::data_hash(&episodes),
        dagger_round: run.mix.as_ref().map(|m| m.round),
        alpha_new: run.mix.as_ref().map(|m| m.alpha_new),
    };
    let training = TrainingInfo {
        steps: config.steps,
        seed: config.train_seed,
        threads: rayon::current_num_threads(),
        elapsed_s: started.elapsed().as_secs_f64(),
        final_loss: last.total,
        val_curve,
        train_curve,
        config: config.clone(),
    };
    let codec_id = match run.space {
        ActionSpace::Latent => run.codec.map(|c| c.card.codec_id()).unwrap_or_default(),
        ActionSpace::Raw => String::new(),
    };
    let card = PolicyCard::new(shape.clone(), run.space, norm, codec_id, data, training);
    let net = write_values(PolicyNet::init(&shape, 0, &device), &ema).map_err(anyhow::Error::msg)?;
    Ok((TrainedPolicy::from_parts(card, net, device), ema))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_round_draws_alpha_new_of_each_batch_from_its_new_corrections() {
        let (new, old): (Vec<usize>, Vec<usize>) = ((0..10).collect(), (10..1000).collect());
        let train: Vec<usize> = (0..1000).collect();
        let mix = RoundMix { round: 2, new_demos: Vec::new(), alpha_new: 0.5 };
        let drawn = draw_chunks(&train, &new, &old, Some(&mix), 20_000, &mut Init::new(3));
        let share = drawn.iter().filter(|c| **c < 10).count() as f64 / drawn.len() as f64;
        // 1% of the data, half of every batch.
        assert!((share - 0.5).abs() < 0.02, "{share}");
        let uniform = draw_chunks(&train, &new, &old, None, 20_000, &mut Init::new(3));
        let share = uniform.iter().filter(|c| **c < 10).count() as f64 / uniform.len() as f64;
        assert!(share < 0.03, "{share}");
    }
}
