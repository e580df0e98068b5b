//! Training one hand's codec (paper appendix "Hand-action codec"): AdamW with cosine decay,
//! the weighted multi-difference Huber loss, the delayed KL ramp, and the checkpoint with the
//! lowest validation MAE in degrees. The device is a parameter so the same code runs on a GPU
//! backend of burn.

use super::CodecError;
use super::backprop::CpuTrainer;
use super::data::{HandWindows, Standardizer, StepBatch};
use super::hand::HandCodec;
use super::init::Init;
use super::loss::{CodecLoss, vae_losses};
use super::metrics::{mae_per_joint_deg, pooled};
use super::model::{tensor1, tensor2, tensor3};
use super::vae::{Architecture, HandVae};
use crate::config::CodecConfig;
use crate::layout::{HAND_DOF, Side};
use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsAccumulator, GradientsParams};
use burn::tensor::{Device, Tensor};
use std::time::Instant;

/// Windows scored at each checkpoint decision (evenly spaced over the validation set).
pub(crate) const CHECKPOINT_VAL_WINDOWS: usize = 2048;
/// Windows encoded to measure the latent envelope.
const ENVELOPE_WINDOWS: usize = 4096;

/// Keep freed memory in the process instead of returning it to the OS. burn's CPU backend
/// allocates a fresh buffer for every op of every step; with glibc's defaults the large ones are
/// unmapped on free and page-faulted in again on the next step (a third of a step's time,
/// measured). Process-wide and idempotent; call it before training.
pub fn keep_freed_memory() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // SAFETY: mallopt only changes allocator tuning parameters; it is thread-safe in glibc.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
            libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
            libc::mallopt(libc::M_TOP_PAD, 64 << 20);
        }
    });
}

/// What a training run reports while it runs.
#[derive(Clone, Debug, PartialEq)]
pub struct Progress {
    pub side: Side,
    /// Steps done.
    pub step: usize,
    pub steps: usize,
    /// Last step's total loss, reconstruction part and KL (unweighted).
    pub loss: f64,
    pub recon: f64,
    pub kl: f64,
    pub kl_beta: f64,
    pub learning_rate: f64,
    /// Validation MAE (deg) if this step was a checkpoint decision.
    pub val_mae_deg: Option<f64>,
    pub best_val_mae_deg: Option<f64>,
    pub elapsed_s: f64,
    pub eta_s: f64,
}

/// The knobs of one run that are not in [`CodecConfig`].
#[derive(Clone, Debug)]
pub struct TrainRun {
    pub side: Side,
    pub arch: Architecture,
    pub steps: usize,
    pub batch_size: usize,
    pub device: Device,
}

/// A trained hand and how it got there.
pub struct TrainedHand {
    pub codec: HandCodec,
    /// Validation MAE per joint (deg) of the kept checkpoint, on every validation window.
    pub val_mae_deg: Vec<f64>,
    pub best_step: usize,
    /// (step, pooled validation MAE) at every checkpoint decision.
    pub history: Vec<(usize, f64)>,
    pub seconds: f64,
}

fn scalar(t: Tensor<1>) -> Result<f64, CodecError> {
    let v = t.into_data().try_to_vec::<f32>().map_err(|e| CodecError::Backend(format!("{e:?}")))?;
    Ok(f64::from(v.first().copied().unwrap_or(f32::NAN)))
}

pub(crate) fn evenly_spaced(n: usize, max: usize) -> Vec<usize> {
    if n <= max { (0..n).collect() } else { (0..max).map(|i| i * n / max).collect() }
}

/// Percentile `p` (0..100) of |values| per column of a `.. x width` matrix, floored at `min`.
pub(crate) fn abs_percentile(values: &[f32], width: usize, p: f64, min: f32) -> Vec<f32> {
    (0..width)
        .map(|c| {
            let mut col: Vec<f32> = values.chunks_exact(width).map(|r| r[c].abs()).collect();
            col.sort_by(f32::total_cmp);
            if col.is_empty() {
                return min;
            }
            let rank = ((p / 100.0) * col.len() as f64).ceil() as usize;
            col[rank.clamp(1, col.len()) - 1].max(min)
        })
        .collect()
}

