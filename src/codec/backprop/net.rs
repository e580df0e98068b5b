//! One encoder or decoder ([`crate::codec::model::HandNet`]) as plain weight vectors: the
//! forward that records what the backward needs, the backward, and the copies to and from burn.

use super::attention::Heads;
use super::ops::{Normed, add_into, dense, dense_input_grad, dense_weight_grads, gelu, layer_norm, mul_into};
use crate::codec::CodecError;
use crate::codec::fast::values;
use crate::codec::model::{self, HandNet, tensor1, tensor2};
use burn::module::Param;
use burn::tensor::Device;

#[derive(Clone)]
pub(super) struct Dense {
    w: Vec<f32>,
    b: Vec<f32>,
}

impl Dense {
    fn from(d: &model::Dense) -> Result<Self, CodecError> {
        Ok(Dense { w: values(d.weight.val())?, b: values(d.bias.val())? })
    }

    fn to_burn(&self, device: &Device) -> model::Dense {
        let d_out = self.b.len();
        model::Dense {
            weight: Param::from_tensor(tensor2(self.w.clone(), [self.w.len() / d_out, d_out], device)),
            bias: Param::from_tensor(tensor1(self.b.clone(), device)),
        }
    }

    fn forward(&self, x: &[f32], rows: usize) -> Vec<f32> {
        dense(x, rows, &self.w, &self.b)
    }

    /// Adds the weights' gradients to `grad` and returns the input's.
    fn backward(&self, x: &[f32], dy: &[f32], rows: usize, grad: &mut Dense) -> Vec<f32> {
        self.backward_weights(x, dy, rows, grad);
        dense_input_grad(dy, rows, &self.w, self.b.len())
    }

    /// Adds the weights' gradients to `grad` only (an input that needs none).
    fn backward_weights(&self, x: &[f32], dy: &[f32], rows: usize, grad: &mut Dense) {
        dense_weight_grads(x, dy, rows, &mut grad.w, &mut grad.b);
    }
}

#[derive(Clone)]
pub(super) struct Norm {
    g: Vec<f32>,
    b: Vec<f32>,
}

impl Norm {
    fn from(n: &model::Norm) -> Result<Self, CodecError> {
        Ok(Norm { g: values(n.gamma.val())?, b: values(n.beta.val())? })
    }

    fn to_burn(&self, device: &Device) -> model::Norm {
        model::Norm {
            gamma: Param::from_tensor(tensor1(self.g.clone(), device)),
            beta: Param::from_tensor(tensor1(self.b.clone(), device)),
        }
    }

    fn forward(&self, x: &[f32]) -> Normed {
        layer_norm(x, &self.g, &self.b)
    }

    fn backward(&self, normed: &Normed, dy: &[f32], grad: &mut Norm) -> Vec<f32> {
        normed.backward(dy, &self.g, &mut grad.g, &mut grad.b)
    }
}

#[derive(Clone)]
pub(super) struct Block {
    norm1: Norm,
    qkv: Dense,
    out: Dense,
    norm2: Norm,
    fc1: Dense,
    fc2: Dense,
}

/// What a block's backward needs from its forward.
struct BlockTape {
    norm1: Normed,
    qkv: Vec<f32>,
    probs: Vec<f32>,
    ctx: Vec<f32>,
    norm2: Normed,
    /// GELU's slope at the MLP's hidden layer, and its output.
    slope: Vec<f32>,
    activated: Vec<f32>,
}

impl Block {
    fn forward(&self, mut x: Vec<f32>, heads: Heads) -> (Vec<f32>, BlockTape) {
        let rows = heads.samples * heads.tokens;
        let norm1 = self.norm1.forward(&x);
        let qkv = self.qkv.forward(&norm1.y, rows);
        let (ctx, probs) = heads.forward(&qkv);
        add_into(&mut x, &self.out.forward(&ctx, rows));
        let norm2 = self.norm2.forward(&x);
        let hidden = self.fc1.forward(&norm2.y, rows);
        let (activated, slope) = gelu(&hidden);
        add_into(&mut x, &self.fc2.forward(&activated, rows));
        (x, BlockTape { norm1, qkv, probs, ctx, norm2, slope, activated })
    }

