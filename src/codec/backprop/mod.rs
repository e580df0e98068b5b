//! The codec's training step on the CPU with hand-written gradients: the same nets, loss and
//! AdamW as the burn path of [`super::train::Trainer`], as loops around `gemm`.
//!
//! Why: on burn's CPU backend a step took 4.1 times PyTorch's time at batch 256 and 1.8 times at
//! 4096 (bench/README.md). A profile put a fifth of it in allocating and copying every op's
//! output and most of the rest in many small dispatched ops. Here every layer's forward keeps
//! only what its backward reads, elementwise work is fused into the loops around the matrix
//! products, and the batch runs as fixed shards of [`SHARD_WINDOWS`], one per core at a time.
//! Their gradients are added in shard order, so the weights are the same at any thread count.
//! A GPU still trains through burn; a test pins this path to burn's gradients.

mod attention;
mod net;
mod objective;
mod ops;

use super::CodecError;
use super::data::StepBatch;
use super::vae::{Architecture, HandVae, LOGVAR_RANGE};
use crate::config::CodecConfig;
use crate::layout::HAND_DOF;
use burn::tensor::Device;
use net::Net;
use objective::Objective;
use rayon::prelude::*;

/// Windows per shard: large enough that the matrix products run near the kernels' speed, small
/// enough that the two cores get several shards of a batch of 256.
pub(crate) const SHARD_WINDOWS: usize = 64;
/// burn's `AdamWConfig` default betas, which the codec has always trained with, and its epsilon
/// (the burn path sets the same).
const BETA_1: f32 = 0.9;
const BETA_2: f32 = 0.999;
pub(crate) const ADAM_EPSILON: f32 = 1e-8;

/// What the weights of a CPU run depend on besides data, settings and seeds (the model card's
/// `backend`): this path, the gemm kernels and the CPU features they dispatch on.
pub(crate) fn describe() -> String {
    format!("dexloop codec::backprop (gemm 0.19, shards of {SHARD_WINDOWS}) on {}", crate::compute::cpu_features())
}

/// One hand's weights, optimizer state and loss.
pub(crate) struct CpuTrainer {
    encoder: Net,
    decoder: Net,
    /// First and second moments of every weight tensor, encoder then decoder.
    moments: Vec<(Vec<f32>, Vec<f32>)>,
    steps: i32,
    weight_decay: f64,
    objective: Objective,
    arch: Architecture,
}

/// The gradients and loss sums of one shard (or of several, added up).
struct ShardResult {
    encoder: Net,
    decoder: Net,
    recon: f64,
    kl: f64,
}

impl CpuTrainer {
    /// Start from `vae`'s weights.
    pub(crate) fn new(vae: &HandVae, arch: &Architecture, config: &CodecConfig) -> Result<Self, CodecError> {
        let mut trainer = CpuTrainer {
            encoder: Net::from_burn(&vae.encoder)?,
            decoder: Net::from_burn(&vae.decoder)?,
            moments: Vec::new(),
            steps: 0,
            weight_decay: config.weight_decay,
            objective: Objective::new(config),
            arch: *arch,
        };
        let sizes: Vec<usize> =
            trainer.encoder.tensors_mut().into_iter().chain(trainer.decoder.tensors_mut()).map(|t| t.len()).collect();
        trainer.moments = sizes.into_iter().map(|n| (vec![0.0; n], vec![0.0; n])).collect();
        Ok(trainer)
    }

    /// The current weights as a burn model on `device`.
    pub(crate) fn snapshot(&self, device: &Device) -> HandVae {
        HandVae { encoder: self.encoder.to_burn(device), decoder: self.decoder.to_burn(device) }
    }

    /// One AdamW update on `batch`; returns the batch-mean reconstruction loss and KL.
    pub(crate) fn step(&mut self, batch: StepBatch, lr: f64, kl_beta: f64) -> Result<(f64, f64), CodecError> {
        let mut grads = self.gradients(batch, kl_beta)?;
        self.adamw(&mut grads, lr);
        Ok((grads.recon, grads.kl))
    }

    /// The batch loss's gradients and loss sums, shard by shard, added in shard order.
    fn gradients(&self, batch: StepBatch, kl_beta: f64) -> Result<ShardResult, CodecError> {
        let StepBatch { x, q0, eps, windows: b } = batch;
        let (h, l) = (self.arch.horizon, self.arch.latent_dim);
        if x.len() < b * h * HAND_DOF || q0.len() < b * HAND_DOF || eps.len() < b * h * l {
            return Err(CodecError::Data(format!("a batch of {b} needs {b} windows, noise and q0")));
        }
        let starts: Vec<usize> = (0..b).step_by(SHARD_WINDOWS).collect();
        let mut total: Option<ShardResult> = None;
        for group in starts.chunks(rayon::current_num_threads().max(1)) {
            let parts: Vec<ShardResult> = group
                .par_iter()
                .map(|&start| {
                    let s = SHARD_WINDOWS.min(b - start);
                    let (xs, qs, es) = (start * h * HAND_DOF, start * HAND_DOF, start * h * l);
                    let x = &x[xs..xs + s * h * HAND_DOF];
                    let q0 = &q0[qs..qs + s * HAND_DOF];
                    let eps = &eps[es..es + s * h * l];
                    self.shard(x, q0, eps, s, b, kl_beta)
                })
                .collect();
            // In shard order, whatever the number of threads.
            for part in parts {
                total = Some(match total {
                    None => part,
                    Some(mut sum) => {
                        sum.add(part);
                        sum
                    }
                });
            }
        }
        total.ok_or_else(|| CodecError::Data("a training step needs at least one window".into()))
    }

