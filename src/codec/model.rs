//! The per-hand chunk Transformer (paper Table model_zoo (a), Table codec-comparison "Chunk
//! Transformer"): one [`HandNet`] is the encoder (20 -> 2 x latent per frame) and one the decoder
//! (latent -> 20 per frame).
//!
//! Tokens: `[q0, frame_1 .. frame_H]`. A frame token is `frame_in(x_t) + time_embed[t]` (a learned
//! table of exactly H rows, so the codec only takes full-horizon chunks). The q0 token is a small
//! MLP of the standardized chunk-start hand state, so the net can condition on where the hand is.
//! All H+1 tokens pass an embedding LayerNorm, `layers` pre-LN blocks (bidirectional multi-head
//! attention, GELU MLP), a final LayerNorm, and a linear head read on the H frame tokens.
//!
//! Parameters are stored in burn's `[in, out]` layout; [`super::weights`] converts to the
//! PyTorch `[out, in]` layout of the model file.

use super::init::Init;
use burn::module::{Module, Param};
use burn::tensor::activation::gelu;
use burn::tensor::module::{attention, layer_norm, linear};
use burn::tensor::ops::AttentionModuleOptions;
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

/// LayerNorm epsilon (PyTorch's default, so a PyTorch-trained file behaves the same).
pub(crate) const NORM_EPS: f64 = 1e-5;

/// The shape of one encoder or decoder.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct NetShape {
    /// Per-frame input width (20 for the encoder, the latent width for the decoder).
    pub in_dim: usize,
    /// Per-frame output width (2 x latent for the encoder: mu then logvar; 20 for the decoder).
    pub out_dim: usize,
    /// Width of the conditioning input q0 (20).
    pub cond_dim: usize,
    /// Frames per chunk H.
    pub horizon: usize,
    pub d_model: usize,
    pub layers: usize,
    pub heads: usize,
    pub mlp_ratio: usize,
}

impl NetShape {
    /// Exact parameter count of a net of this shape.
    pub fn param_count(&self) -> usize {
        let d = self.d_model;
        let dense = |i: usize, o: usize| i * o + o;
        let block = self.block_param_count();
        dense(self.in_dim, d)
            + self.horizon * d
            + dense(self.cond_dim, d)
            + dense(d, d)
            + 2 * d
            + self.layers * block
            + 2 * d
            + dense(d, self.out_dim)
    }
}

impl NetShape {
    /// Parameters of one Transformer block of this shape.
    pub(crate) fn block_param_count(&self) -> usize {
        let (d, m) = (self.d_model, self.mlp_ratio * self.d_model);
        let dense = |i: usize, o: usize| i * o + o;
        2 * (2 * d) + dense(d, 3 * d) + dense(d, d) + dense(d, m) + dense(m, d)
    }
}

/// An affine map `x W + b`, `W` stored `[in, out]`.
#[derive(Module, Debug)]
pub struct Dense {
    pub weight: Param<Tensor<2>>,
    pub bias: Param<Tensor<1>>,
}

impl Dense {
    pub(crate) fn init(d_in: usize, d_out: usize, init: &mut Init, device: &Device) -> Self {
        // PyTorch's nn.Linear default: U(-1/sqrt(in), 1/sqrt(in)) for weight and bias.
        let bound = 1.0 / (d_in as f32).sqrt();
        Dense {
            weight: Param::from_tensor(tensor2(init.uniform(d_in * d_out, bound), [d_in, d_out], device)),
            bias: Param::from_tensor(tensor1(init.uniform(d_out, bound), device)),
        }
    }

    /// Apply to `[.., in]`.
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        linear(x, self.weight.val(), Some(self.bias.val()))
    }
}

/// LayerNorm over the last axis with learned scale and shift.
#[derive(Module, Debug)]
pub struct Norm {
    pub gamma: Param<Tensor<1>>,
    pub beta: Param<Tensor<1>>,
}

impl Norm {
    pub(crate) fn init(d: usize, device: &Device) -> Self {
        Norm {
            gamma: Param::from_tensor(tensor1(vec![1.0; d], device)),
            beta: Param::from_tensor(tensor1(vec![0.0; d], device)),
        }
    }

    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        layer_norm(x, self.gamma.val(), Some(self.beta.val()), NORM_EPS)
    }
}

/// One pre-LN Transformer block: `x += attn(norm1(x)); x += mlp(norm2(x))`.
#[derive(Module, Debug)]
pub struct Block {
    pub norm1: Norm,
    /// Fused query, key and value projections, output `[q | k | v]`, each head-major.
    pub qkv: Dense,
    pub out: Dense,
    pub norm2: Norm,
    pub fc1: Dense,
    pub fc2: Dense,
    pub heads: usize,
}

impl Block {
    pub(crate) fn init(shape: &NetShape, init: &mut Init, device: &Device) -> Self {
        Block::new(shape.d_model, shape.heads, shape.mlp_ratio, init, device)
    }

    /// A block of width `d` with `heads` heads and an MLP `mlp_ratio` times as wide.
    pub(crate) fn new(d: usize, heads: usize, mlp_ratio: usize, init: &mut Init, device: &Device) -> Self {
        Block {
            norm1: Norm::init(d, device),
            qkv: Dense::init(d, 3 * d, init, device),
            out: Dense::init(d, d, init, device),
            norm2: Norm::init(d, device),
            fc1: Dense::init(d, mlp_ratio * d, init, device),
            fc2: Dense::init(mlp_ratio * d, d, init, device),
            heads,
        }
    }

