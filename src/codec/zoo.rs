//! The other neural compression methods of the paper's comparison (Table model_zoo, Fig.
//! codec-analysis (a)), each at the table's architecture and parameter count, so that a team can
//! check the choice of the chunk Transformer on its own hand data:
//!
//! - Frame MLP: each frame alone, 20 -> 128 -> 64 -> latent and back (a plain autoencoder);
//! - Frame Transformer: each frame alone as five finger tokens of four joints with learned finger
//!   positions, 2 pre-LN blocks of width 64 (4 heads, MLP x2), mean-pooled to the latent; the
//!   decoder reads five learned finger queries plus the latent (a VAE);
//! - Chunk MLP: the whole flattened chunk with q0, two hidden layers of 512 per side (a VAE).
//!
//! Hidden layers are `Dense -> LayerNorm -> GELU`; with the LayerNorms the counts are the table's.
//! Training takes the windows, standardization, loss and checkpoint rule of the chunk Transformer
//! (`super::train`), so the methods differ only in the network.

use super::CodecError;
use super::data::{HandWindows, Standardizer};
use super::init::Init;
use super::loss::{CodecLoss, kl_divergence};
use super::metrics::mae_per_joint_deg;
use super::model::{Block, Dense, NetShape, Norm, tensor2, tensor3};
use crate::config::CodecConfig;
use crate::layout::{FINGERS, HAND_DOF, JOINTS_PER_FINGER};
use burn::module::{Module, Param};
use burn::optim::{AdamWConfig, GradientsParams};
use burn::tensor::activation::gelu;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

/// The neural methods trained here (Frame PCA and the chunk Transformer live elsewhere).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ZooMethod {
    FrameMlp,
    FrameTransformer,
    ChunkMlp,
}

impl ZooMethod {
    pub const ALL: [ZooMethod; 3] = [ZooMethod::FrameMlp, ZooMethod::FrameTransformer, ZooMethod::ChunkMlp];

    /// The method's name in reports (as serialized).
    pub fn name(&self) -> &'static str {
        match self {
            ZooMethod::FrameMlp => "frame_mlp",
            ZooMethod::FrameTransformer => "frame_transformer",
            ZooMethod::ChunkMlp => "chunk_mlp",
        }
    }

    /// Encoder and decoder parameter counts at `latent` dims and `horizon` frames.
    pub fn param_counts(&self, latent: usize, horizon: usize) -> (usize, usize) {
        let h = horizon;
        match self {
            ZooMethod::FrameMlp => (mlp_params(&[HAND_DOF, 128, 64, latent]), mlp_params(&[latent, 64, 128, HAND_DOF])),
            ZooMethod::FrameTransformer => {
                let body = FRAME_LAYERS * finger_shape(latent).block_param_count() + 2 * FRAME_WIDTH;
                let enc = dense(JOINTS_PER_FINGER, FRAME_WIDTH)
                    + FINGERS * FRAME_WIDTH
                    + body
                    + dense(FRAME_WIDTH, 2 * latent);
                let dec =
                    dense(latent, FRAME_WIDTH) + FINGERS * FRAME_WIDTH + body + dense(FRAME_WIDTH, JOINTS_PER_FINGER);
                (enc, dec)
            }
            ZooMethod::ChunkMlp => (
                mlp_params(&[h * HAND_DOF + HAND_DOF, CHUNK_WIDTH, CHUNK_WIDTH, 2 * h * latent]),
                mlp_params(&[h * latent + HAND_DOF, CHUNK_WIDTH, CHUNK_WIDTH, h * HAND_DOF]),
            ),
        }
    }

    /// The paper trains the frame methods at 1e-3 and the chunk methods at 3e-4: that ratio
    /// over `[codec] learning_rate`.
    fn learning_rate_scale(&self) -> f64 {
        match self {
            ZooMethod::ChunkMlp => 1.0,
            _ => 1e-3 / 3e-4,
        }
    }
}

const FRAME_WIDTH: usize = 64;
const FRAME_LAYERS: usize = 2;
const CHUNK_WIDTH: usize = 512;
/// The frame Transformer's KL weight, warmed up linearly over its first steps (paper: 2000).
const FRAME_KL_WEIGHT: f64 = 1e-3;
const FRAME_KL_WARMUP_STEPS: usize = 2000;

fn dense(i: usize, o: usize) -> usize {
    i * o + o
}

/// Dense layers through `widths`, a LayerNorm after each hidden one.
fn mlp_params(widths: &[usize]) -> usize {
    let hidden: usize = widths[1..widths.len() - 1].iter().map(|w| 2 * w).sum();
    widths.windows(2).map(|w| dense(w[0], w[1])).sum::<usize>() + hidden
}