/// One hand's model, optimizer and loss: a single [`Trainer::step`] is one optimizer update.
/// On the CPU it runs the hand-written gradients of [`super::backprop`]; on a GPU, burn's autodiff.
pub struct Trainer {
    engine: Engine,
    device: Device,
}

enum Engine {
    Cpu(Box<CpuTrainer>),
    Burn(BurnTrainer),
}

/// The burn autodiff path (any device).
struct BurnTrainer {
    /// Always `Some` between calls; taken by value for the optimizer step.
    model: Option<HandVae>,
    optim: burn::optim::ModuleOptimizer,
    loss_fn: CodecLoss,
    micro_batch: usize,
    arch: Architecture,
    /// The autodiff device.
    device: Device,
}

impl Trainer {
    /// Fresh weights from `seed` on `device`: the CPU path on burn's CPU device, burn's autodiff
    /// on any other.
    pub fn new(arch: &Architecture, config: &CodecConfig, seed: u64, device: &Device) -> Self {
        if *device == Device::flex()
            && let Ok(cpu) = CpuTrainer::new(&HandVae::init(arch, seed, device), arch, config)
        {
            return Trainer { engine: Engine::Cpu(Box::new(cpu)), device: device.clone() };
        }
        Trainer::on_burn(arch, config, seed, device)
    }

    /// Fresh weights from `seed`, trained through burn's autodiff even on the CPU (the reference
    /// the CPU path is checked and timed against).
    pub fn on_burn(arch: &Architecture, config: &CodecConfig, seed: u64, device: &Device) -> Self {
        let device = device.clone().autodiff();
        let burn = BurnTrainer {
            model: Some(HandVae::init(arch, seed, &device)),
            optim: AdamWConfig::new()
                .with_weight_decay(config.weight_decay as f32)
                .with_epsilon(super::backprop::ADAM_EPSILON)
                .init(),
            loss_fn: CodecLoss::new(config, &device),
            micro_batch: config.micro_batch.max(1),
            arch: *arch,
            device: device.clone(),
        };
        Trainer { engine: Engine::Burn(burn), device }
    }

    /// The current weights, for inference.
    pub fn snapshot(&self) -> Result<HandVae, CodecError> {
        match &self.engine {
            Engine::Cpu(cpu) => Ok(cpu.snapshot(&self.device)),
            Engine::Burn(burn) => {
                Ok(burn.model.as_ref().ok_or_else(|| CodecError::Backend("trainer lost its model".into()))?.valid())
            }
        }
    }

    /// One update on `batch`. Returns the (lazy) batch-mean reconstruction loss and KL.
    pub fn step(&mut self, batch: StepBatch, lr: f64, kl_beta: f64) -> Result<(Tensor<1>, Tensor<1>), CodecError> {
        match &mut self.engine {
            Engine::Cpu(cpu) => {
                let (recon, kl) = cpu.step(batch, lr, kl_beta)?;
                Ok((tensor1(vec![recon as f32], &self.device), tensor1(vec![kl as f32], &self.device)))
            }
            Engine::Burn(burn) => burn.step(batch, lr, kl_beta),
        }
    }
}

