//! The RL-token readout (paper eq. rltoken and eq. readout-loss): the frozen policy's final
//! image-token features `eta_1..M` with a learned token `xi_rl` appended pass a small
//! bidirectional Transformer `g_phi`; its output at the appended place, projected by `W_rl`, is
//! `h_rl`. It is trained by reconstructing `eta` with an autoregressive decoder `d_psi` (teacher
//! forcing on right-shifted features, causal self-attention, cross-attention to `h_rl`), the
//! prefix stop-gradiented; then `d_psi` is dropped and the readout frozen.
//!
//! Simplifications, stated: a `g_phi` block is self-attention and MLP (the paper's second
//! attention over the block's input sequence is left out), and cross-attention over the single
//! memory token `h_rl` is its value projection (softmax over one key is 1).

use crate::codec::init::Init;
use crate::codec::model::{Block, Dense, Norm, tensor2};
use burn::module::{Module, Param};
use burn::tensor::activation::{gelu, softmax};
use burn::tensor::{Device, Tensor, TensorData};

/// `xi_rl`, `g_phi` and `W_rl`: what is kept and frozen.
#[derive(Module, Debug)]
pub struct Readout {
    pub token: Param<Tensor<2>>,
    pub blocks: Vec<Block>,
    pub norm: Norm,
    pub project: Dense,
}

/// One causal block of `d_psi`.
#[derive(Module, Debug)]
pub struct CausalBlock {
    pub norm1: Norm,
    pub qkv: Dense,
    pub out: Dense,
    pub cross: Dense,
    pub norm2: Norm,
    pub fc1: Dense,
    pub fc2: Dense,
    pub heads: usize,
}

/// `d_psi`, used only while the readout trains.
#[derive(Module, Debug)]
pub struct ReadoutDecoder {
    /// The first input of the right-shifted sequence.
    pub start: Param<Tensor<2>>,
    pub pos: Param<Tensor<2>>,
    pub memory_in: Dense,
    pub blocks: Vec<CausalBlock>,
    pub norm: Norm,
    pub head: Dense,
}

/// Both, as one module for the optimiser.
#[derive(Module, Debug)]
pub struct ReadoutTraining {
    pub readout: Readout,
    pub decoder: ReadoutDecoder,
}

fn small(init: &mut Init, rows: usize, d: usize, device: &Device) -> Param<Tensor<2>> {
    Param::from_tensor(tensor2(init.normal(rows * d).into_iter().map(|v| 0.02 * v).collect(), [rows, d], device))
}

impl ReadoutTraining {
    /// Fresh readout and decoder for `tokens` image tokens of width `d`, `rl_dim` token width.
    pub fn init(
        d: usize,
        heads: usize,
        layers: usize,
        tokens: usize,
        rl_dim: usize,
        seed: u64,
        device: &Device,
    ) -> Self {
        let mut init = Init::new(seed);
        let readout = Readout {
            token: small(&mut init, 1, d, device),
            blocks: (0..layers).map(|_| Block::new(d, heads, 2, &mut init, device)).collect(),
            norm: Norm::init(d, device),
            project: Dense::init(d, rl_dim, &mut init, device),
        };
        let decoder = ReadoutDecoder {
            start: small(&mut init, 1, d, device),
            pos: small(&mut init, tokens, d, device),
            memory_in: Dense::init(rl_dim, d, &mut init, device),
            blocks: (0..layers)
                .map(|_| CausalBlock {
                    norm1: Norm::init(d, device),
                    qkv: Dense::init(d, 3 * d, &mut init, device),
                    out: Dense::init(d, d, &mut init, device),
                    cross: Dense::init(d, d, &mut init, device),
                    norm2: Norm::init(d, device),
                    fc1: Dense::init(d, 2 * d, &mut init, device),
                    fc2: Dense::init(2 * d, d, &mut init, device),
                    heads,
                })
                .collect(),
            norm: Norm::init(d, device),
            head: Dense::init(d, d, &mut init, device),
        };
        ReadoutTraining { readout, decoder }
    }

    /// The reconstruction loss of eq. readout-loss on image-token features `eta` `[B, M, d]`
    /// (detached here: the prefix is stop-gradiented).
    pub fn loss(&self, eta: Tensor<3>) -> Tensor<1> {
        let eta = eta.detach();
        let h = self.readout.forward(eta.clone());
        let pred = self.decoder.forward(h, eta.clone());
        (pred - eta).powi_scalar(2).mean().reshape([1])
    }
}

impl Readout {
    /// `h_rl` `[B, rl_dim]` of image-token features `[B, M, d]`.
    pub fn forward(&self, eta: Tensor<3>) -> Tensor<2> {
        let [b, m, d] = eta.dims();
        let token = self.token.val().unsqueeze_dim::<3>(0).repeat_dim(0, b);
        let mut x = Tensor::cat(vec![eta, token], 1);
        for block in &self.blocks {
            x = block.forward(x);
        }
        let last = self.norm.forward(x).narrow(1, m, 1).reshape([b, d]);
        self.project.forward(last)
    }
}

