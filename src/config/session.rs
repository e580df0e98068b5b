//! Session settings. The defaults here are the paper's constants (seed appendix tables); this is the
//! only place they are written down. A session file may override any of them.

use super::{ConfigError, Validate, ensure, positive, up_to, within};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::path::Path;

/// Everything a session needs beyond the rig.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct SessionConfig {
    pub control: ControlConfig,
    pub chunk: ChunkConfig,
    pub safety: SafetyConfig,
    pub policy: PolicyTimingConfig,
    pub dagger: DaggerConfig,
    pub codec: CodecConfig,
    pub rl: RlConfig,
    pub sft: super::SftConfig,
    pub compute: super::ComputeConfig,
}

/// The control loop.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    pub rate_hz: f64,
    /// A tracker sample older than this is stale (s).
    pub tracker_stale_s: f64,
    /// A glove sample older than this is stale (s).
    pub glove_stale_s: f64,
    /// A robot state older than this is stale (s).
    pub robot_stale_s: f64,
    /// Gloves below this mean confidence are treated as lost.
    pub glove_min_confidence: f64,
    /// After a dropout, the hand command blends back to the live glove over this time (s).
    pub resume_blend_s: f64,
}

impl Default for ControlConfig {
    fn default() -> Self {
        ControlConfig {
            rate_hz: 30.0,
            tracker_stale_s: 0.1,
            glove_stale_s: 0.1,
            robot_stale_s: 0.2,
            glove_min_confidence: 0.3,
            resume_blend_s: 0.5,
        }
    }
}

impl ControlConfig {
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }
}

/// Action chunking (paper Step 2).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ChunkConfig {
    /// Horizon H of every chunk.
    pub horizon: usize,
    /// Frames C executed from each chunk before the next query.
    pub executed: usize,
}

impl Default for ChunkConfig {
    fn default() -> Self {
        ChunkConfig { horizon: 32, executed: 25 }
    }
}

/// The last stage before the robot.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Largest change of any joint command in one control frame (rad); pi/18 in the paper.
    pub max_step_rad: f64,
    /// `max_step_rad` above the method's rate limit is refused unless this names the override.
    pub allow_max_step_above_rate_limit: bool,
    /// Largest distance of any joint command from the measured joint (rad): the command is pulled
    /// back toward where the robot is, so a command anchored on a stale or wrong state cannot run
    /// away from the robot.
    pub max_tracking_error_rad: f64,
}

/// The method's per-frame rate limit (rad): the default step bound and the largest one accepted
/// without `safety.allow_max_step_above_rate_limit`.
pub(crate) const RATE_LIMIT_RAD: f64 = std::f64::consts::PI / 18.0;

impl Default for SafetyConfig {
    fn default() -> Self {
        SafetyConfig {
            max_step_rad: RATE_LIMIT_RAD,
            allow_max_step_above_rate_limit: false,
            max_tracking_error_rad: 0.5,
        }
    }
}

/// How chunks are executed while the next one is computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ChunkExecution {
    /// The paper's: run C frames, then hold until the next chunk arrives.
    #[default]
    Sync,
    /// Ask for the next chunk while the current one runs, timed from the measured turnaround, and
    /// splice it in at the frame it actually starts on.
    Async,
    /// As `async`, and tell the server which frames will run before its answer can arrive (the
    /// `dexloop_rtc` observation key), so a server that knows the key continues them.
    Rtc,
}

impl ChunkExecution {
    pub fn name(self) -> &'static str {
        match self {
            ChunkExecution::Sync => "sync",
            ChunkExecution::Async => "async",
            ChunkExecution::Rtc => "rtc",
        }
    }

    pub const ALL: [ChunkExecution; 3] = [ChunkExecution::Sync, ChunkExecution::Async, ChunkExecution::Rtc];
}

/// Waiting for the policy, and executing its chunks.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyTimingConfig {
    /// A chunk not received within this time of its query is a fault (s).
    pub chunk_timeout_s: f64,
    /// `sync` (the paper's), `async` or `rtc`.
    pub execution: ChunkExecution,
    /// Async and rtc send the next request when the frames still to run of the current chunk's C
    /// cover this percentile of the recent turnarounds, plus one frame.
    pub turnaround_percentile: f64,
    /// How many recent turnarounds the percentile is taken over.
    pub turnaround_window: usize,
    /// Over how many frames a splice's offset from the running command fades out, so a new chunk
    /// continues the command instead of jumping to where it starts.
    pub splice_fade_frames: usize,
}

