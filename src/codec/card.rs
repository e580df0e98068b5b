//! The model card (`card.json` beside the weights): architecture, per-hand standardization, the
//! latent envelope b^z, validation MAE, training provenance, and a hash that identifies the codec
//! in recordings. The hash is SHA-256 over the card's JSON with `hash` empty; the card holds the
//! SHA-256 of the weights file, so the hash covers the weights too.

use super::CodecError;
use super::data::{Standardizer, hex};
use super::vae::Architecture;
use crate::layout::Side;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::Path;

/// The card format this build writes and reads.
pub(crate) const CARD_FORMAT: &str = "dexloop-hand-codec/1";
/// File names inside a model folder.
pub const CARD_FILE: &str = "card.json";
pub const WEIGHTS_FILE: &str = "codec.safetensors";

/// Everything one hand needs besides its weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandCard {
    pub side: Side,
    pub standardization: Standardizer,
    /// b^z: per latent dimension, the envelope |z| <= b^z (a percentile of |mu| on train windows).
    pub latent_envelope: Vec<f32>,
    /// Validation MAE per joint (degrees) of the saved checkpoint.
    pub val_mae_deg: Vec<f64>,
    /// Step of the saved checkpoint (lowest validation MAE).
    pub best_step: usize,
    pub encoder_params: usize,
    pub decoder_params: usize,
}

/// Where the codec came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingInfo {
    /// SHA-256 of the training data (episode names and frames; see `data_hash`).
    pub data_hash: String,
    pub episodes_train: usize,
    pub episodes_val: usize,
    pub steps: usize,
    pub batch_size: usize,
    /// Validation MAE (degrees, pooled over both hands' joints) of the Frame PCA baseline.
    pub pca_val_mae_deg: Option<f64>,
    /// Free text: software version, trainer, framework.
    pub trainer: String,
    /// What bit-identical weights depend on (absent on cards written before it was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reproducible_from: Option<Reproducibility>,
}

/// The same data (`data_hash`), architecture, steps, batch and these give the same weights file,
/// byte for byte, at any thread count (measured: 1 and 2 threads, paper size and small). Another
/// CPU's kernels may round differently, and a GPU's differ again, so the backend with its CPU
/// features or GPU adapter is recorded too.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Reproducibility {
    /// `[codec] train_seed` (weights, batches, posterior noise) and `split_seed` (the episode split).
    pub train_seed: u64,
    pub split_seed: u64,
    /// The backend and the CPU features its kernels dispatch on, or the GPU adapter and driver.
    pub backend: String,
    /// The grouping a batch's gradients are summed in: the CPU path's shard size, or on a GPU
    /// `[codec] micro_batch` (absent on cards written before it existed, which trained in one pass).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub micro_batch: Option<usize>,
}

impl Reproducibility {
    pub(crate) fn of(config: &crate::config::CodecConfig, device: &burn::tensor::Device) -> Self {
        // The CPU trains through `codec::backprop` in shards of a fixed size; a GPU through burn
        // in passes of `micro_batch`.
        let cpu = *device == burn::tensor::Device::flex();
        Reproducibility {
            train_seed: config.train_seed,
            split_seed: config.split_seed,
            backend: if cpu { super::backprop::describe() } else { crate::compute::describe(device) },
            micro_batch: Some(if cpu { super::backprop::SHARD_WINDOWS } else { config.micro_batch }),
        }
    }
}

/// The model card.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CodecCard {
    pub format: String,
    pub architecture: Architecture,
    pub hands: Vec<HandCard>,
    pub training: TrainingInfo,
    pub weights_file: String,
    pub weights_sha256: String,
    /// SHA-256 of this card serialized with `hash` = "".
    pub hash: String,
}

impl CodecCard {
    /// The card's content hash: SHA-256 of its file text (pretty JSON) with `hash` empty.
    /// Taken over text, not re-serialized values, because serde_json's default float parser may
    /// land one ULP off and the hash must survive a read.
    pub(crate) fn compute_hash(&self) -> Result<String, CodecError> {
        let mut bare = self.clone();
        bare.hash = String::new();
        let text = serde_json::to_string_pretty(&bare).map_err(|e| CodecError::Data(e.to_string()))?;
        Ok(hex(&Sha256::digest(text.as_bytes())))
    }

    /// Fill in `hash`.
    pub fn seal(mut self) -> Result<Self, CodecError> {
        self.hash = self.compute_hash()?;
        Ok(self)
    }

    /// Short identifier for recordings and logs: `hand-codec-<first 12 hex of the hash>`.
    pub(crate) fn codec_id(&self) -> String {
        format!("hand-codec-{}", self.hash.get(..12).unwrap_or(&self.hash))
    }

    /// The card of `side`.
    pub fn hand(&self, side: Side) -> Option<&HandCard> {
        self.hands.iter().find(|h| h.side == side)
    }