    /// The input's gradient from the output's (`dx`), adding the weights' gradients to `grad`.
    fn backward(&self, tape: &BlockTape, mut dx: Vec<f32>, heads: Heads, grad: &mut Block) -> Vec<f32> {
        let rows = heads.samples * heads.tokens;
        let mut dhidden = self.fc2.backward(&tape.activated, &dx, rows, &mut grad.fc2);
        mul_into(&mut dhidden, &tape.slope);
        let dnorm2 = self.fc1.backward(&tape.norm2.y, &dhidden, rows, &mut grad.fc1);
        add_into(&mut dx, &self.norm2.backward(&tape.norm2, &dnorm2, &mut grad.norm2));
        let dctx = self.out.backward(&tape.ctx, &dx, rows, &mut grad.out);
        let dqkv = heads.backward(&tape.qkv, &tape.probs, &dctx);
        let dnorm1 = self.qkv.backward(&tape.norm1.y, &dqkv, rows, &mut grad.qkv);
        add_into(&mut dx, &self.norm1.backward(&tape.norm1, &dnorm1, &mut grad.norm1));
        dx
    }
}

/// An encoder or decoder's weights, in [`HandNet`]'s layout (`[in, out]` matrices).
#[derive(Clone)]
pub(super) struct Net {
    frame_in: Dense,
    time_embed: Vec<f32>,
    cond_in: Dense,
    cond_hidden: Dense,
    embed_norm: Norm,
    blocks: Vec<Block>,
    final_norm: Norm,
    head: Dense,
    horizon: usize,
    heads: usize,
}

/// What the net's backward needs from its forward.
pub(super) struct Tape {
    input: Vec<f32>,
    cond: Vec<f32>,
    cond_slope: Vec<f32>,
    cond_activated: Vec<f32>,
    embed: Normed,
    blocks: Vec<BlockTape>,
    last: Normed,
    frames: Vec<f32>,
    samples: usize,
}

impl Net {
    pub(super) fn from_burn(net: &HandNet) -> Result<Self, CodecError> {
        let blocks = net
            .blocks
            .iter()
            .map(|b| {
                Ok(Block {
                    norm1: Norm::from(&b.norm1)?,
                    qkv: Dense::from(&b.qkv)?,
                    out: Dense::from(&b.out)?,
                    norm2: Norm::from(&b.norm2)?,
                    fc1: Dense::from(&b.fc1)?,
                    fc2: Dense::from(&b.fc2)?,
                })
            })
            .collect::<Result<Vec<_>, CodecError>>()?;
        Ok(Net {
            frame_in: Dense::from(&net.frame_in)?,
            time_embed: values(net.time_embed.val())?,
            cond_in: Dense::from(&net.cond_in)?,
            cond_hidden: Dense::from(&net.cond_hidden)?,
            embed_norm: Norm::from(&net.embed_norm)?,
            blocks,
            final_norm: Norm::from(&net.final_norm)?,
            head: Dense::from(&net.head)?,
            horizon: net.time_embed.dims()[0],
            heads: net.blocks.first().map_or(1, |b| b.heads),
        })
    }

    pub(super) fn to_burn(&self, device: &Device) -> HandNet {
        let d = self.width();
        HandNet {
            frame_in: self.frame_in.to_burn(device),
            time_embed: Param::from_tensor(tensor2(self.time_embed.clone(), [self.horizon, d], device)),
            cond_in: self.cond_in.to_burn(device),
            cond_hidden: self.cond_hidden.to_burn(device),
            embed_norm: self.embed_norm.to_burn(device),
            blocks: self
                .blocks
                .iter()
                .map(|b| model::Block {
                    norm1: b.norm1.to_burn(device),
                    qkv: b.qkv.to_burn(device),
                    out: b.out.to_burn(device),
                    norm2: b.norm2.to_burn(device),
                    fc1: b.fc1.to_burn(device),
                    fc2: b.fc2.to_burn(device),
                    heads: self.heads,
                })
                .collect(),
            final_norm: self.final_norm.to_burn(device),
            head: self.head.to_burn(device),
        }
    }

    fn width(&self) -> usize {
        self.embed_norm.g.len()
    }

    /// The same shapes, all zeros: the gradient accumulator.
    pub(super) fn zeros_like(&self) -> Net {
        let mut zero = self.clone();
        for t in zero.tensors_mut() {
            t.fill(0.0);
        }
        zero
    }

    /// Every weight tensor, in one fixed order (the optimizer's and the gradient sum's).
    pub(super) fn tensors_mut(&mut self) -> Vec<&mut Vec<f32>> {
        let mut out = Vec::new();
        let Net { frame_in, time_embed, cond_in, cond_hidden, embed_norm, blocks, final_norm, head, .. } = self;
        out.extend([&mut frame_in.w, &mut frame_in.b, time_embed, &mut cond_in.w, &mut cond_in.b]);
        out.extend([&mut cond_hidden.w, &mut cond_hidden.b, &mut embed_norm.g, &mut embed_norm.b]);
        for b in blocks {
            out.extend([&mut b.norm1.g, &mut b.norm1.b, &mut b.qkv.w, &mut b.qkv.b, &mut b.out.w, &mut b.out.b]);
            out.extend([&mut b.norm2.g, &mut b.norm2.b, &mut b.fc1.w, &mut b.fc1.b, &mut b.fc2.w, &mut b.fc2.b]);
        }
        out.extend([&mut final_norm.g, &mut final_norm.b, &mut head.w, &mut head.b]);
        out
    }