impl Default for PolicyTimingConfig {
    fn default() -> Self {
        PolicyTimingConfig {
            chunk_timeout_s: 2.0,
            execution: ChunkExecution::Sync,
            turnaround_percentile: 0.95,
            turnaround_window: 16,
            splice_fade_frames: 8,
        }
    }
}

/// How the robot is brought back to the chosen rollback point.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RollbackMethod {
    /// Replay the buffered commands backwards, within the rate limit.
    Reverse,
    /// Interpolate straight to the buffered command.
    Interpolate,
}

/// Human-gated DAgger (paper Step 3).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DaggerConfig {
    /// Length of the rolling rollback window (s).
    pub rollback_window_s: f64,
    pub rollback_method: RollbackMethod,
    /// Blend duration tau_b of the hand command at takeover (s).
    pub blend_s: f64,
    /// The operator's hand counts as aligned while the largest joint error is below this (rad).
    pub align_threshold_rad: f64,
    /// Share of each training batch drawn from the newest round's corrections.
    pub alpha_new: f64,
}

impl Default for DaggerConfig {
    fn default() -> Self {
        DaggerConfig {
            rollback_window_s: 5.0,
            rollback_method: RollbackMethod::Reverse,
            blend_s: 2.0,
            align_threshold_rad: 0.15,
            alpha_new: 0.5,
        }
    }
}

/// The hand-action codec (paper Step 1, appendix "Hand-action codec" and Table model_zoo (a)).
/// The chunk length is [`ChunkConfig::horizon`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CodecConfig {
    /// Transformer width d.
    pub d_model: usize,
    /// Transformer blocks per encoder and per decoder.
    pub layers: usize,
    /// Attention heads.
    pub heads: usize,
    /// MLP hidden width as a multiple of `d_model`.
    pub mlp_ratio: usize,
    /// Latent width per hand and frame (9 in the paper; the 32-D policy interface needs exactly 9).
    pub latent_dim: usize,
    /// Huber threshold tau (standardized units).
    pub huber_tau: f64,
    /// Weights lambda_k of the 0th, 1st and 2nd temporal differences.
    pub diff_weights: [f64; 3],
    /// Joint weight per finger, thumb first.
    pub finger_weights: [f64; 5],
    /// Steps with KL weight 0 before the ramp starts.
    pub kl_zero_steps: usize,
    /// Steps of the linear ramp to `kl_weight`.
    pub kl_ramp_steps: usize,
    /// Final KL weight beta_KL.
    pub kl_weight: f64,
    /// AdamW peak learning rate (cosine decay to 0 over `steps`).
    pub learning_rate: f64,
    /// AdamW decoupled weight decay.
    pub weight_decay: f64,
    /// Chunks per training step (paper: 4096; a paper-size CPU step takes about 4 s on 2 cores).
    /// A smaller batch is `--batch-size` or this field.
    pub batch_size: usize,
    /// On a GPU (burn's autodiff), chunks per forward and backward pass: a larger batch is
    /// accumulated over passes before its one optimizer update (the same gradient, up to
    /// summation order), in a fixed order so training stays bit-stable. The CPU path runs fixed
    /// shards of 64 instead (bench/README.md).
    pub micro_batch: usize,
    /// Optimizer steps (paper: 30 k).
    pub steps: usize,
    /// Share of episodes held out for validation (episode-level split).
    pub val_fraction: f64,
    /// Seed of the episode split.
    pub split_seed: u64,
    /// Seed of weight initialisation, batch sampling and posterior noise.
    pub train_seed: u64,
    /// Validate (and maybe checkpoint) every this many steps.
    pub eval_every: usize,
    /// Frames between the starts of consecutive training windows.
    pub window_stride: usize,
    /// Percentile of |mu| per latent dimension that becomes the latent envelope b^z.
    pub envelope_percentile: f64,
    /// Components of the Frame PCA baseline (the same width as the latent).
    pub pca_components: usize,
    /// Latent widths of the evaluation sweep.
    pub sweep_widths: Vec<usize>,
}

