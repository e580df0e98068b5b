//! The policy's files: `policy.safetensors` (the EMA weights, f32, by parameter path) and
//! `card.json` (architecture, action space, normalisation, the codec it was trained with, the
//! data, the training curve), the codec's conventions.

use super::net::PolicyShape;
use super::params::NamedValues;
use super::samples::{ActionSpace, Normalization};
use crate::config::SftConfig;
use safetensors::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::Path;

pub const CARD_FILE: &str = "card.json";
pub const WEIGHTS_FILE: &str = "policy.safetensors";
pub const READOUT_FILE: &str = "readout.safetensors";
const FORMAT: &str = "dexloop-policy-1";

/// Where the training data came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DataInfo {
    pub episode_files: usize,
    pub demonstrations: usize,
    pub train_demonstrations: usize,
    pub chunks: usize,
    /// SHA-256 over the demonstrations' commands and states.
    pub data_hash: String,
    /// DAgger: the round and the share of each minibatch drawn from its new corrections.
    pub dagger_round: Option<u32>,
    pub alpha_new: Option<f64>,
}

/// How training went.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainingInfo {
    pub steps: usize,
    pub seed: u64,
    pub threads: usize,
    pub elapsed_s: f64,
    pub final_loss: f64,
    /// (step, validation loss of the EMA weights).
    pub val_curve: Vec<(usize, f64)>,
    /// (step, training loss averaged since the previous point).
    pub train_curve: Vec<(usize, f64)>,
    pub config: SftConfig,
}

/// The frozen RL-token readout of the policy (its decoder `d_psi` is not kept).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReadoutInfo {
    pub rl_token_dim: usize,
    /// Blocks of `g_phi` (and of the discarded `d_psi`).
    pub layers: usize,
    pub steps: usize,
    pub elapsed_s: f64,
    /// (update, reconstruction loss of the EMA readout on held-out observations).
    pub val_curve: Vec<(usize, f64)>,
    pub data_hash: String,
    pub weights_file: String,
    pub weights_sha256: String,
}

/// The model card.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyCard {
    pub format: String,
    pub architecture: PolicyShape,
    pub action_space: ActionSpace,
    pub normalization: Normalization,
    /// The codec's id ([`crate::codec::CodecCard::codec_id`]) for a latent policy; empty for raw.
    pub codec_id: String,
    pub parameters: usize,
    pub data: DataInfo,
    pub training: TrainingInfo,
    pub weights_file: String,
    pub weights_sha256: String,
    #[serde(default)]
    pub readout: Option<ReadoutInfo>,
}

impl PolicyCard {
    pub fn new(
        architecture: PolicyShape,
        action_space: ActionSpace,
        normalization: Normalization,
        codec_id: String,
        data: DataInfo,
        training: TrainingInfo,
    ) -> Self {
        PolicyCard {
            format: FORMAT.into(),
            architecture,
            action_space,
            normalization,
            codec_id,
            parameters: 0,
            data,
            training,
            weights_file: WEIGHTS_FILE.into(),
            weights_sha256: String::new(),
            readout: None,
        }
    }
}

/// Write `weights` to `path`; returns the file's SHA-256.
fn write_weights(path: &Path, weights: &NamedValues) -> anyhow::Result<String> {
    let mut meta = std::collections::BTreeMap::new();
    meta.insert("format".to_string(), FORMAT.to_string());
    crate::codec::weights::save_safetensors(path, weights, meta)?;
    Ok(crate::codec::data::hex(&Sha256::digest(std::fs::read(path)?)))
}

/// Write the card and the weights into `dir`.
pub fn save(dir: &Path, card: &mut PolicyCard, weights: &NamedValues) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)?;
    card.weights_sha256 = write_weights(&dir.join(WEIGHTS_FILE), weights)?;
    card.parameters = weights.values().map(|(_, v)| v.len()).sum();
    write_card(dir, card)
}

/// Add a trained readout to the policy in `dir` (its weights and the card's `readout`).
pub fn save_readout(
    dir: &Path,
    card: &mut PolicyCard,
    mut info: ReadoutInfo,
    weights: &NamedValues,
) -> anyhow::Result<()> {
    info.weights_file = READOUT_FILE.into();
    info.weights_sha256 = write_weights(&dir.join(READOUT_FILE), weights)?;
    card.readout = Some(info);
    write_card(dir, card)
}

fn write_card(dir: &Path, card: &PolicyCard) -> anyhow::Result<()> {
    std::fs::write(dir.join(CARD_FILE), serde_json::to_string_pretty(card)? + "\n")?;
    Ok(())
}

/// Read a weights file the card names, checked against its hash.
fn read_checked(dir: &Path, file: &str, sha256: &str) -> anyhow::Result<NamedValues> {
    let path = dir.join(file);
    let bytes = std::fs::read(&path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let sha = crate::codec::data::hex(&Sha256::digest(&bytes));
    anyhow::ensure!(
        sha == sha256,
        "{}: SHA-256 {sha} does not match the card's {sha256} (a changed or damaged file)",
        path.display()
    );
    read_weights(&path, &bytes)
}

/// Read and check a policy folder: the card, then the weights (and the readout's, if any)
/// against its hashes.
pub fn load(dir: &Path) -> anyhow::Result<(PolicyCard, NamedValues, Option<NamedValues>)> {
    let card_path = dir.join(CARD_FILE);
    let text = std::fs::read_to_string(&card_path).map_err(|e| {
        anyhow::anyhow!(
            "{}: {e} (is {} a policy folder from `dexloop policy train`?)",
            card_path.display(),
            dir.display()
        )
    })?;
    let card: PolicyCard =
        serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("{}: not a policy card: {e}", card_path.display()))?;
    anyhow::ensure!(
        card.format == FORMAT,
        "{}: format {:?}, this build reads {FORMAT:?}",
        card_path.display(),
        card.format
    );
    card.architecture.validate().map_err(|e| anyhow::anyhow!("{}: architecture: {e}", card_path.display()))?;
    anyhow::ensure!(
        card.architecture.action_dim == card.action_space.width(),
        "{}: action width {} does not fit the {:?} space",
        card_path.display(),
        card.architecture.action_dim,
        card.action_space
    );
    card.normalization
        .validate(card.action_space.width())
        .map_err(|e| anyhow::anyhow!("{}: {e}", card_path.display()))?;
    let weights = read_checked(dir, &card.weights_file, &card.weights_sha256)?;
    let readout = match &card.readout {
        Some(r) => Some(read_checked(dir, &r.weights_file, &r.weights_sha256)?),
        None => None,
    };
    Ok((card, weights, readout))
}

fn read_weights(path: &Path, bytes: &[u8]) -> anyhow::Result<NamedValues> {
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| anyhow::anyhow!("{}: not a safetensors file: {e}", path.display()))?;
    let mut out = NamedValues::new();
    for name in st.names() {
        let view = st.tensor(name)?;
        anyhow::ensure!(
            view.dtype() == Dtype::F32,
            "{}: {name}: dtype {:?}, expected F32",
            path.display(),
            view.dtype()
        );
        let v: Vec<f32> = view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        anyhow::ensure!(v.iter().all(|x| x.is_finite()), "{}: {name} has a non-finite value", path.display());
        out.insert(name.to_string(), (view.shape().to_vec(), v));
    }
    Ok(out)
}