    /// `input`: `samples x H x in`, `cond`: `samples x cond` (standardized); returns
    /// `samples x H x out` and the tape.
    pub(super) fn forward(&self, input: &[f32], cond: &[f32], samples: usize) -> (Vec<f32>, Tape) {
        let (h, d) = (self.horizon, self.width());
        let t = h + 1;
        let frames_in = self.frame_in.forward(input, samples * h);
        let cond_hidden = self.cond_in.forward(cond, samples);
        let (cond_activated, cond_slope) = gelu(&cond_hidden);
        let c = self.cond_hidden.forward(&cond_activated, samples);
        let mut tokens = vec![0.0f32; samples * t * d];
        for s in 0..samples {
            let seq = &mut tokens[s * t * d..(s + 1) * t * d];
            seq[..d].copy_from_slice(&c[s * d..(s + 1) * d]);
            for ((dst, src), pos) in seq[d..]
                .chunks_exact_mut(d)
                .zip(frames_in[s * h * d..(s + 1) * h * d].chunks_exact(d))
                .zip(self.time_embed.chunks_exact(d))
            {
                for j in 0..d {
                    dst[j] = src[j] + pos[j];
                }
            }
        }
        let embed = self.embed_norm.forward(&tokens);
        let heads = Heads { samples, tokens: t, heads: self.heads, d };
        let mut x = embed.y.clone();
        let mut blocks = Vec::with_capacity(self.blocks.len());
        for block in &self.blocks {
            let (next, tape) = block.forward(x, heads);
            x = next;
            blocks.push(tape);
        }
        let last = self.final_norm.forward(&x);
        let mut frames = Vec::with_capacity(samples * h * d);
        for s in 0..samples {
            frames.extend_from_slice(&last.y[(s * t + 1) * d..(s + 1) * t * d]);
        }
        let out = self.head.forward(&frames, samples * h);
        let tape = Tape {
            input: input.to_vec(),
            cond: cond.to_vec(),
            cond_slope,
            cond_activated,
            embed,
            blocks,
            last,
            frames,
            samples,
        };
        (out, tape)
    }

    /// Adds the weights' gradients for the output gradient `dout` to `grad`; returns the input's
    /// gradient when `want_input`.
    pub(super) fn backward(&self, tape: &Tape, dout: &[f32], grad: &mut Net, want_input: bool) -> Option<Vec<f32>> {
        let (h, d, samples) = (self.horizon, self.width(), tape.samples);
        let t = h + 1;
        let dframes = self.head.backward(&tape.frames, dout, samples * h, &mut grad.head);
        let mut dlast = vec![0.0f32; samples * t * d];
        for s in 0..samples {
            dlast[(s * t + 1) * d..(s + 1) * t * d].copy_from_slice(&dframes[s * h * d..(s + 1) * h * d]);
        }
        let mut dx = self.final_norm.backward(&tape.last, &dlast, &mut grad.final_norm);
        let heads = Heads { samples, tokens: t, heads: self.heads, d };
        for ((block, block_tape), block_grad) in self.blocks.iter().zip(&tape.blocks).zip(&mut grad.blocks).rev() {
            dx = block.backward(block_tape, dx, heads, block_grad);
        }
        let dtokens = self.embed_norm.backward(&tape.embed, &dx, &mut grad.embed_norm);
        let mut dcond = Vec::with_capacity(samples * d);
        let mut dframes_in = Vec::with_capacity(samples * h * d);
        for seq in dtokens.chunks_exact(t * d) {
            dcond.extend_from_slice(&seq[..d]);
            dframes_in.extend_from_slice(&seq[d..]);
            add_into(&mut grad.time_embed, &seq[d..]);
        }
        let mut dcond_activated =
            self.cond_hidden.backward(&tape.cond_activated, &dcond, samples, &mut grad.cond_hidden);
        mul_into(&mut dcond_activated, &tape.cond_slope);
        self.cond_in.backward_weights(&tape.cond, &dcond_activated, samples, &mut grad.cond_in);
        if want_input {
            Some(self.frame_in.backward(&tape.input, &dframes_in, samples * h, &mut grad.frame_in))
        } else {
            self.frame_in.backward_weights(&tape.input, &dframes_in, samples * h, &mut grad.frame_in);
            None
        }
    }
}