    /// Pooled validation MAE (degrees) over every joint of every hand.
    pub(crate) fn pooled_val_mae_deg(&self) -> f64 {
        let all: Vec<f64> = self.hands.iter().flat_map(|h| h.val_mae_deg.iter().copied()).collect();
        all.iter().sum::<f64>() / all.len().max(1) as f64
    }

    /// Read and check a card: format, hash, architecture, one entry per hand with sane stats.
    pub fn load(path: &Path) -> Result<Self, CodecError> {
        let text = std::fs::read_to_string(path).map_err(|source| CodecError::Read { file: path.into(), source })?;
        let card: CodecCard =
            serde_json::from_str(&text).map_err(|e| CodecError::bad_file(path, format!("not a codec card: {e}")))?;
        if card.format != CARD_FORMAT {
            return Err(CodecError::bad_file(
                path,
                format!("format `{}`, this build reads `{CARD_FORMAT}`", card.format),
            ));
        }
        if card.hash.is_empty() || text_hash(&text, &card.hash).as_deref() != Some(card.hash.as_str()) {
            return Err(CodecError::bad_file(
                path,
                "hash does not match the card's content (edited, damaged or unsealed)",
            ));
        }
        card.check(path)?;
        Ok(card)
    }

    /// Structural checks of a parsed card (also run before sealing a card written elsewhere).
    pub fn check(&self, path: &Path) -> Result<(), CodecError> {
        self.architecture.validate().map_err(|r| CodecError::bad_file(path, r))?;
        for side in Side::BOTH {
            let n = self.hands.iter().filter(|h| h.side == side).count();
            if n != 1 {
                return Err(CodecError::bad_file(
                    path,
                    format!("{n} entries for the {} hand, expected 1", side.name()),
                ));
            }
        }
        if self.hands.len() != 2 {
            return Err(CodecError::bad_file(path, format!("{} hand entries, expected 2", self.hands.len())));
        }
        for h in &self.hands {
            let name = h.side.name();
            h.standardization.validate().map_err(|r| CodecError::bad_file(path, format!("{name} hand: {r}")))?;
            let l = self.architecture.latent_dim;
            if h.latent_envelope.len() != l {
                return Err(CodecError::bad_file(
                    path,
                    format!("{name} hand: latent envelope has {} values, latent width is {l}", h.latent_envelope.len()),
                ));
            }
            if h.latent_envelope.iter().any(|b| !b.is_finite() || *b <= 0.0) {
                return Err(CodecError::bad_file(path, format!("{name} hand: latent envelope must be finite and > 0")));
            }
        }
        Ok(())
    }

    /// Write the card (pretty JSON).
    pub fn save(&self, path: &Path) -> Result<(), CodecError> {
        let text = serde_json::to_string_pretty(self).map_err(|e| CodecError::Data(e.to_string()))?;
        std::fs::write(path, text).map_err(|source| CodecError::Write { file: path.into(), source })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::codec::vae::Architecture;

    #[test]
    fn sealed_hash_survives_a_file_round_trip_with_awkward_floats() {
        let arch = Architecture::from_config(&crate::config::CodecConfig::default(), 32);
        let stats = Standardizer {
            action_mean: (0..20).map(|j| 1.234_567_9e-3 * j as f32 + 0.1).collect(),
            action_std: (0..20).map(|j| 0.017_453_292 * (j + 1) as f32 / 3.0).collect(),
            q0_mean: vec![0.333_333_34; 20],
            q0_std: vec![0.123_456_79; 20],
        };
        let hand = |side| HandCard {
            side,
            standardization: stats.clone(),
            latent_envelope: (0..9).map(|i| 2.0 / 3.0 + i as f32 * 0.1).collect(),
            val_mae_deg: (0..20).map(|j| std::f64::consts::PI / (j as f64 + 7.0)).collect(),
            best_step: 3,
            encoder_params: 1,
            decoder_params: 2,
        };
        let card = CodecCard {
            format: CARD_FORMAT.into(),
            architecture: arch,
            hands: vec![hand(Side::Left), hand(Side::Right)],
            training: TrainingInfo {
                data_hash: "x".into(),
                episodes_train: 1,
                episodes_val: 1,
                steps: 1,
                batch_size: 1,
                pca_val_mae_deg: Some(2.103_456_789_012_345_6),
                trainer: "t".into(),
                reproducible_from: None,
            },
            weights_file: WEIGHTS_FILE.into(),
            weights_sha256: "y".into(),
            hash: String::new(),
        }
        .seal()
        .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(CARD_FILE);
        card.save(&path).unwrap();
        let back = CodecCard::load(&path).unwrap();
        assert_eq!(back.hash, card.hash);
    }
}

/// SHA-256 of a card's file text with its top-level `hash` value (the last field) blanked.
fn text_hash(text: &str, hash: &str) -> Option<String> {
    let field = format!("\"hash\": \"{hash}\"");
    let at = text.rfind(&field)?;
    let blank = format!("{}\"hash\": \"\"{}", &text[..at], &text[at + field.len()..]);
    Some(hex(&Sha256::digest(blank.as_bytes())))
}

pub(crate) use crate::record::sha256_hex;