fn finger_shape(latent: usize) -> NetShape {
    NetShape {
        in_dim: JOINTS_PER_FINGER,
        out_dim: latent,
        cond_dim: 0,
        horizon: FINGERS,
        d_model: FRAME_WIDTH,
        layers: FRAME_LAYERS,
        heads: 4,
        mlp_ratio: 2,
    }
}

/// `Dense -> LayerNorm -> GELU` hidden layers and a linear output.
#[derive(Module, Debug)]
pub struct Mlp {
    pub layers: Vec<Dense>,
    pub norms: Vec<Norm>,
}

impl Mlp {
    fn init(widths: &[usize], init: &mut Init, device: &Device) -> Self {
        Mlp {
            layers: widths.windows(2).map(|w| Dense::init(w[0], w[1], init, device)).collect(),
            norms: widths[1..widths.len() - 1].iter().map(|w| Norm::init(*w, device)).collect(),
        }
    }

    fn forward(&self, mut x: Tensor<2>) -> Tensor<2> {
        for (layer, norm) in self.layers.iter().zip(&self.norms) {
            x = gelu(norm.forward(layer.forward(x)));
        }
        match self.layers.last() {
            Some(last) => last.forward(x),
            None => x,
        }
    }
}

/// Five finger tokens through pre-LN blocks and a final LayerNorm.
#[derive(Module, Debug)]
pub struct FingerStack {
    pub positions: Param<Tensor<2>>,
    pub blocks: Vec<Block>,
    pub final_norm: Norm,
}

impl FingerStack {
    fn init(latent: usize, init: &mut Init, device: &Device) -> Self {
        let shape = finger_shape(latent);
        FingerStack {
            positions: Param::from_tensor(tensor2(
                init.uniform(FINGERS * FRAME_WIDTH, 0.02),
                [FINGERS, FRAME_WIDTH],
                device,
            )),
            blocks: (0..FRAME_LAYERS).map(|_| Block::init(&shape, init, device)).collect(),
            final_norm: Norm::init(FRAME_WIDTH, device),
        }
    }

    /// `tokens`: `[N, 5, width]` before the positions are added.
    fn forward(&self, tokens: Tensor<3>) -> Tensor<3> {
        let mut h = tokens + self.positions.val().unsqueeze_dim::<3>(0);
        for block in &self.blocks {
            h = block.forward(h);
        }
        self.final_norm.forward(h)
    }
}

/// An MLP encoder and decoder.
#[derive(Module, Debug)]
pub struct MlpPair {
    pub encoder: Mlp,
    pub decoder: Mlp,
}

/// The frame Transformer: joints to finger tokens and back, a head to the latent and back.
#[derive(Module, Debug)]
pub struct FingerNet {
    pub joints_in: Dense,
    pub encoder: FingerStack,
    pub head: Dense,
    pub latent_in: Dense,
    pub decoder: FingerStack,
    pub joints_out: Dense,
}

/// The networks of one method, one hand.
#[derive(Module, Debug)]
pub enum ZooNet {
    FrameMlp(MlpPair),
    FrameTransformer(FingerNet),
    ChunkMlp(MlpPair),
}

impl ZooNet {
    pub fn init(method: ZooMethod, latent: usize, horizon: usize, seed: u64, device: &Device) -> Self {
        let mut init = Init::new(seed);
        let init = &mut init;
        let h = horizon;
        match method {
            ZooMethod::FrameMlp => ZooNet::FrameMlp(MlpPair {
                encoder: Mlp::init(&[HAND_DOF, 128, 64, latent], init, device),
                decoder: Mlp::init(&[latent, 64, 128, HAND_DOF], init, device),
            }),
            ZooMethod::FrameTransformer => ZooNet::FrameTransformer(FingerNet {
                joints_in: Dense::init(JOINTS_PER_FINGER, FRAME_WIDTH, init, device),
                encoder: FingerStack::init(latent, init, device),
                head: Dense::init(FRAME_WIDTH, 2 * latent, init, device),
                latent_in: Dense::init(latent, FRAME_WIDTH, init, device),
                decoder: FingerStack::init(latent, init, device),
                joints_out: Dense::init(FRAME_WIDTH, JOINTS_PER_FINGER, init, device),
            }),
            ZooMethod::ChunkMlp => ZooNet::ChunkMlp(MlpPair {
                encoder: Mlp::init(&[h * HAND_DOF + HAND_DOF, CHUNK_WIDTH, CHUNK_WIDTH, 2 * h * latent], init, device),
                decoder: Mlp::init(&[h * latent + HAND_DOF, CHUNK_WIDTH, CHUNK_WIDTH, h * HAND_DOF], init, device),
            }),
        }
    }

