//! The policy network: a small VLA in pi0's shape. Prefix tokens (image patches of the three
//! views, one state token, the prompt's word tokens) pass a bidirectional Transformer, the "vision
//! language" backbone whose final features are the prefix features `eta`; an action expert of the
//! same width then reads a noisy action chunk `x_t` (H tokens), the flow time, and attends to the
//! prefix in every block, returning the velocity `v(x_t, t, o)` per frame.
//!
//! Parameters are in burn's `[in, out]` layout (see [`crate::codec::model`]'s building blocks).

use crate::codec::init::Init;
use crate::codec::model::{Block, Dense, Norm, sinusoid_table, tensor2};
use crate::config::SftConfig;
use burn::module::{Module, Param};
use burn::tensor::activation::gelu;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

/// What fixes the network's shapes (the `architecture` of the policy card).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyShape {
    /// Camera names, in the order their views enter the prefix.
    pub cameras: Vec<String>,
    pub image_size: usize,
    pub patch: usize,
    /// Width of the proprioceptive state (54).
    pub state_dim: usize,
    pub prompt_tokens: usize,
    pub prompt_vocab: usize,
    /// Per-frame action width: 32 (latent) or 54 (raw joint increments).
    pub action_dim: usize,
    pub horizon: usize,
    pub d_model: usize,
    pub prefix_layers: usize,
    pub expert_layers: usize,
    pub heads: usize,
    pub mlp_ratio: usize,
}

impl PolicyShape {
    pub fn new(config: &SftConfig, cameras: Vec<String>, action_dim: usize, horizon: usize) -> Self {
        PolicyShape {
            cameras,
            image_size: config.image_size,
            patch: config.patch,
            state_dim: crate::layout::JOINT_DIM,
            prompt_tokens: config.prompt_tokens,
            prompt_vocab: config.prompt_vocab,
            action_dim,
            horizon,
            d_model: config.d_model,
            prefix_layers: config.prefix_layers,
            expert_layers: config.expert_layers,
            heads: config.heads,
            mlp_ratio: config.mlp_ratio,
        }
    }

    /// Image tokens per observation.
    pub fn image_tokens(&self) -> usize {
        self.cameras.len() * (self.image_size / self.patch).pow(2)
    }

    /// Values per patch.
    pub fn patch_dim(&self) -> usize {
        self.patch * self.patch * 3
    }

    /// Prefix tokens: images, state, prompt.
    pub fn prefix_tokens(&self) -> usize {
        self.image_tokens() + 1 + self.prompt_tokens
    }

    /// Structural sanity (a card may carry anything).
    pub(crate) fn validate(&self) -> Result<(), String> {
        if self.cameras.is_empty() || self.patch == 0 || self.image_size % self.patch != 0 {
            return Err("the policy needs at least one camera and patches that tile its views".into());
        }
        if self.heads == 0 || self.d_model % self.heads != 0 || self.d_model > 4096 {
            return Err(format!("{} heads do not divide d_model {}", self.heads, self.d_model));
        }
        if self.horizon == 0 || self.horizon > 1000 || self.prefix_layers > 64 || self.expert_layers > 64 {
            return Err("architecture is implausibly large or empty".into());
        }
        if self.state_dim != crate::layout::JOINT_DIM
            || ![crate::layout::LATENT_DIM, crate::layout::JOINT_DIM].contains(&self.action_dim)
        {
            return Err(format!("state {} / action {} widths do not fit this robot", self.state_dim, self.action_dim));
        }
        Ok(())
    }
}

/// The backbone and the action expert.
#[derive(Module, Debug)]
pub struct PolicyNet {
    pub patch_in: Dense,
    /// Learned embedding of each image token's view and place, `[image tokens, d]`.
    pub image_pos: Param<Tensor<2>>,
    pub state_in: Dense,
    /// Word embeddings, `[vocab, d]`, read through one-hot rows.
    pub prompt_table: Param<Tensor<2>>,
    pub prompt_pos: Param<Tensor<2>>,
    pub prefix_embed_norm: Norm,
    pub prefix_blocks: Vec<Block>,
    pub prefix_norm: Norm,
    /// Prefix features into the expert.
    pub context_in: Dense,
    pub action_in: Dense,
    pub action_pos: Param<Tensor<2>>,
    /// Flow-time embedding: sinusoid features, then an MLP.
    pub time_in: Dense,
    pub time_hidden: Dense,
    pub expert_blocks: Vec<Block>,
    pub expert_norm: Norm,
    pub action_out: Dense,
}

