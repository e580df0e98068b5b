//! Supervised fine-tuning of the station's own latent-action policy (paper Step 2, eq. sft-loss and
//! Table sft-schedule). The objective, flow time, optimiser and data settings default to the
//! paper's values; the network sizes have no paper counterpart (pi0.5 has 3.35 B parameters, this
//! policy is CPU-sized), and a session file scales steps and learning rates for a from-scratch
//! model (`bench/sft/session.toml`, the deviations written next to the results).

use super::{ConfigError, ensure, up_to, within};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Step 2's policy, its objective and its training schedule.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SftConfig {
    /// Side of the square each camera view is downsampled to (pixels; the paper: 224).
    pub image_size: usize,
    /// Side of an image patch (pixels): a view becomes `(image_size / patch)^2` prefix tokens.
    pub patch: usize,
    /// Width of the prefix encoder and of the action expert.
    pub d_model: usize,
    /// Transformer blocks of the prefix encoder.
    pub prefix_layers: usize,
    /// Transformer blocks of the action expert.
    pub expert_layers: usize,
    pub heads: usize,
    pub mlp_ratio: usize,
    /// Prompt tokens (words, hashed; padded or truncated) and the size of their vocabulary.
    pub prompt_tokens: usize,
    pub prompt_vocab: usize,
    /// Weight of flow matching on the arm coordinates (on all 54 in the raw variant).
    pub lambda_arm: f64,
    /// Weight of flow matching on the hand-latent coordinates.
    pub lambda_lat: f64,
    /// Weight of the decoded hand action of the one-step estimate.
    pub lambda_dec: f64,
    /// Flow time `t = (1 - t_min) Beta(beta_a, 1) + t_min`.
    pub flow_beta_a: f64,
    pub flow_t_min: f64,
    /// Euler steps of the learned field at inference.
    pub euler_steps: usize,
    /// Optimizer updates per policy (and per DAgger round).
    pub steps: usize,
    /// Chunks per update.
    pub batch_size: usize,
    /// Learning rate: linear warm-up to `peak_lr`, then cosine decay to `floor_lr` at `steps`.
    pub peak_lr: f64,
    pub floor_lr: f64,
    pub warmup_steps: usize,
    pub adam_beta1: f64,
    pub adam_beta2: f64,
    pub adam_epsilon: f64,
    pub weight_decay: f64,
    /// Global gradient-norm clip.
    pub grad_clip_norm: f64,
    /// Decay of the exponential moving average of the weights (the saved policy).
    pub ema_decay: f64,
    /// Non-wrist views: random crop keeping this share of each side, and rotation up to this angle.
    pub crop_fraction: f64,
    pub rotate_deg: f64,
    /// Colour jitter of every view: brightness, contrast and saturation factors drawn in `1 +- x`.
    pub jitter: [f64; 3],
    /// Share of episodes held out for the validation loss (episode-level split).
    pub val_fraction: f64,
    /// Validation loss every this many updates.
    pub eval_every: usize,
    pub split_seed: u64,
    /// Seed of weight initialisation, batch sampling, noise, flow time and augmentation.
    pub train_seed: u64,
    /// RL-token readout (Table rlt-schedule): updates, the update where the cosine decay reaches
    /// the floor (held after), and the blocks of the encoder g_phi and of the decoder d_psi. The
    /// optimiser, warm-up, rates, clip and batch are the policy's.
    pub readout_steps: usize,
    pub readout_decay_steps: usize,
    pub readout_layers: usize,
}

