//! The whole workflows behind `dexloop codec train` and `dexloop codec eval`: split episodes,
//! cut windows, train both hands, fit the Frame PCA baseline on the same split, write the card;
//! evaluate a codec against PCA per joint, per finger and pooled, and sweep the latent width.

use super::CodecError;
use super::action_codec::ActionCodec;
use super::card::{CARD_FORMAT, CodecCard, HandCard, TrainingInfo};
use super::data::{Episode, HandWindows, Split, Standardizer, data_hash, split_episodes};
use super::metrics::{mae_per_joint_deg, pca_reconstruct, per_finger, pooled};
use super::pca::FramePca;
use super::train::{Progress, TrainRun, TrainedHand, train_hand};
use super::vae::Architecture;
use crate::config::CodecConfig;
use crate::layout::{FINGERS, Side, hand_joint_name};
use burn::tensor::Device;
use serde::{Deserialize, Serialize};

/// Windows of both partitions for one hand.
pub struct HandSplit {
    pub train: HandWindows,
    pub val: HandWindows,
}

/// Split `episodes` (episode level, seeded) and cut windows for `side`. Validation windows use
/// the same stride as training ones.
pub fn hand_split(episodes: &[Episode], split: &Split, side: Side, horizon: usize, stride: usize) -> HandSplit {
    let pick = |idx: &[usize]| HandWindows::from_episodes(idx.iter().map(|&i| &episodes[i]), side, horizon, stride);
    HandSplit { train: pick(&split.train), val: pick(&split.val) }
}

/// Frame PCA validation MAE per joint (deg) for one hand at `components`.
pub fn pca_val_mae(windows: &HandSplit, components: usize) -> Result<Vec<f64>, CodecError> {
    let stats = Standardizer::fit(&windows.train)?;
    let mut frames = windows.train.actions.clone();
    stats.normalize_actions(&mut frames);
    let pca = FramePca::fit(&frames, components)?;
    Ok(mae_per_joint_deg(&pca_reconstruct(&pca, &stats, &windows.val), &windows.val.actions))
}

/// Options of a training run beyond the config.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    pub horizon: usize,
    pub steps: usize,
    pub batch_size: usize,
    pub device: Device,
}

impl TrainOptions {
    /// The training run of one hand with these options.
    pub(crate) fn run(&self, side: Side, arch: Architecture) -> TrainRun {
        TrainRun { side, arch, steps: self.steps, batch_size: self.batch_size, device: self.device.clone() }
    }
}

/// Train the codec of both hands on `episodes` and return it with its (unsealed) card.
pub fn train_codec(
    episodes: &[Episode],
    config: &CodecConfig,
    options: &TrainOptions,
    on_progress: &mut (dyn FnMut(&Progress) + Send),
) -> Result<ActionCodec, CodecError> {
    let split = split_episodes(episodes.len(), config.val_fraction, config.split_seed)?;
    let arch = Architecture::from_config(config, options.horizon);
    let mut windows = Vec::new();
    let mut pca_mae = Vec::new();
    for side in Side::BOTH {
        let w = hand_split(episodes, &split, side, options.horizon, config.window_stride);
        if w.train.is_empty() || w.val.is_empty() {
            return Err(CodecError::Data(format!(
                "the {} hand has {} training and {} validation windows; episodes must be longer than H + 1 = {} frames",
                side.name(),
                w.train.len(),
                w.val.len(),
                options.horizon + 1
            )));
        }
        pca_mae.extend(pca_val_mae(&w, config.pca_components)?);
        windows.push((side, w));
    }
    // The hands are started side by side, but burn's CPU ops already spread over both cores, so this
    // measured no faster than one after the other (bench/README.md). Progress reports are serialized.
    let progress = std::sync::Mutex::new(on_progress);
    let train_side = |(side, w): &(Side, HandSplit)| {
        let run = options.run(*side, arch);
        train_hand(&run, config, &w.train, &w.val, &mut |p| {
            if let Ok(mut f) = progress.lock() {
                f(p)
            }
        })
    };
    let (left, right) = rayon::join(|| train_side(&windows[0]), || train_side(&windows[1]));
    let trained: Vec<TrainedHand> = vec![left?, right?];
    let hands = trained
        .iter()
        .map(|t| HandCard {
            side: t.codec.side,
            standardization: t.codec.stats.clone(),
            latent_envelope: t.codec.envelope.clone(),
            val_mae_deg: t.val_mae_deg.clone(),
            best_step: t.best_step,
            encoder_params: arch.encoder().param_count(),
            decoder_params: arch.decoder().param_count(),
        })
        .collect();
    let card = CodecCard {
        format: CARD_FORMAT.to_string(),
        architecture: arch,
        hands,
        training: TrainingInfo {
            data_hash: data_hash(episodes),
            episodes_train: split.train.len(),
            episodes_val: split.val.len(),
            steps: options.steps,
            batch_size: options.batch_size,
            pca_val_mae_deg: Some(pooled(&pca_mae)),
            trainer: format!("dexloop {} (burn 0.22)", env!("CARGO_PKG_VERSION")),
            reproducible_from: Some(super::card::Reproducibility::of(config, &options.device)),
        },
        weights_file: String::new(),
        weights_sha256: String::new(),
        hash: String::new(),
    };
    let mut it = trained.into_iter();
    let (Some(left), Some(right)) = (it.next(), it.next()) else {
        return Err(CodecError::Data("training produced fewer than two hands".into()));
    };
    ActionCodec::new(card, left.codec, right.codec)
}