    /// `x`: `[B, H, 20]`, `q0`: `[B, 20]` (standardized). The latent mean `[B, H, L]` (per frame;
    /// the chunk MLP's chunk latent is laid out as H frames of L too) and, for a VAE, log sigma^2.
    pub fn encode(&self, x: Tensor<3>, q0: Tensor<2>, latent: usize) -> (Tensor<3>, Option<Tensor<3>>) {
        let [b, h, _] = x.dims();
        let split = |out: Tensor<3>| (out.clone().narrow(2, 0, latent), Some(out.narrow(2, latent, latent)));
        match self {
            ZooNet::FrameMlp(MlpPair { encoder, .. }) => {
                (encoder.forward(x.reshape([b * h, HAND_DOF])).reshape([b, h, latent]), None)
            }
            ZooNet::FrameTransformer(FingerNet { joints_in, encoder, head, .. }) => {
                let tokens = joints_in.forward(x.reshape([b * h, FINGERS, JOINTS_PER_FINGER]));
                let pooled = encoder.forward(tokens).mean_dim(1).reshape([b * h, FRAME_WIDTH]);
                split(head.forward(pooled).reshape([b, h, 2 * latent]))
            }
            ZooNet::ChunkMlp(MlpPair { encoder, .. }) => {
                let flat = Tensor::cat(vec![x.reshape([b, h * HAND_DOF]), q0], 1);
                split(encoder.forward(flat).reshape([b, h, 2 * latent]))
            }
        }
    }

    /// `z`: `[B, H, L]` -> standardized frames `[B, H, 20]`.
    pub fn decode(&self, z: Tensor<3>, q0: Tensor<2>) -> Tensor<3> {
        let [b, h, l] = z.dims();
        match self {
            ZooNet::FrameMlp(MlpPair { decoder, .. }) => {
                decoder.forward(z.reshape([b * h, l])).reshape([b, h, HAND_DOF])
            }
            ZooNet::FrameTransformer(FingerNet { latent_in, decoder, joints_out, .. }) => {
                // Each finger query reads the frame's latent, added to it.
                let tokens =
                    latent_in.forward(z.reshape([b * h, l])).reshape([b * h, 1, FRAME_WIDTH]).repeat_dim(1, FINGERS);
                joints_out.forward(decoder.forward(tokens)).reshape([b, h, HAND_DOF])
            }
            ZooNet::ChunkMlp(MlpPair { decoder, .. }) => {
                let flat = Tensor::cat(vec![z.reshape([b, h * l]), q0], 1);
                decoder.forward(flat).reshape([b, h, HAND_DOF])
            }
        }
    }
}

/// What training one method on one hand gave.
#[derive(Clone, Debug)]
pub struct ZooResult {
    /// Held-out MAE per joint (degrees) of the checkpoint chosen on validation.
    pub val_mae_deg: Vec<f64>,
    pub best_step: usize,
}

/// Held-out windows the checkpoint is chosen on, at most (as for the chunk Transformer).
const CHECKPOINT_WINDOWS: usize = super::train::CHECKPOINT_VAL_WINDOWS;