impl Default for CodecConfig {
    fn default() -> Self {
        CodecConfig {
            d_model: 128,
            layers: 3,
            heads: 4,
            mlp_ratio: 2,
            latent_dim: crate::layout::HAND_LATENT_DIM,
            huber_tau: 1.0,
            diff_weights: [1.0, 0.2, 0.05],
            finger_weights: [1.0, 1.0, 1.0, 0.5, 0.5],
            kl_zero_steps: 4000,
            kl_ramp_steps: 4000,
            kl_weight: 3e-4,
            learning_rate: 3e-4,
            weight_decay: 1e-4,
            batch_size: 4096,
            micro_batch: 512,
            steps: 30_000,
            val_fraction: 0.1,
            split_seed: 0,
            train_seed: 0,
            eval_every: 500,
            window_stride: 4,
            envelope_percentile: 99.5,
            pca_components: crate::layout::HAND_LATENT_DIM,
            sweep_widths: vec![6, 9, 12],
        }
    }
}

impl CodecConfig {
    /// Check the values; `file` only names the source in the error.
    pub(crate) fn validate(&self, file: &Path) -> Result<(), ConfigError> {
        ensure((8..=4096).contains(&self.d_model), file, "codec.d_model", "must be in 8..=4096")?;
        ensure((1..=64).contains(&self.layers), file, "codec.layers", "must be in 1..=64")?;
        ensure(
            (1..=64).contains(&self.heads) && self.d_model % self.heads == 0,
            file,
            "codec.heads",
            "must be in 1..=64 and divide codec.d_model",
        )?;
        ensure((1..=16).contains(&self.mlp_ratio), file, "codec.mlp_ratio", "must be in 1..=16")?;
        ensure(
            (1..=crate::layout::HAND_DOF).contains(&self.latent_dim),
            file,
            "codec.latent_dim",
            "must be between 1 and 20",
        )?;
        ensure(up_to(self.huber_tau, 100.0), file, "codec.huber_tau", "must be > 0 and at most 100")?;
        ensure(
            self.diff_weights.iter().all(|w| within(*w, 0.0, 1e6)) && self.diff_weights[0] > 0.0,
            file,
            "codec.diff_weights",
            "must be in [0, 1e6], with the 0th > 0",
        )?;
        ensure(
            self.finger_weights.iter().all(|w| up_to(*w, 1e6)),
            file,
            "codec.finger_weights",
            "must all be > 0 and at most 1e6",
        )?;
        ensure(within(self.kl_weight, 0.0, 1e6), file, "codec.kl_weight", "must be in [0, 1e6]")?;
        ensure(up_to(self.learning_rate, 1.0), file, "codec.learning_rate", "must be > 0 and at most 1")?;
        ensure(within(self.weight_decay, 0.0, 1.0), file, "codec.weight_decay", "must be in [0, 1]")?;
        ensure((1..=65_536).contains(&self.batch_size), file, "codec.batch_size", "must be in 1..=65536")?;
        ensure((1..=65_536).contains(&self.micro_batch), file, "codec.micro_batch", "must be in 1..=65536")?;
        ensure((1..=100_000_000).contains(&self.steps), file, "codec.steps", "must be in 1..=100000000")?;
        for (v, field) in [(self.kl_zero_steps, "codec.kl_zero_steps"), (self.kl_ramp_steps, "codec.kl_ramp_steps")] {
            ensure(v <= 100_000_000, file, field, "must be at most 100000000")?;
        }
        ensure(self.val_fraction > 0.0 && self.val_fraction < 1.0, file, "codec.val_fraction", "must be in (0, 1)")?;
        ensure(self.eval_every >= 1, file, "codec.eval_every", "must be >= 1")?;
        ensure((1..=10_000).contains(&self.window_stride), file, "codec.window_stride", "must be in 1..=10000")?;
        ensure(
            self.envelope_percentile > 50.0 && self.envelope_percentile <= 100.0,
            file,
            "codec.envelope_percentile",
            "must be in (50, 100]",
        )?;
        ensure(
            (1..=crate::layout::HAND_DOF).contains(&self.pca_components),
            file,
            "codec.pca_components",
            "must be between 1 and 20",
        )?;
        ensure(
            !self.sweep_widths.is_empty()
                && self.sweep_widths.iter().all(|w| (1..=crate::layout::HAND_DOF).contains(w)),
            file,
            "codec.sweep_widths",
            "must be non-empty, each between 1 and 20",
        )?;
        Ok(())
    }