/// Errors of one method on one hand.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MethodMae {
    pub per_joint_deg: Vec<f64>,
    pub per_finger_deg: [f64; FINGERS],
    pub pooled_deg: f64,
}

impl MethodMae {
    pub(crate) fn from_per_joint(per_joint: Vec<f64>) -> Self {
        MethodMae { per_finger_deg: per_finger(&per_joint), pooled_deg: pooled(&per_joint), per_joint_deg: per_joint }
    }
}

/// Codec and PCA on one hand's held-out windows.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HandEval {
    pub side: Side,
    pub joint_names: Vec<String>,
    pub windows: usize,
    pub codec: MethodMae,
    pub pca: MethodMae,
}

/// One point of the latent-width sweep (pooled over both hands, degrees).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepPoint {
    pub width: usize,
    pub codec_deg: f64,
    pub pca_deg: f64,
}

/// The report of `dexloop codec eval`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    pub codec_id: String,
    pub latent_dim: usize,
    /// Whether the evaluated data is the data the codec was trained on (so the split matches).
    pub same_data_as_training: bool,
    pub episodes_val: usize,
    pub hands: Vec<HandEval>,
    /// Pooled over the joints of both hands.
    pub codec_pooled_deg: f64,
    pub pca_pooled_deg: f64,
    pub sweep: Vec<SweepPoint>,
}

/// Evaluate `codec` on the validation episodes of `episodes` (same seeded split as training).
pub fn evaluate(codec: &ActionCodec, episodes: &[Episode], config: &CodecConfig) -> Result<EvalReport, CodecError> {
    let split = split_episodes(episodes.len(), config.val_fraction, config.split_seed)?;
    let h = codec.horizon();
    let mut hands = Vec::new();
    for side in Side::BOTH {
        let windows = hand_split(episodes, &split, side, h, config.window_stride);
        if windows.val.is_empty() {
            return Err(CodecError::Data(format!("no validation windows for the {} hand", side.name())));
        }
        let recon = codec.hand(side).reconstruct(&windows.val)?;
        let codec_mae = mae_per_joint_deg(&recon, &windows.val.actions);
        let pca_mae = pca_val_mae(&windows, codec.card.architecture.latent_dim)?;
        hands.push(HandEval {
            side,
            joint_names: (0..crate::layout::HAND_DOF).map(|j| hand_joint_name(side, j)).collect(),
            windows: windows.val.len(),
            codec: MethodMae::from_per_joint(codec_mae),
            pca: MethodMae::from_per_joint(pca_mae),
        });
    }
    let all = |f: fn(&HandEval) -> &MethodMae| -> f64 {
        pooled(&hands.iter().flat_map(|h| f(h).per_joint_deg.iter().copied()).collect::<Vec<_>>())
    };
    Ok(EvalReport {
        codec_id: codec.card.codec_id(),
        latent_dim: codec.card.architecture.latent_dim,
        same_data_as_training: data_hash(episodes) == codec.card.training.data_hash,
        episodes_val: split.val.len(),
        codec_pooled_deg: all(|h| &h.codec),
        pca_pooled_deg: all(|h| &h.pca),
        hands,
        sweep: Vec::new(),
    })
}

/// Train a codec per latent width on the same split and score it and PCA on the validation
/// windows of `sides` (pooled over their joints).
pub fn latent_sweep(
    episodes: &[Episode],
    config: &CodecConfig,
    options: &TrainOptions,
    sides: &[Side],
    on_progress: &mut dyn FnMut(usize, &Progress),
) -> Result<Vec<SweepPoint>, CodecError> {
    let split = split_episodes(episodes.len(), config.val_fraction, config.split_seed)?;
    let windows: Vec<(Side, HandSplit)> =
        sides.iter().map(|&s| (s, hand_split(episodes, &split, s, options.horizon, config.window_stride))).collect();
    let mut out = Vec::new();
    for &width in &config.sweep_widths {
        let cfg = CodecConfig { latent_dim: width, ..config.clone() };
        let arch = Architecture::from_config(&cfg, options.horizon);
        let (mut codec_all, mut pca_all) = (Vec::new(), Vec::new());
        for (side, w) in &windows {
            let run = options.run(*side, arch);
            let trained = train_hand(&run, &cfg, &w.train, &w.val, &mut |p| on_progress(width, p))?;
            codec_all.extend(trained.val_mae_deg);
            pca_all.extend(pca_val_mae(w, width)?);
        }
        out.push(SweepPoint { width, codec_deg: pooled(&codec_all), pca_deg: pooled(&pca_all) });
    }
    Ok(out)
}
