//! The 54 <-> 32 action codec (E, D) of paper eq. latent-layout: the two hand codecs, with the
//! arm blocks passing through. `E(a_{1:H}; q0) -> z` (H x 32) and `D(z; q0) -> a`, with
//! executable commands `q_cmd_t = q0 + a_t`.
//!
//! A model folder holds `codec.safetensors` and `card.json`; [`ActionCodec::load`] checks both
//! against each other so a bad file is refused at load time with its name and reason.

use super::CodecError;
use super::card::{CARD_FILE, CARD_FORMAT, CodecCard, HandCard, TrainingInfo, WEIGHTS_FILE, sha256_hex};
use super::data::Standardizer;
use super::hand::HandCodec;
use super::vae::{Architecture, HandVae};
use super::weights::{export_hand, import_hand, load_safetensors, save_safetensors};
use crate::layout::{Block, HAND_DOF, HAND_LATENT_DIM, JointVector, LATENT_DIM, Side};
use burn::tensor::Device;
use std::collections::BTreeMap;
use std::path::Path;

/// Both hands' codecs and their card.
pub struct ActionCodec {
    pub card: CodecCard,
    hands: [HandCodec; 2],
}

impl ActionCodec {
    /// Assemble from trained hands; `card` must describe them (its hash is set by [`Self::save`]).
    pub fn new(card: CodecCard, left: HandCodec, right: HandCodec) -> Result<Self, CodecError> {
        if left.side != Side::Left || right.side != Side::Right {
            return Err(CodecError::Input("hand codecs passed in the wrong order (left, right)".into()));
        }
        Ok(ActionCodec { card, hands: [left, right] })
    }

    /// A codec with freshly initialised weights, unit standardization and envelope 3: for tests,
    /// benchmarks and file-format checks, never for a robot.
    pub fn untrained(arch: Architecture, seed: u64) -> Result<Self, CodecError> {
        let device = Device::flex();
        let stats = Standardizer {
            action_mean: vec![0.0; HAND_DOF],
            action_std: vec![1.0; HAND_DOF],
            q0_mean: vec![0.0; HAND_DOF],
            q0_std: vec![1.0; HAND_DOF],
        };
        let hand = |side: Side| {
            let vae = HandVae::init(&arch, seed.wrapping_add(side.index() as u64 * 2), &device);
            HandCodec::new(side, arch, vae, stats.clone(), vec![3.0; arch.latent_dim])
        };
        let hands = Side::BOTH
            .map(|side| HandCard {
                side,
                standardization: stats.clone(),
                latent_envelope: vec![3.0; arch.latent_dim],
                val_mae_deg: vec![0.0; HAND_DOF],
                best_step: 0,
                encoder_params: arch.encoder().param_count(),
                decoder_params: arch.decoder().param_count(),
            })
            .to_vec();
        let card = CodecCard {
            format: CARD_FORMAT.to_string(),
            architecture: arch,
            hands,
            training: TrainingInfo {
                data_hash: String::new(),
                episodes_train: 0,
                episodes_val: 0,
                steps: 0,
                batch_size: 0,
                pca_val_mae_deg: None,
                trainer: "untrained".into(),
                reproducible_from: None,
            },
            weights_file: WEIGHTS_FILE.to_string(),
            weights_sha256: String::new(),
            hash: String::new(),
        }
        .seal()?;
        Ok(ActionCodec { card, hands: [hand(Side::Left)?, hand(Side::Right)?] })
    }

    /// One hand's codec.
    pub fn hand(&self, side: Side) -> &HandCodec {
        &self.hands[side.index()]
    }

    /// Chunk length H.
    pub fn horizon(&self) -> usize {
        self.card.architecture.horizon
    }