    /// KL weight beta_KL at optimizer step `step` (0-based): zero, then a linear ramp, then flat.
    pub(crate) fn kl_beta(&self, step: usize) -> f64 {
        if step < self.kl_zero_steps {
            0.0
        } else if self.kl_ramp_steps == 0 {
            self.kl_weight
        } else {
            let ramp = (step - self.kl_zero_steps) as f64 / self.kl_ramp_steps as f64;
            self.kl_weight * ramp.min(1.0)
        }
    }

    /// Cosine-decayed learning rate at `step` (0-based) of `steps`.
    pub(crate) fn learning_rate_at(&self, step: usize, steps: usize) -> f64 {
        let progress = step as f64 / steps.max(1) as f64;
        0.5 * self.learning_rate * (1.0 + (std::f64::consts::PI * progress.min(1.0)).cos())
    }
}

/// Which latent dimensions the residual may change (paper eq. task-residual-mask).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ResidualScope {
    /// All 32 latent dimensions: both arms and both hand latents (Transfer).
    Full,
    /// Only the right hand's 9 latents; arms and the left hand stay at the reference (Rotate).
    RightHand,
}

/// Latent residual RL (paper Step 4, Table rl-schedule and Table model_zoo (d)).
/// The chunk horizon H and executed frames C are [`ChunkConfig`]'s.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RlConfig {
    /// Width of the RL token h_rl.
    pub rl_token_dim: usize,
    /// Hidden width d_h of the actor's and critics' projections and MLP.
    pub hidden_dim: usize,
    /// Per-frame arm correction bound b^c_arm (rad per frame, accumulated).
    pub bound_arm: f64,
    /// Per-frame hand-latent correction bound b^c_hand (latent units).
    pub bound_hand: f64,
    /// Actor loss weights beta_q, beta_dz, beta_s.
    pub beta_q: f64,
    pub beta_residual: f64,
    pub beta_smooth: f64,
    /// Adam learning rates (no weight decay).
    pub actor_lr: f64,
    pub critic_lr: f64,
    /// Adam's epsilon for the actor: weights whose gradient is well above it step by about the
    /// learning rate, those below it by proportionally less.
    pub actor_adam_epsilon: f64,
    /// Transitions per gradient step.
    pub batch_size: usize,
    /// Per-frame discount gamma; a chunk transition is discounted by gamma^C.
    pub gamma: f64,
    /// Polyak coefficient tau of the target networks.
    pub polyak: f64,
    /// Gradient steps after each newly labelled episode.
    pub updates_per_episode: usize,
    /// Replay capacity (transitions).
    pub replay_capacity: usize,
    /// Sampling weights of the newest episodes, newest first; older episodes weigh 1.
    pub recency_weights: Vec<f64>,
    /// Probability that a training sample's reference input to the actor is dropped (zeroed).
    pub reference_dropout: f64,
    /// Critics start training once the buffer holds this many transitions.
    pub warmup_transitions: usize,
    /// Exploration noise scales sigma^arm (white, on increments) and sigma^hand (Brownian, direct).
    pub sigma_arm: f64,
    pub sigma_hand: f64,
    /// Spectral exponent nu of the hand noise (power ~ 1/f^nu; 2 = Brownian).
    pub hand_noise_exponent: f64,
    /// Reward of a failed episode's last chunk; every other chunk gets 0.
    pub failure_reward: f64,
    /// Evaluate without noise every this many transitions ...
    pub eval_every_transitions: usize,
    /// ... over this many trials.
    pub eval_trials: usize,
    /// Online interaction budget per task (transitions).
    pub budget_transitions: usize,
    /// Latent dimensions the residual may change.
    pub scope: ResidualScope,
}