/// One batch of observations, as tensors.
pub struct PrefixInput {
    /// `[B, image tokens, patch dim]`, values in [-1, 1].
    pub patches: Tensor<3>,
    /// `[B, 54]`, normalised.
    pub state: Tensor<2>,
    /// `[B, prompt tokens, vocab]`, one-hot.
    pub prompt: Tensor<3>,
}

impl PolicyNet {
    /// Fresh weights; the same `seed` gives the same weights on every backend.
    pub fn init(shape: &PolicyShape, seed: u64, device: &Device) -> Self {
        let mut init = Init::new(seed);
        let d = shape.d_model;
        let block = |init: &mut Init| Block::new(d, shape.heads, shape.mlp_ratio, init, device);
        let small = |init: &mut Init, n: usize| {
            let values = init.normal(n * d).into_iter().map(|v| 0.02 * v).collect();
            Param::from_tensor(tensor2(values, [n, d], device))
        };
        PolicyNet {
            patch_in: Dense::init(shape.patch_dim(), d, &mut init, device),
            image_pos: small(&mut init, shape.image_tokens()),
            state_in: Dense::init(shape.state_dim, d, &mut init, device),
            prompt_table: small(&mut init, shape.prompt_vocab),
            prompt_pos: small(&mut init, shape.prompt_tokens),
            prefix_embed_norm: Norm::init(d, device),
            prefix_blocks: (0..shape.prefix_layers).map(|_| block(&mut init)).collect(),
            prefix_norm: Norm::init(d, device),
            context_in: Dense::init(d, d, &mut init, device),
            action_in: Dense::init(shape.action_dim, d, &mut init, device),
            action_pos: Param::from_tensor(tensor2(sinusoid_table(shape.horizon, d), [shape.horizon, d], device)),
            time_in: Dense::init(d, d, &mut init, device),
            time_hidden: Dense::init(d, d, &mut init, device),
            expert_blocks: (0..shape.expert_layers).map(|_| block(&mut init)).collect(),
            expert_norm: Norm::init(d, device),
            action_out: Dense::init(d, shape.action_dim, &mut init, device),
        }
    }

    /// The prefix features `eta`, `[B, prefix tokens, d]`.
    pub fn prefix(&self, input: PrefixInput) -> Tensor<3> {
        let [batch, _, _] = input.patches.dims();
        let d = self.image_pos.dims()[1];
        let images = self.patch_in.forward(input.patches) + self.image_pos.val().unsqueeze_dim::<3>(0);
        let state = self.state_in.forward(input.state).reshape([batch, 1, d]);
        let prompt = input.prompt.matmul(self.prompt_table.val().unsqueeze_dim::<3>(0))
            + self.prompt_pos.val().unsqueeze_dim::<3>(0);
        let mut h = self.prefix_embed_norm.forward(Tensor::cat(vec![images, state, prompt], 1));
        for block in &self.prefix_blocks {
            h = block.forward(h);
        }
        self.prefix_norm.forward(h)
    }

    /// The velocity `[B, H, A]` at noisy chunks `x_t` `[B, H, A]`, flow-time features `time`
    /// `[B, d]` (see [`flow_time_features`]) and prefix features `[B, P, d]`.
    pub fn velocity(&self, prefix: Tensor<3>, x_t: Tensor<3>, time: Tensor<2>) -> Tensor<3> {
        let [batch, _, _] = x_t.dims();
        let d = self.action_pos.dims()[1];
        let context = self.context_in.forward(prefix);
        let t = self.time_hidden.forward(gelu(self.time_in.forward(time))).reshape([batch, 1, d]);
        let mut h = self.action_in.forward(x_t) + self.action_pos.val().unsqueeze_dim::<3>(0) + t;
        for block in &self.expert_blocks {
            h = block.forward_attending(h, context.clone());
        }
        self.action_out.forward(self.expert_norm.forward(h))
    }
}

/// Sinusoid features of flow times (`d` values per time, frequencies 1 to 1000).
pub fn flow_time_features(times: &[f32], d: usize) -> Vec<f32> {
    let half = d / 2;
    let mut out = vec![0.0f32; times.len() * d];
    for (row, &t) in out.chunks_exact_mut(d).zip(times) {
        for i in 0..half {
            let freq = 1000f64.powf(i as f64 / half.max(1) as f64);
            let angle = f64::from(t) * freq;
            row[2 * i] = angle.sin() as f32;
            row[2 * i + 1] = angle.cos() as f32;
        }
    }
    out
}