    /// Write `codec.safetensors` and the sealed `card.json` into `dir`; updates the card's
    /// weights hash and content hash.
    pub fn save(&mut self, dir: &Path) -> Result<(), CodecError> {
        std::fs::create_dir_all(dir).map_err(|source| CodecError::Write { file: dir.into(), source })?;
        let mut tensors = BTreeMap::new();
        for hand in &self.hands {
            tensors.extend(export_hand(hand.side, &hand.vae)?);
        }
        let weights = dir.join(WEIGHTS_FILE);
        let meta = BTreeMap::from([
            ("format".to_string(), super::card::CARD_FORMAT.to_string()),
            ("sides".to_string(), "left,right".to_string()),
            ("layout".to_string(), "linear weights [out, in]; see devices/PROTOCOLS.md".to_string()),
        ]);
        save_safetensors(&weights, &tensors, meta)?;
        let bytes = std::fs::read(&weights).map_err(|source| CodecError::Read { file: weights.clone(), source })?;
        for hand in &mut self.card.hands {
            let codec = &self.hands[hand.side.index()];
            hand.standardization = codec.stats.clone();
            hand.latent_envelope = codec.envelope.clone();
        }
        self.card.weights_file = WEIGHTS_FILE.to_string();
        self.card.weights_sha256 = sha256_hex(&bytes);
        self.card = self.card.clone().seal()?;
        self.card.save(&dir.join(CARD_FILE))
    }

    /// Load a model folder for inference on the CPU.
    pub fn load(dir: &Path) -> Result<Self, CodecError> {
        Self::load_on(dir, &Device::flex())
    }

    /// Load a model folder onto `device`.
    pub(crate) fn load_on(dir: &Path, device: &Device) -> Result<Self, CodecError> {
        let card_path = dir.join(CARD_FILE);
        let card = CodecCard::load(&card_path)?;
        let weights = dir.join(&card.weights_file);
        let bytes = std::fs::read(&weights).map_err(|source| CodecError::Read { file: weights.clone(), source })?;
        if sha256_hex(&bytes) != card.weights_sha256 {
            return Err(CodecError::Mismatch {
                file: weights,
                reason: format!("SHA-256 differs from the card's weights_sha256 ({})", card.weights_sha256),
            });
        }
        let arch = card.architecture;
        let mut loaded = load_safetensors(&weights, &bytes, &arch, &Side::BOTH)?;
        let mut make = |side: Side| -> Result<HandCodec, CodecError> {
            let hc = card.hand(side).ok_or_else(|| CodecError::Mismatch {
                file: card_path.clone(),
                reason: format!("no entry for the {} hand", side.name()),
            })?;
            let vae = import_hand(&mut loaded.tensors, side, &arch, device)?;
            HandCodec::new(side, arch, vae, hc.standardization.clone(), hc.latent_envelope.clone())
        };
        let left = make(Side::Left)?;
        let right = make(Side::Right)?;
        Ok(ActionCodec { card, hands: [left, right] })
    }

    /// Accept a model folder trained elsewhere (e.g. `bench/pytorch_codec.py export`): fill the
    /// card's `weights_sha256` and `hash`, then load it fully to prove the tensors fit the card.
    pub fn seal(dir: &Path) -> Result<Self, CodecError> {
        let card_path = dir.join(CARD_FILE);
        let text = std::fs::read_to_string(&card_path)
            .map_err(|source| CodecError::Read { file: card_path.clone(), source })?;
        let mut card: CodecCard = serde_json::from_str(&text)
            .map_err(|e| CodecError::bad_file(&card_path, format!("not a codec card: {e}")))?;
        let weights = dir.join(&card.weights_file);
        let bytes = std::fs::read(&weights).map_err(|source| CodecError::Read { file: weights.clone(), source })?;
        card.weights_sha256 = sha256_hex(&bytes);
        let card = card.seal()?;
        card.check(&card_path)?;
        card.save(&card_path)?;
        Self::load(dir)
    }

    fn check_interface(&self, rows: usize, q0: &JointVector) -> Result<(), CodecError> {
        if self.card.architecture.latent_dim != HAND_LATENT_DIM {
            return Err(CodecError::Input(format!(
                "codec latent width is {}, the 32-D policy interface needs {HAND_LATENT_DIM}",
                self.card.architecture.latent_dim
            )));
        }
        if rows != self.horizon() {
            return Err(CodecError::Input(format!(
                "chunk has {rows} frames, the codec takes exactly {}",
                self.horizon()
            )));
        }
        if !q0.is_finite() {
            return Err(CodecError::Input("q0 has a non-finite value".into()));
        }
        Ok(())
    }