    pub(crate) fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let qkv = self.qkv.forward(self.norm1.forward(x.clone()));
        // Bidirectional: no mask, every frame attends to every frame and to q0.
        self.attend_and_mix(x, qkv, 0)
    }

    /// The block on `x` whose tokens also attend to `context` (which the block does not update):
    /// queries come from `x`, keys and values from `[context; x]`.
    pub(crate) fn forward_attending(&self, x: Tensor<3>, context: Tensor<3>) -> Tensor<3> {
        let skip = context.dims()[1];
        let qkv = self.qkv.forward(self.norm1.forward(Tensor::cat(vec![context, x.clone()], 1)));
        self.attend_and_mix(x, qkv, skip)
    }

    /// Attention of `x`'s tokens (rows `skip..` of `qkv`) over every row of `qkv`, then the MLP.
    fn attend_and_mix(&self, x: Tensor<3>, qkv: Tensor<3>, skip: usize) -> Tensor<3> {
        let [batch, tokens, d] = x.dims();
        let keys = qkv.dims()[1];
        let heads = self.heads;
        let head_dim = d / heads;
        // [B, K, 3d] -> [B, 3h, K, dh]: query heads, then key heads, then value heads.
        let qkv = qkv.reshape([batch, keys, 3 * heads, head_dim]).swap_dims(1, 2);
        let q = qkv.clone().narrow(1, 0, heads).narrow(2, skip, tokens);
        let k = qkv.clone().narrow(1, heads, heads);
        let v = qkv.narrow(1, 2 * heads, heads);
        let ctx = attention(q, k, v, None, None, AttentionModuleOptions::default());
        let ctx = ctx.swap_dims(1, 2).reshape([batch, tokens, d]);
        let x = x + self.out.forward(ctx);
        let h = self.fc2.forward(gelu(self.fc1.forward(self.norm2.forward(x.clone()))));
        x + h
    }
}

/// An encoder or a decoder of one hand.
#[derive(Module, Debug)]
pub struct HandNet {
    pub frame_in: Dense,
    /// Learned temporal embedding, `[H, d]`.
    pub time_embed: Param<Tensor<2>>,
    pub cond_in: Dense,
    pub cond_hidden: Dense,
    pub embed_norm: Norm,
    pub blocks: Vec<Block>,
    pub final_norm: Norm,
    pub head: Dense,
}

impl HandNet {
    /// A freshly initialised net; the same `seed` always gives the same weights.
    pub fn init(shape: &NetShape, seed: u64, device: &Device) -> Self {
        let mut init = Init::new(seed);
        let d = shape.d_model;
        HandNet {
            frame_in: Dense::init(shape.in_dim, d, &mut init, device),
            time_embed: Param::from_tensor(tensor2(sinusoid_table(shape.horizon, d), [shape.horizon, d], device)),
            cond_in: Dense::init(shape.cond_dim, d, &mut init, device),
            cond_hidden: Dense::init(d, d, &mut init, device),
            embed_norm: Norm::init(d, device),
            blocks: (0..shape.layers).map(|_| Block::init(shape, &mut init, device)).collect(),
            final_norm: Norm::init(d, device),
            head: Dense::init(d, shape.out_dim, &mut init, device),
        }
    }

    /// Set the bias of head outputs `range` (the encoder's log sigma^2 half) to `value`.
    pub(crate) fn with_head_bias(mut self, range: std::ops::Range<usize>, value: f32, device: &Device) -> Self {
        let mut bias = self.head.bias.val().into_data().try_to_vec::<f32>().unwrap_or_default();
        for b in bias.get_mut(range).into_iter().flatten() {
            *b = value;
        }
        self.head.bias = Param::from_tensor(tensor1(bias, device));
        self
    }

    /// `x`: `[B, H, in]` standardized frames; `cond`: `[B, cond]` standardized q0.
    /// Returns `[B, H, out]`.
    pub fn forward(&self, x: Tensor<3>, cond: Tensor<2>) -> Tensor<3> {
        let [batch, horizon, _] = x.dims();
        let d = self.time_embed.dims()[1];
        let frames = self.frame_in.forward(x) + self.time_embed.val().unsqueeze_dim::<3>(0);
        let c = self.cond_hidden.forward(gelu(self.cond_in.forward(cond))).reshape([batch, 1, d]);
        let mut h = self.embed_norm.forward(Tensor::cat(vec![c, frames], 1));
        for block in &self.blocks {
            h = block.forward(h);
        }
        let h = self.final_norm.forward(h).narrow(1, 1, horizon);
        self.head.forward(h)
    }
}

/// Fixed sin/cos table used to initialise the learned temporal embedding.
pub(crate) fn sinusoid_table(horizon: usize, d: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; horizon * d];
    for t in 0..horizon {
        for i in 0..d / 2 {
            let freq = 1.0 / 10_000f64.powf(2.0 * i as f64 / d as f64);
            let angle = t as f64 * freq;
            out[t * d + 2 * i] = angle.sin() as f32;
            out[t * d + 2 * i + 1] = angle.cos() as f32;
        }
    }
    out
}

/// A rank-2 tensor from row-major values.
pub fn tensor2(values: Vec<f32>, shape: [usize; 2], device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(values, shape), device)
}

/// A rank-1 tensor.
pub(crate) fn tensor1(values: Vec<f32>, device: &Device) -> Tensor<1> {
    let n = values.len();
    Tensor::from_data(TensorData::new(values, [n]), device)
}

/// A rank-3 tensor from row-major values.
pub fn tensor3(values: Vec<f32>, shape: [usize; 3], device: &Device) -> Tensor<3> {
    Tensor::from_data(TensorData::new(values, shape), device)
}