/// Train `method` for one hand on `train` (chosen on `val`), with the chunk Transformer's loss,
/// standardization, batch sampling and cosine schedule, seeded by `seed`.
#[allow(clippy::too_many_arguments)]
pub fn train_zoo(
    method: ZooMethod,
    config: &CodecConfig,
    train: &HandWindows,
    val: &HandWindows,
    steps: usize,
    batch: usize,
    seed: u64,
    device: &Device,
) -> Result<ZooResult, CodecError> {
    super::train::keep_freed_memory();
    let (h, l) = (train.horizon, config.latent_dim);
    let stats = Standardizer::fit(train)?;
    let (mut xa, mut xq) = (train.actions.clone(), train.q0.clone());
    stats.normalize_actions(&mut xa);
    stats.normalize_q0(&mut xq);
    let inference = device.clone();
    let device = device.clone().autodiff();
    let mut model = Some(ZooNet::init(method, l, h, seed, &device));
    let mut optim = AdamWConfig::new().with_weight_decay(config.weight_decay as f32).with_epsilon(1e-8).init();
    let loss_fn = CodecLoss::new(config, &device);
    let mut rng = Init::new(seed ^ 0x200);
    let val_pick = val.select(&super::train::evenly_spaced(val.len(), CHECKPOINT_WINDOWS));
    let chunk = h * HAND_DOF;
    let eval_every = config.eval_every.max(1);
    let mut best: Option<(f64, usize, ZooNet)> = None;
    let (mut bx, mut bq) = (vec![0.0f32; batch * chunk], vec![0.0f32; batch * HAND_DOF]);
    for step in 0..steps {
        for i in 0..batch {
            let k = rng.index(train.len());
            bx[i * chunk..(i + 1) * chunk].copy_from_slice(&xa[k * chunk..(k + 1) * chunk]);
            bq[i * HAND_DOF..(i + 1) * HAND_DOF].copy_from_slice(&xq[k * HAND_DOF..(k + 1) * HAND_DOF]);
        }
        let net = model.take().ok_or_else(|| CodecError::Backend("the trainer lost its model".into()))?;
        let x = tensor3(bx.clone(), [batch, h, HAND_DOF], &device);
        let q = tensor2(bq.clone(), [batch, HAND_DOF], &device);
        let (mu, logvar) = net.encode(x.clone(), q.clone(), l);
        let (z, kl) = match logvar {
            Some(lv) => {
                let lv = lv.clamp(-10.0, 4.0);
                let eps = tensor3(rng.normal(batch * h * l), [batch, h, l], &device);
                (mu.clone() + lv.clone().mul_scalar(0.5).exp() * eps, Some(kl_divergence(mu, lv)))
            }
            None => (mu, None),
        };
        let mut loss = loss_fn.reconstruction(net.decode(z, q), x);
        if let Some(kl) = kl {
            loss = loss + kl.mul_scalar(kl_weight(method, config, step, steps));
        }
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        let lr = config.learning_rate_at(step, steps) * method.learning_rate_scale();
        model = Some(optim.step(lr, net, grads));
        let done = step + 1;
        if done % eval_every == 0 || done == steps {
            let net = model.as_ref().map(|m| m.valid()).ok_or_else(|| CodecError::Backend("no model".into()))?;
            let mae = super::metrics::pooled(&val_mae(&net, &stats, &val_pick, l, &inference)?);
            if best.as_ref().is_none_or(|(m, _, _)| mae < *m) {
                best = Some((mae, done, net));
            }
        }
    }
    let (_, best_step, net) = best.ok_or_else(|| CodecError::Data("training ran no steps".into()))?;
    Ok(ZooResult { val_mae_deg: val_mae(&net, &stats, val, l, &inference)?, best_step })
}

fn kl_weight(method: ZooMethod, config: &CodecConfig, step: usize, steps: usize) -> f64 {
    match method {
        ZooMethod::FrameTransformer => {
            let warmup = FRAME_KL_WARMUP_STEPS.min(steps / 2).max(1);
            FRAME_KL_WEIGHT * (step as f64 / warmup as f64).min(1.0)
        }
        _ => config.kl_beta(step),
    }
}

/// MAE per joint (degrees) of reconstructing `windows` through the latent mean.
fn val_mae(
    net: &ZooNet,
    stats: &Standardizer,
    windows: &HandWindows,
    latent: usize,
    device: &Device,
) -> Result<Vec<f64>, CodecError> {
    let (n, h) = (windows.len(), windows.horizon);
    let mut out = Vec::with_capacity(windows.actions.len());
    for start in (0..n).step_by(256) {
        let b = (n - start).min(256);
        let mut x = windows.actions[start * h * HAND_DOF..(start + b) * h * HAND_DOF].to_vec();
        let mut q = windows.q0[start * HAND_DOF..(start + b) * HAND_DOF].to_vec();
        stats.normalize_actions(&mut x);
        stats.normalize_q0(&mut q);
        let (x, q) = (tensor3(x, [b, h, HAND_DOF], device), tensor2(q, [b, HAND_DOF], device));
        let (mu, _) = net.encode(x, q.clone(), latent);
        let mut rec =
            net.decode(mu, q).into_data().try_to_vec::<f32>().map_err(|e| CodecError::Backend(format!("{e:?}")))?;
        stats.denormalize_actions(&mut rec);
        out.extend(rec);
    }
    Ok(mae_per_joint_deg(&out, &windows.actions))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_methods_have_the_parameter_counts_of_table_model_zoo() {
        // Table model_zoo: Frame MLP 11.9 K / 11.9 K, Frame Transformer 68.9 K / 68.3 K, Chunk MLP
        // 0.90 M / 0.75 M (nine latent dims, H = 32).
        let counts = ZooMethod::ALL.map(|m| m.param_counts(9, 32));
        assert_eq!(counts, [(11_913, 11_924), (68_882, 68_292), (898_624, 751_232)]);
        let device = Device::flex();
        for method in ZooMethod::ALL {
            let net = ZooNet::init(method, 9, 32, 0, &device);
            let (enc, dec) = method.param_counts(9, 32);
            assert_eq!(net.num_params(), enc + dec, "{method:?}");
        }
    }
}