    /// `E`: latent chunk (H x 32) of absolute commands `commands` (H frames after `q0`).
    pub fn encode_chunk(
        &self,
        q0: &JointVector,
        commands: &[JointVector],
    ) -> Result<Vec<[f32; LATENT_DIM]>, CodecError> {
        self.check_interface(commands.len(), q0)?;
        let mut z = vec![[0.0f32; LATENT_DIM]; commands.len()];
        let encode_hand = |side: Side| -> Result<Vec<f32>, CodecError> {
            let hand = Block::hand(side);
            let q0h: Vec<f32> = q0.block(hand).iter().map(|v| *v as f32).collect();
            let actions: Vec<f32> = commands
                .iter()
                .flat_map(|c| c.block(hand).iter().zip(q0.block(hand)).map(|(c, b)| (c - b) as f32))
                .collect();
            self.hand(side).encode(&q0h, &actions)
        };
        // The hands are independent: one per core.
        let (left, right) = rayon::join(|| encode_hand(Side::Left), || encode_hand(Side::Right));
        for (side, mu) in [(Side::Left, left?), (Side::Right, right?)] {
            let (arm, hand) = (Block::arm(side), Block::hand(side));
            for ((row, cmd), m) in z.iter_mut().zip(commands).zip(mu.chunks_exact(HAND_LATENT_DIM)) {
                for (dst, (c, b)) in row[arm.latent_range()].iter_mut().zip(cmd.block(arm).iter().zip(q0.block(arm))) {
                    *dst = (c - b) as f32;
                }
                row[hand.latent_range()].copy_from_slice(m);
            }
        }
        Ok(z)
    }

    /// `D` and `q_cmd = q0 + a`: H absolute commands from a latent chunk. Hand latents are first
    /// clamped to the envelope b^z; arm latents are joint offsets from q0.
    pub fn decode_chunk(&self, latent: &[[f32; LATENT_DIM]], q0: &JointVector) -> Result<Vec<JointVector>, CodecError> {
        self.check_interface(latent.len(), q0)?;
        if latent.iter().flatten().any(|v| !v.is_finite()) {
            return Err(CodecError::Input("latent chunk has a non-finite value".into()));
        }
        let decode_hand = |side: Side| -> Result<Vec<f32>, CodecError> {
            let hand = Block::hand(side);
            let q0h: Vec<f32> = q0.block(hand).iter().map(|v| *v as f32).collect();
            let zh: Vec<f32> = latent.iter().flat_map(|z| z[hand.latent_range()].iter().copied()).collect();
            self.hand(side).decode(&q0h, &zh, true)
        };
        let (left, right) = rayon::join(|| decode_hand(Side::Left), || decode_hand(Side::Right));
        let mut out = vec![*q0; latent.len()];
        for (side, a) in [(Side::Left, left?), (Side::Right, right?)] {
            let (arm, hand) = (Block::arm(side), Block::hand(side));
            for ((q, z), a) in out.iter_mut().zip(latent).zip(a.chunks_exact(HAND_DOF)) {
                for (dst, dz) in q.block_mut(arm).iter_mut().zip(&z[arm.latent_range()]) {
                    *dst += f64::from(*dz);
                }
                for (dst, da) in q.block_mut(hand).iter_mut().zip(a) {
                    *dst += f64::from(*da);
                }
            }
        }
        Ok(out)
    }
}

impl crate::latent::LatentDecoder for ActionCodec {
    fn decode(&self, latent: &[[f32; LATENT_DIM]], q0: &JointVector) -> Result<Vec<JointVector>, String> {
        self.decode_chunk(latent, q0).map_err(|e| e.to_string())
    }

    fn describe(&self) -> String {
        self.card.codec_id()
    }
}