impl RlConfig {
    /// The sim experiments' scale (`dexloop rl experiment`, ARCHITECTURE.md): the paper's nets at
    /// d_h 64 with a 32-float RL token, so 200 TD3 steps per episode fit a 2-core CPU, and no
    /// residual-magnitude regulariser. Its weight is tied to the paper codec's latent units: through
    /// the CI-sized sim codec a grasp correction needs about 0.05 latent units on each of the 225
    /// active hand values of a chunk, which costs 3.0 x 225 x 0.05^2 = 1.7 against a critic gain
    /// of at most beta_q x 1 = 0.5. At beta_dz 3.0 (or 0.3) the evaluated residual stayed at 2%
    /// (11%) of the bound and success at the reference's (bench/rl_experiment/README.md). Every
    /// other constant stays the paper's, the smoothness penalty and the bound b^c included.
    ///
    /// The actor's Adam epsilon is 1e-4, not 1e-8. At 1e-8 Adam steps by about lr in every
    /// weight however small and noisy its gradient; at 1e-4 gradients below it take smaller
    /// steps. Over 3 seeds x 3000 transitions the end success rose from 0.77 to 0.87 on Rotate and
    /// from 0.92 to 0.97 on Transfer (bench/rl_experiment/README.md).
    pub fn sim_scale(&self) -> RlConfig {
        RlConfig { hidden_dim: 64, rl_token_dim: 32, beta_residual: 0.0, actor_adam_epsilon: 1e-4, ..self.clone() }
    }

    /// This configuration with one of the paper's ablations applied (the critic warm-up is the
    /// experiment's, not a field here: see [`RlAblation::NoCriticWarmup`]).
    pub fn ablated(&self, ablation: RlAblation) -> RlConfig {
        match ablation {
            RlAblation::WhiteHandNoise => RlConfig { hand_noise_exponent: 0.0, ..self.clone() },
            RlAblation::NoResidualPenalty => RlConfig { beta_residual: 0.0, ..self.clone() },
            RlAblation::NoSmoothness => RlConfig { beta_smooth: 0.0, ..self.clone() },
            RlAblation::NoCriticWarmup => self.clone(),
        }
    }
}

/// The paper's ablations of the residual learner (its ablation table), by name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum RlAblation {
    /// White instead of 1/f^2 (Brownian) hand exploration noise: `hand_noise_exponent` 0.
    WhiteHandNoise,
    /// No residual-magnitude term R_dz in the actor loss: `beta_residual` 0.
    NoResidualPenalty,
    /// No smoothness term: `beta_smooth` 0.
    NoSmoothness,
    /// No critic warm-up: the joint phase (actor and critics) from the first transition.
    NoCriticWarmup,
}

impl Default for RlConfig {
    fn default() -> Self {
        RlConfig {
            rl_token_dim: 2048,
            hidden_dim: 256,
            bound_arm: 0.002,
            bound_hand: 0.10,
            beta_q: 0.5,
            beta_residual: 3.0,
            beta_smooth: 0.5,
            actor_lr: 1e-4,
            critic_lr: 5e-5,
            actor_adam_epsilon: 1e-8,
            batch_size: 128,
            gamma: 0.99,
            polyak: 5e-3,
            updates_per_episode: 200,
            replay_capacity: 200_000,
            recency_weights: vec![6.0, 5.0, 4.0, 3.0, 2.0],
            reference_dropout: 0.5,
            warmup_transitions: 500,
            sigma_arm: 0.01,
            sigma_hand: 0.05,
            hand_noise_exponent: 2.0,
            failure_reward: -1.0,
            eval_every_transitions: 1000,
            eval_trials: 20,
            budget_transitions: 3000,
            scope: ResidualScope::Full,
        }
    }
}