    /// Forward and backward of `s` windows of a batch of `batch`, loss terms scaled as batch means.
    fn shard(&self, x: &[f32], q0: &[f32], eps: &[f32], s: usize, batch: usize, kl_beta: f64) -> ShardResult {
        let (h, l) = (self.arch.horizon, self.arch.latent_dim);
        let (posterior, encoder_tape) = self.encoder.forward(x, q0, s);
        let rows = s * h;
        let (mut z, mut sigma) = (vec![0.0f32; rows * l], vec![0.0f32; rows * l]);
        for r in 0..rows {
            let (mu, raw) = posterior[r * 2 * l..(r + 1) * 2 * l].split_at(l);
            for i in 0..l {
                sigma[r * l + i] = (0.5 * raw[i].clamp(LOGVAR_RANGE.0 as f32, LOGVAR_RANGE.1 as f32)).exp();
                z[r * l + i] = mu[i] + sigma[r * l + i] * eps[r * l + i];
            }
        }
        let (pred, decoder_tape) = self.decoder.forward(&z, q0, s);
        let (recon, dpred) = self.objective.reconstruction(&pred, x, s, h, batch);
        let mut grads =
            ShardResult { encoder: self.encoder.zeros_like(), decoder: self.decoder.zeros_like(), recon, kl: 0.0 };
        let dz = self.decoder.backward(&decoder_tape, &dpred, &mut grads.decoder, true).unwrap_or_default();
        // KL summed over latent dims, averaged over batch and frames; its weight is kl_beta.
        let per_frame = 1.0 / (batch * h) as f32;
        let beta = kl_beta as f32;
        let mut dposterior = vec![0.0f32; rows * 2 * l];
        let mut kl = 0.0f64;
        for r in 0..rows {
            let (mu, raw) = posterior[r * 2 * l..(r + 1) * 2 * l].split_at(l);
            let (dmu, draw) = dposterior[r * 2 * l..(r + 1) * 2 * l].split_at_mut(l);
            for i in 0..l {
                let logvar = raw[i].clamp(LOGVAR_RANGE.0 as f32, LOGVAR_RANGE.1 as f32);
                let (sd, var) = (sigma[r * l + i], logvar.exp());
                kl += f64::from(0.5 * (mu[i] * mu[i] + var - logvar - 1.0) * per_frame);
                let g = dz.get(r * l + i).copied().unwrap_or(0.0);
                dmu[i] = g + beta * mu[i] * per_frame;
                let inside = (LOGVAR_RANGE.0 as f32..=LOGVAR_RANGE.1 as f32).contains(&raw[i]);
                draw[i] =
                    if inside { g * eps[r * l + i] * 0.5 * sd + beta * 0.5 * (var - 1.0) * per_frame } else { 0.0 };
            }
        }
        grads.kl = kl;
        self.encoder.backward(&encoder_tape, &dposterior, &mut grads.encoder, false);
        grads
    }

    /// AdamW with burn's arithmetic: bias-corrected moments, then the decoupled decay.
    fn adamw(&mut self, grads: &mut ShardResult, lr: f64) {
        self.steps += 1;
        let (c1, c2) = (1.0 - BETA_1.powi(self.steps), 1.0 - BETA_2.powi(self.steps));
        let keep = (1.0 - lr * self.weight_decay) as f32;
        let lr = lr as f32;
        let first = self.steps == 1;
        let mut weights = self.encoder.tensors_mut();
        weights.extend(self.decoder.tensors_mut());
        let mut gradients = grads.encoder.tensors_mut();
        gradients.extend(grads.decoder.tensors_mut());
        for ((w, g), (m, v)) in weights.into_iter().zip(gradients).zip(&mut self.moments) {
            for (((w, &g), m), v) in w.iter_mut().zip(g.iter()).zip(m.iter_mut()).zip(v.iter_mut()) {
                (*m, *v) = if first {
                    (g * (1.0 - BETA_1), g * g * (1.0 - BETA_2))
                } else {
                    (*m * BETA_1 + g * (1.0 - BETA_1), *v * BETA_2 + g * g * (1.0 - BETA_2))
                };
                let delta = (*m / c1) / ((*v / c2).sqrt() + ADAM_EPSILON);
                *w = *w * keep - delta * lr;
            }
        }
    }
}

impl ShardResult {
    fn add(&mut self, other: ShardResult) {
        let (mut a, mut b) = (other.encoder, other.decoder);
        let mine = self.encoder.tensors_mut().into_iter().chain(self.decoder.tensors_mut());
        for (sum, part) in mine.zip(a.tensors_mut().into_iter().chain(b.tensors_mut())) {
            ops::add_into(sum, part);
        }
        self.recon += other.recon;
        self.kl += other.kl;
    }
}

#[cfg(test)]
mod tests;