impl Default for SftConfig {
    fn default() -> Self {
        SftConfig {
            image_size: 32,
            patch: 8,
            d_model: 64,
            prefix_layers: 2,
            expert_layers: 2,
            heads: 4,
            mlp_ratio: 2,
            prompt_tokens: 8,
            prompt_vocab: 256,
            lambda_arm: 1.0,
            lambda_lat: 0.25,
            lambda_dec: 0.75,
            flow_beta_a: 1.5,
            flow_t_min: 0.001,
            euler_steps: 10,
            steps: 30_000,
            batch_size: 64,
            peak_lr: 5e-5,
            floor_lr: 5e-6,
            warmup_steps: 1000,
            adam_beta1: 0.9,
            adam_beta2: 0.95,
            adam_epsilon: 1e-8,
            weight_decay: 1e-10,
            grad_clip_norm: 1.0,
            ema_decay: 0.99,
            crop_fraction: 0.95,
            rotate_deg: 5.0,
            jitter: [0.3, 0.4, 0.5],
            val_fraction: 0.1,
            eval_every: 250,
            split_seed: 0,
            train_seed: 0,
            readout_steps: 40_000,
            readout_decay_steps: 30_000,
            readout_layers: 2,
        }
    }
}

impl SftConfig {
    /// Check the values; `file` only names the source in the error.
    pub(crate) fn validate(&self, file: &Path) -> Result<(), ConfigError> {
        ensure((8..=512).contains(&self.image_size), file, "sft.image_size", "must be in 8..=512")?;
        ensure(
            self.patch >= 1 && self.image_size % self.patch == 0,
            file,
            "sft.patch",
            "must be >= 1 and divide sft.image_size",
        )?;
        ensure((8..=4096).contains(&self.d_model), file, "sft.d_model", "must be in 8..=4096")?;
        for (v, field) in [(self.prefix_layers, "sft.prefix_layers"), (self.expert_layers, "sft.expert_layers")] {
            ensure((1..=64).contains(&v), file, field, "must be in 1..=64")?;
        }
        ensure(
            (1..=64).contains(&self.heads) && self.d_model % self.heads == 0,
            file,
            "sft.heads",
            "must be in 1..=64 and divide sft.d_model",
        )?;
        ensure((1..=16).contains(&self.mlp_ratio), file, "sft.mlp_ratio", "must be in 1..=16")?;
        ensure((1..=256).contains(&self.prompt_tokens), file, "sft.prompt_tokens", "must be in 1..=256")?;
        ensure((2..=65_536).contains(&self.prompt_vocab), file, "sft.prompt_vocab", "must be in 2..=65536")?;
        for (v, field) in [
            (self.lambda_arm, "sft.lambda_arm"),
            (self.lambda_lat, "sft.lambda_lat"),
            (self.lambda_dec, "sft.lambda_dec"),
        ] {
            ensure(within(v, 0.0, 1e6), file, field, "must be in [0, 1e6]")?;
        }
        ensure(up_to(self.flow_beta_a, 100.0), file, "sft.flow_beta_a", "must be > 0 and at most 100")?;
        ensure(within(self.flow_t_min, 0.0, 0.5), file, "sft.flow_t_min", "must be in [0, 0.5]")?;
        ensure((1..=1000).contains(&self.euler_steps), file, "sft.euler_steps", "must be in 1..=1000")?;
        ensure((1..=100_000_000).contains(&self.steps), file, "sft.steps", "must be in 1..=100000000")?;
        ensure((1..=65_536).contains(&self.batch_size), file, "sft.batch_size", "must be in 1..=65536")?;
        ensure(up_to(self.peak_lr, 1.0), file, "sft.peak_lr", "must be > 0 and at most 1")?;
        ensure(within(self.floor_lr, 0.0, self.peak_lr), file, "sft.floor_lr", "must be in [0, sft.peak_lr]")?;
        ensure(self.warmup_steps <= 100_000_000, file, "sft.warmup_steps", "must be at most 100000000")?;
        for (v, field) in [(self.adam_beta1, "sft.adam_beta1"), (self.adam_beta2, "sft.adam_beta2")] {
            ensure(within(v, 0.0, 0.999_999), file, field, "must be in [0, 1)")?;
        }
        ensure(up_to(self.adam_epsilon, 1.0), file, "sft.adam_epsilon", "must be > 0 and at most 1")?;
        ensure(within(self.weight_decay, 0.0, 1.0), file, "sft.weight_decay", "must be in [0, 1]")?;
        ensure(up_to(self.grad_clip_norm, 1e6), file, "sft.grad_clip_norm", "must be > 0 and at most 1e6")?;
        ensure(within(self.ema_decay, 0.0, 0.999_999), file, "sft.ema_decay", "must be in [0, 1)")?;
        ensure(
            self.crop_fraction > 0.5 && self.crop_fraction <= 1.0,
            file,
            "sft.crop_fraction",
            "must be in (0.5, 1]",
        )?;
        ensure(within(self.rotate_deg, 0.0, 45.0), file, "sft.rotate_deg", "must be in [0, 45]")?;
        ensure(self.jitter.iter().all(|j| within(*j, 0.0, 0.9)), file, "sft.jitter", "must each be in [0, 0.9]")?;
        ensure(self.val_fraction > 0.0 && self.val_fraction < 1.0, file, "sft.val_fraction", "must be in (0, 1)")?;
        ensure(self.eval_every >= 1, file, "sft.eval_every", "must be >= 1")?;
        ensure((1..=100_000_000).contains(&self.readout_steps), file, "sft.readout_steps", "must be in 1..=100000000")?;
        ensure(self.readout_decay_steps <= 100_000_000, file, "sft.readout_decay_steps", "must be at most 100000000")?;
        ensure((1..=64).contains(&self.readout_layers), file, "sft.readout_layers", "must be in 1..=64")?;
        Ok(())
    }