impl RlConfig {
    /// Check the values; `file` only names the source in the error.
    pub(crate) fn validate(&self, file: &Path) -> Result<(), ConfigError> {
        ensure((1..=65_536).contains(&self.rl_token_dim), file, "rl.rl_token_dim", "must be in 1..=65536")?;
        ensure((1..=16_384).contains(&self.hidden_dim), file, "rl.hidden_dim", "must be in 1..=16384")?;
        ensure(up_to(self.bound_arm, PI), file, "rl.bound_arm", "must be > 0 and at most pi")?;
        ensure(up_to(self.bound_hand, PI), file, "rl.bound_hand", "must be > 0 and at most pi")?;
        for (v, field) in
            [(self.beta_q, "rl.beta_q"), (self.beta_residual, "rl.beta_residual"), (self.beta_smooth, "rl.beta_smooth")]
        {
            ensure(within(v, 0.0, 1e6), file, field, "must be in [0, 1e6]")?;
        }
        ensure(up_to(self.actor_lr, 1.0), file, "rl.actor_lr", "must be > 0 and at most 1")?;
        ensure(up_to(self.critic_lr, 1.0), file, "rl.critic_lr", "must be > 0 and at most 1")?;
        ensure(up_to(self.actor_adam_epsilon, 1.0), file, "rl.actor_adam_epsilon", "must be > 0 and at most 1")?;
        ensure((1..=65_536).contains(&self.batch_size), file, "rl.batch_size", "must be in 1..=65536")?;
        ensure(self.updates_per_episode <= 1_000_000, file, "rl.updates_per_episode", "must be at most 1000000")?;
        ensure(self.gamma > 0.0 && self.gamma <= 1.0, file, "rl.gamma", "must be > 0 and at most 1")?;
        ensure(self.polyak > 0.0 && self.polyak <= 1.0, file, "rl.polyak", "must be > 0 and at most 1")?;
        ensure(
            (1..=100_000_000).contains(&self.replay_capacity),
            file,
            "rl.replay_capacity",
            "must be in 1..=100000000",
        )?;
        ensure(
            (1..=10_000).contains(&self.recency_weights.len()) && self.recency_weights.iter().all(|w| up_to(*w, 1e6)),
            file,
            "rl.recency_weights",
            "must have 1 to 10000 weights, each > 0 and at most 1e6",
        )?;
        ensure((0.0..1.0).contains(&self.reference_dropout), file, "rl.reference_dropout", "must be in [0, 1)")?;
        ensure(within(self.sigma_arm, 0.0, PI), file, "rl.sigma_arm", "must be in [0, pi]")?;
        ensure(within(self.sigma_hand, 0.0, PI), file, "rl.sigma_hand", "must be in [0, pi]")?;
        ensure(within(self.hand_noise_exponent, 0.0, 100.0), file, "rl.hand_noise_exponent", "must be in [0, 100]")?;
        ensure(
            within(self.failure_reward, -1e6, 1e6) && self.failure_reward != 0.0,
            file,
            "rl.failure_reward",
            "must be non-zero and within 1e6 of 0 (it is the only reward, and bounds the critics' values)",
        )?;
        ensure(self.eval_every_transitions >= 1, file, "rl.eval_every_transitions", "must be >= 1")?;
        ensure((1..=100_000).contains(&self.eval_trials), file, "rl.eval_trials", "must be in 1..=100000")?;
        for (v, field) in [
            (self.warmup_transitions, "rl.warmup_transitions"),
            (self.budget_transitions, "rl.budget_transitions"),
            (self.eval_every_transitions, "rl.eval_every_transitions"),
        ] {
            ensure(v <= 1_000_000_000, file, field, "must be at most 1000000000")?;
        }
        Ok(())
    }

    /// Discount of one chunk transition of `executed` frames: gamma^C.
    pub(crate) fn chunk_discount(&self, executed: usize) -> f64 {
        self.gamma.powi(executed as i32)
    }
}