impl ReadoutDecoder {
    /// Predictions of `eta_i` from `eta_<i` and `h_rl`, `[B, M, d]`.
    fn forward(&self, h_rl: Tensor<2>, eta: Tensor<3>) -> Tensor<3> {
        let [b, m, d] = eta.dims();
        let start = self.start.val().unsqueeze_dim::<3>(0).repeat_dim(0, b);
        let shifted = Tensor::cat(vec![start, eta.narrow(1, 0, m - 1)], 1);
        let mut x = shifted + self.pos.val().unsqueeze_dim::<3>(0);
        let memory = self.memory_in.forward(h_rl).reshape([b, 1, d]);
        let mask = causal_mask(m, &x.device());
        for block in &self.blocks {
            x = block.forward(x, memory.clone(), mask.clone());
        }
        self.head.forward(self.norm.forward(x))
    }
}

/// 0 on and below the diagonal, a large negative number above: added to attention scores.
fn causal_mask(m: usize, device: &Device) -> Tensor<2> {
    let values = (0..m * m).map(|k| if k % m > k / m { -1e9f32 } else { 0.0 }).collect();
    Tensor::from_data(TensorData::new(values, [m, m]), device)
}

impl CausalBlock {
    fn forward(&self, x: Tensor<3>, memory: Tensor<3>, mask: Tensor<2>) -> Tensor<3> {
        let [b, t, d] = x.dims();
        let (h, dh) = (self.heads, d / self.heads);
        let qkv = self.qkv.forward(self.norm1.forward(x.clone())).reshape([b, t, 3 * h, dh]).swap_dims(1, 2);
        let q = qkv.clone().narrow(1, 0, h);
        let k = qkv.clone().narrow(1, h, h);
        let v = qkv.narrow(1, 2 * h, h);
        let scores = q.matmul(k.swap_dims(2, 3)).mul_scalar(1.0 / (dh as f64).sqrt())
            + mask.unsqueeze_dim::<3>(0).unsqueeze_dim::<4>(0);
        let ctx = softmax(scores, 3).matmul(v).swap_dims(1, 2).reshape([b, t, d]);
        let x = x + self.out.forward(ctx);
        // Cross-attention to the single memory token: every position receives its value.
        let x = x + self.cross.forward(memory);
        let y = self.fc2.forward(gelu(self.fc1.forward(self.norm2.forward(x.clone()))));
        x + y
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::model::tensor3;
    use crate::config::SftConfig;
    use crate::vla::net::{PolicyNet, PolicyShape, PrefixInput};
    use burn::optim::GradientsParams;

    #[test]
    fn the_readout_learns_while_the_prefix_is_stop_gradiented() {
        let device = Device::flex().autodiff();
        let config = SftConfig::tiny_for_tests();
        let shape = PolicyShape::new(&config, vec!["head".into()], 32, 4);
        let policy = PolicyNet::init(&shape, 1, &device);
        let mut rng = Init::new(2);
        let b = 3;
        let prefix = policy.prefix(PrefixInput {
            patches: tensor3(
                rng.normal(b * shape.image_tokens() * shape.patch_dim()),
                [b, shape.image_tokens(), shape.patch_dim()],
                &device,
            ),
            state: tensor2(rng.normal(b * 54), [b, 54], &device),
            prompt: tensor3(vec![0.5; b * 2 * 8], [b, 2, 8], &device),
        });
        let eta = prefix.narrow(1, 0, shape.image_tokens());
        let training = ReadoutTraining::init(16, 2, 2, shape.image_tokens(), 12, 3, &device);
        let loss = training.loss(eta);
        let mut grads = loss.backward();
        let policy_grads = GradientsParams::from_module(&mut grads, &policy);
        assert!(policy_grads.is_empty(), "the frozen prefix got {} gradients", policy_grads.len());
        let readout_grads = GradientsParams::from_module(&mut grads, &training);
        assert!(readout_grads.len() > 10, "only {} readout tensors got gradients", readout_grads.len());
        let g = readout_grads.get::<2>(training.readout.project.weight.id).expect("W_rl has a gradient");
        assert!(g.abs().sum().into_data().try_to_vec::<f32>().unwrap()[0] > 0.0);
    }

    #[test]
    fn the_decoder_sees_only_earlier_features() {
        let device = Device::flex();
        let training = ReadoutTraining::init(8, 2, 1, 5, 4, 9, &device);
        let eta: Vec<f32> = Init::new(4).normal(5 * 8);
        let h = training.readout.forward(tensor3(eta.clone(), [1, 5, 8], &device));
        let predict = |eta: &[f32]| {
            let out = training.decoder.forward(h.clone(), tensor3(eta.to_vec(), [1, 5, 8], &device));
            out.into_data().try_to_vec::<f32>().unwrap()
        };
        let base = predict(&eta);
        let bumped = |k: usize| {
            let mut e = eta.clone();
            // Not a uniform shift, which the LayerNorms would remove.
            e[k * 8..(k + 1) * 8].iter_mut().enumerate().for_each(|(j, v)| *v += j as f32 - 3.5);
            predict(&e)
        };
        let same = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5);
        // Teacher forcing on right-shifted features: the last feature is never an input.
        assert!(same(&base, &bumped(4)));
        // Causal: feature 2 is the input of position 3, so positions 0..=2 do not see it.
        let after = bumped(2);
        assert!(same(&base[..3 * 8], &after[..3 * 8]));
        assert!(!same(&base[3 * 8..], &after[3 * 8..]));
    }
}