    /// Learning rate of the policy at update `step` (0-based): linear warm-up, then cosine to the
    /// floor at the last update.
    pub fn learning_rate_at(&self, step: usize) -> f64 {
        self.learning_rate_decaying_to(step, self.steps)
    }

    /// The same schedule with the floor reached at update `decay_end` and held after.
    pub fn learning_rate_decaying_to(&self, step: usize, decay_end: usize) -> f64 {
        if step < self.warmup_steps {
            return self.peak_lr * (step + 1) as f64 / self.warmup_steps as f64;
        }
        let span = decay_end.saturating_sub(self.warmup_steps).max(1) as f64;
        let progress = ((step - self.warmup_steps) as f64 / span).min(1.0);
        self.floor_lr + 0.5 * (self.peak_lr - self.floor_lr) * (1.0 + (std::f64::consts::PI * progress).cos())
    }
}

#[cfg(test)]
impl SftConfig {
    /// A network small enough for unit tests (8 x 8 views, width 16, one block each).
    pub(crate) fn tiny_for_tests() -> Self {
        SftConfig {
            image_size: 8,
            patch: 4,
            d_model: 16,
            heads: 2,
            prefix_layers: 1,
            expert_layers: 1,
            prompt_tokens: 2,
            prompt_vocab: 8,
            ..SftConfig::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schedule_warms_up_then_decays_to_the_floor() {
        let c = SftConfig { steps: 100, warmup_steps: 10, peak_lr: 1e-3, floor_lr: 1e-4, ..SftConfig::default() };
        assert!((c.learning_rate_at(0) - 1e-4).abs() < 1e-12);
        assert!((c.learning_rate_at(9) - 1e-3).abs() < 1e-12);
        assert!((c.learning_rate_at(10) - 1e-3).abs() < 1e-12);
        assert!((c.learning_rate_at(55) - 5.5e-4).abs() < 1e-9);
        assert!((c.learning_rate_at(100) - 1e-4).abs() < 1e-12);
        assert!((c.learning_rate_at(1000) - 1e-4).abs() < 1e-12);
    }

    #[test]
    fn a_patch_that_does_not_tile_the_view_is_refused() {
        let c = SftConfig { image_size: 30, patch: 8, ..SftConfig::default() };
        let e = c.validate(Path::new("s.toml")).unwrap_err().to_string();
        assert!(e.contains("sft.patch"), "{e}");
    }
}