impl Validate for SessionConfig {
    fn validate(&self, file: &Path) -> Result<(), ConfigError> {
        let c = &self.control;
        ensure(positive(c.rate_hz) && c.rate_hz <= 1000.0, file, "control.rate_hz", "must be > 0 and at most 1000")?;
        ensure(up_to(c.tracker_stale_s, 60.0), file, "control.tracker_stale_s", "must be > 0 and at most 60")?;
        ensure(up_to(c.glove_stale_s, 60.0), file, "control.glove_stale_s", "must be > 0 and at most 60")?;
        ensure(up_to(c.robot_stale_s, 60.0), file, "control.robot_stale_s", "must be > 0 and at most 60")?;
        ensure(
            (0.0..=1.0).contains(&c.glove_min_confidence),
            file,
            "control.glove_min_confidence",
            "must be in [0, 1]",
        )?;
        ensure(within(c.resume_blend_s, 0.0, 60.0), file, "control.resume_blend_s", "must be in [0, 60]")?;
        let k = &self.chunk;
        ensure((3..=1000).contains(&k.horizon), file, "chunk.horizon", "must be in 3..=1000")?;
        ensure(
            k.executed >= 1 && k.executed <= k.horizon,
            file,
            "chunk.executed",
            "must be between 1 and chunk.horizon",
        )?;
        let s = &self.safety;
        // A tiny step would make a rollback path of millions of frames.
        ensure(s.max_step_rad.is_finite() && s.max_step_rad >= 1e-4, file, "safety.max_step_rad", "must be >= 0.0001")?;
        ensure(
            s.max_step_rad <= RATE_LIMIT_RAD || s.allow_max_step_above_rate_limit,
            file,
            "safety.max_step_rad",
            "must be <= 0.1745 (pi/18, the method's rate limit); set safety.allow_max_step_above_rate_limit = true to go above",
        )?;
        ensure(
            up_to(s.max_tracking_error_rad, std::f64::consts::TAU) && s.max_tracking_error_rad >= s.max_step_rad,
            file,
            "safety.max_tracking_error_rad",
            "must be in [safety.max_step_rad, 2 pi]",
        )?;
        ensure(
            up_to(self.policy.chunk_timeout_s, 600.0),
            file,
            "policy.chunk_timeout_s",
            "must be > 0 and at most 600",
        )?;
        let p = &self.policy;
        ensure(
            (0.5..=1.0).contains(&p.turnaround_percentile),
            file,
            "policy.turnaround_percentile",
            "must be in [0.5, 1]",
        )?;
        ensure((1..=1000).contains(&p.turnaround_window), file, "policy.turnaround_window", "must be in 1..=1000")?;
        ensure(p.splice_fade_frames <= 1000, file, "policy.splice_fade_frames", "must be at most 1000")?;
        let d = &self.dagger;
        // The window is kept in memory, one frame per tick.
        ensure(up_to(d.rollback_window_s, 600.0), file, "dagger.rollback_window_s", "must be > 0 and at most 600")?;
        ensure(up_to(d.blend_s, 60.0), file, "dagger.blend_s", "must be > 0 and at most 60")?;
        let align_ok = up_to(d.align_threshold_rad, std::f64::consts::PI);
        ensure(align_ok, file, "dagger.align_threshold_rad", "must be > 0 and at most pi")?;
        ensure((0.0..=1.0).contains(&d.alpha_new), file, "dagger.alpha_new", "must be in [0, 1]")?;
        self.codec.validate(file)?;
        self.sft.validate(file)?;
        self.rl.validate(file)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_ablation_turns_off_its_one_term_and_parses_by_its_flag_name() {
        let paper = RlConfig::default();
        assert!(paper.hand_noise_exponent == 2.0 && paper.beta_residual > 0.0 && paper.beta_smooth > 0.0);
        assert_eq!(paper.ablated(RlAblation::WhiteHandNoise), RlConfig { hand_noise_exponent: 0.0, ..paper.clone() });
        assert_eq!(paper.ablated(RlAblation::NoResidualPenalty), RlConfig { beta_residual: 0.0, ..paper.clone() });
        assert_eq!(paper.ablated(RlAblation::NoSmoothness), RlConfig { beta_smooth: 0.0, ..paper.clone() });
        assert_eq!(paper.ablated(RlAblation::NoCriticWarmup), paper, "the experiment starts its joint phase at once");
        use clap::ValueEnum;
        let names: Vec<_> = RlAblation::value_variants()
            .iter()
            .filter_map(|a| a.to_possible_value())
            .map(|v| v.get_name().to_string())
            .collect();
        assert_eq!(names, ["white-hand-noise", "no-residual-penalty", "no-smoothness", "no-critic-warmup"]);
        let json: Vec<RlAblation> = serde_json::from_str(r#"["white-hand-noise","no-critic-warmup"]"#).unwrap();
        assert_eq!(json, [RlAblation::WhiteHandNoise, RlAblation::NoCriticWarmup]);
    }
}