impl BurnTrainer {
    /// A batch larger than `codec.micro_batch` runs as several passes whose gradients, each
    /// weighted by its share of the batch (the losses are batch means), add up before the one
    /// update.
    fn step(&mut self, batch: StepBatch, lr: f64, kl_beta: f64) -> Result<(Tensor<1>, Tensor<1>), CodecError> {
        let StepBatch { x, q0, eps, windows: b } = batch;
        let (h, l, device) = (self.arch.horizon, self.arch.latent_dim, &self.device.clone());
        let model = self.model.take().ok_or_else(|| CodecError::Backend("trainer lost its model".into()))?;
        let micro = self.micro_batch.clamp(1, b.max(1));
        let mut accumulated = GradientsAccumulator::new();
        let mut totals: Option<(Tensor<1>, Tensor<1>)> = None;
        for start in (0..b).step_by(micro) {
            let m = micro.min(b - start);
            let part = |v: &[f32], width: usize| v.get(start * width..(start + m) * width).map(<[f32]>::to_vec);
            let missing = || CodecError::Data(format!("a batch of {b} needs {b} windows, noise and q0"));
            let xs = tensor3(part(x, h * HAND_DOF).ok_or_else(missing)?, [m, h, HAND_DOF], device);
            let qs = tensor2(part(q0, HAND_DOF).ok_or_else(missing)?, [m, HAND_DOF], device);
            let es = tensor3(part(eps, h * l).ok_or_else(missing)?, [m, h, l], device);
            let (recon, kl) = vae_losses(&model, &self.loss_fn, xs, qs, es);
            let mut loss = recon.clone() + kl.clone().mul_scalar(kl_beta);
            let (mut recon, mut kl) = (recon.detach(), kl.detach());
            if m < b {
                // A share of the batch: its mean counts for m / b of the batch's.
                let share = m as f64 / b as f64;
                loss = loss.mul_scalar(share);
                (recon, kl) = (recon.mul_scalar(share), kl.mul_scalar(share));
            }
            accumulated.accumulate(&model, GradientsParams::from_grads(loss.backward(), &model));
            totals = Some(match totals {
                None => (recon, kl),
                Some((r, k)) => (r + recon, k + kl),
            });
        }
        let (recon, kl) = totals.ok_or_else(|| CodecError::Data("a training step needs at least one window".into()))?;
        self.model = Some(self.optim.step(lr, model, accumulated.grads()));
        Ok((recon, kl))
    }
}

/// Train one hand on `train`, choosing the checkpoint on `val`.
pub fn train_hand(
    run: &TrainRun,
    config: &CodecConfig,
    train: &HandWindows,
    val: &HandWindows,
    on_progress: &mut dyn FnMut(&Progress),
) -> Result<TrainedHand, CodecError> {
    keep_freed_memory();
    let started = Instant::now();
    let arch = run.arch;
    let (h, l) = (arch.horizon, arch.latent_dim);
    if train.horizon != h || val.horizon != h {
        return Err(CodecError::Data(format!("windows have horizon {}, the codec {h}", train.horizon)));
    }
    if val.is_empty() {
        return Err(CodecError::Data("no validation windows (episodes shorter than the horizon?)".into()));
    }
    let stats = Standardizer::fit(train)?;
    let mut xa = train.actions.clone();
    stats.normalize_actions(&mut xa);
    let mut xq = train.q0.clone();
    stats.normalize_q0(&mut xq);
    let n = train.len();
    let seed = config.train_seed.wrapping_add(run.side.index() as u64 * 7919).wrapping_add(l as u64 * 104_729);
    let mut trainer = Trainer::new(&arch, config, seed, &run.device);
    let mut rng = Init::new(seed ^ 0xba7c_4e5);
    let val_pick = val.select(&evenly_spaced(val.len(), CHECKPOINT_VAL_WINDOWS));
    let b = run.batch_size.max(1);
    let chunk = h * HAND_DOF;
    let mut best: Option<(f64, usize, HandVae)> = None;
    let mut history = Vec::new();
    let mut bx = vec![0.0f32; b * chunk];
    let mut bq = vec![0.0f32; b * HAND_DOF];
    for step in 0..run.steps {
        for i in 0..b {
            let k = rng.index(n);
            bx[i * chunk..(i + 1) * chunk].copy_from_slice(&xa[k * chunk..(k + 1) * chunk]);
            bq[i * HAND_DOF..(i + 1) * HAND_DOF].copy_from_slice(&xq[k * HAND_DOF..(k + 1) * HAND_DOF]);
        }
        let eps = rng.normal(b * h * l);
        let beta = config.kl_beta(step);
        let lr = config.learning_rate_at(step, run.steps);
        let (recon, kl) = trainer.step(StepBatch { x: &bx, q0: &bq, eps: &eps, windows: b }, lr, beta)?;
        let done = step + 1;
        let decide = done % config.eval_every == 0 || done == run.steps;
        let report = decide || done % 10 == 0 || done == 1;
        if !report {
            continue;
        }
        let (recon_v, kl_v) = (scalar(recon)?, scalar(kl)?);
        if !recon_v.is_finite() {
            return Err(CodecError::Data(format!("{} hand: loss diverged at step {done}", run.side.name())));
        }
        let mut val_mae = None;
        if decide {
            let snapshot = trainer.snapshot()?;
            let codec = HandCodec::new(run.side, arch, snapshot, stats.clone(), vec![f32::MAX; l])?;
            let mae = pooled(&mae_per_joint_deg(&codec.reconstruct(&val_pick)?, &val_pick.actions));
            history.push((done, mae));
            val_mae = Some(mae);
            if best.as_ref().is_none_or(|(m, _, _)| mae < *m) {
                best = Some((mae, done, codec.vae));
            }
        }
        let elapsed_s = started.elapsed().as_secs_f64();
        on_progress(&Progress {
            side: run.side,
            step: done,
            steps: run.steps,
            loss: recon_v + beta * kl_v,
            recon: recon_v,
            kl: kl_v,
            kl_beta: beta,
            learning_rate: lr,
            val_mae_deg: val_mae,
            best_val_mae_deg: best.as_ref().map(|b| b.0),
            elapsed_s,
            eta_s: elapsed_s / done as f64 * (run.steps - done) as f64,
        });
    }
    let (_, best_step, vae) = best.ok_or_else(|| CodecError::Data("training ran no steps".into()))?;
    let mut codec = HandCodec::new(run.side, arch, vae, stats, vec![f32::MAX; l])?;
    let env_pick = train.select(&evenly_spaced(train.len(), ENVELOPE_WINDOWS));
    let mu = codec.encode(&env_pick.q0, &env_pick.actions)?;
    codec.envelope = abs_percentile(&mu, l, config.envelope_percentile, 1e-3);
    let val_mae_deg = mae_per_joint_deg(&codec.reconstruct(val)?, &val.actions);
    Ok(TrainedHand { codec, val_mae_deg, best_step, history, seconds: started.elapsed().as_secs_f64() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_micro_batched_step_is_the_one_pass_step_to_rounding_and_repeats_exactly() {
        let config = CodecConfig { d_model: 16, layers: 1, heads: 2, ..Default::default() };
        let (horizon, b) = (8, 32);
        let arch = Architecture::from_config(&config, horizon);
        let device = Device::flex();
        let mut rng = Init::new(5);
        let x = rng.normal(b * horizon * HAND_DOF);
        let q = rng.normal(b * HAND_DOF);
        let eps = rng.normal(b * horizon * arch.latent_dim);
        let trained_mu = |micro_batch: usize| {
            let mut trainer = Trainer::on_burn(&arch, &CodecConfig { micro_batch, ..config.clone() }, 1, &device);
            for _ in 0..3 {
                trainer.step(StepBatch { x: &x, q0: &q, eps: &eps, windows: b }, 1e-2, 1e-3).unwrap();
            }
            let model = trainer.snapshot().unwrap();
            let xs = tensor3(x.clone(), [b, horizon, HAND_DOF], &device);
            let (mu, _) = model.encode(xs, tensor2(q.clone(), [b, HAND_DOF], &device));
            mu.into_data().try_to_vec::<f32>().unwrap()
        };
        let whole = trained_mu(b);
        let parts = trained_mu(8);
        assert_eq!(parts, trained_mu(8), "four passes in a fixed order give the same weights every time");
        let moved = whole.iter().zip(&trained_mu(usize::MAX)).map(|(a, c)| (a - c).abs()).fold(0.0f32, f32::max);
        assert_eq!(moved, 0.0, "a micro batch at or above the batch is one pass");
        let diff = whole.iter().zip(&parts).map(|(a, c)| (a - c).abs()).fold(0.0f32, f32::max);
        let scale = whole.iter().map(|v| v.abs()).fold(0.0f32, f32::max);
        assert!(diff <= 1e-4 * scale.max(1.0), "accumulated {diff} from the one-pass step (scale {scale})");
    }

    #[test]
    fn percentile_envelope_per_column() {
        let v: Vec<f32> = (0..200).flat_map(|i| [i as f32, -(i as f32) * 2.0]).collect();
        let env = abs_percentile(&v, 2, 99.5, 1e-3);
        assert_eq!(env, vec![198.0, 396.0]);
        assert_eq!(abs_percentile(&[0.0, 0.0], 2, 99.5, 1e-3), vec![1e-3, 1e-3]);
    }
}
