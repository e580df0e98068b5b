//! Bidirectional multi-head attention over each sample's `t` tokens, and its gradient. The
//! input is the fused `[q | k | v]` projection (each head-major, as [`crate::codec::model::Block`]
//! lays it out); the forward keeps the softmax weights for the backward.

use super::ops::{Product, dot, sum};
use crate::codec::fast::exp_f32;

/// The shape of one attention call: `samples` sequences of `tokens`, `heads` heads over width `d`.
#[derive(Clone, Copy)]
pub(super) struct Heads {
    pub samples: usize,
    pub tokens: usize,
    pub heads: usize,
    pub d: usize,
}

impl Heads {
    fn head_dim(&self) -> usize {
        self.d / self.heads
    }

    fn scale(&self) -> f32 {
        1.0 / (self.head_dim() as f32).sqrt()
    }

    /// Offset of sample `s`'s first `qkv` row, and of head `h`'s query, key and value columns.
    fn offsets(&self, s: usize, h: usize) -> (usize, usize, usize) {
        let base = s * self.tokens * 3 * self.d + h * self.head_dim();
        (base, base + self.d, base + 2 * self.d)
    }

    /// Context `samples*tokens x d` and the softmax weights `samples x heads x tokens x tokens`.
    pub(super) fn forward(&self, qkv: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let (t, d, dh, row) = (self.tokens, self.d, self.head_dim(), 3 * self.d);
        let mut ctx = vec![0.0f32; self.samples * t * d];
        let mut probs = vec![0.0f32; self.samples * self.heads * t * t];
        for s in 0..self.samples {
            for h in 0..self.heads {
                let (q, k, v) = self.offsets(s, h);
                let p = &mut probs[(s * self.heads + h) * t * t..][..t * t];
                Product { a: (&qkv[q..], row, 1), b: (&qkv[k..], 1, row), m: t, n: t, k: dh }.write(
                    p,
                    t,
                    false,
                    self.scale(),
                );
                for r in p.chunks_exact_mut(t) {
                    let max = r.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                    for x in r.iter_mut() {
                        *x = exp_f32(*x - max);
                    }
                    let inv = 1.0 / sum(r);
                    r.iter_mut().for_each(|x| *x *= inv);
                }
                let out = &mut ctx[s * t * d + h * dh..];
                Product { a: (&*p, t, 1), b: (&qkv[v..], row, 1), m: t, n: dh, k: t }.write(out, d, false, 1.0);
            }
        }
        (ctx, probs)
    }

    /// The gradient of `qkv` from the context's gradient `dctx`.
    pub(super) fn backward(&self, qkv: &[f32], probs: &[f32], dctx: &[f32]) -> Vec<f32> {
        let (t, d, dh, row) = (self.tokens, self.d, self.head_dim(), 3 * self.d);
        let mut dqkv = vec![0.0f32; qkv.len()];
        let mut dp = vec![0.0f32; t * t];
        for s in 0..self.samples {
            for h in 0..self.heads {
                let (q, k, v) = self.offsets(s, h);
                let p = &probs[(s * self.heads + h) * t * t..][..t * t];
                let dout = &dctx[s * t * d + h * dh..];
                // dV = P^T dO; dP = dO V^T.
                Product { a: (p, 1, t), b: (dout, d, 1), m: t, n: dh, k: t }.write(&mut dqkv[v..], row, false, 1.0);
                Product { a: (dout, d, 1), b: (&qkv[v..], 1, row), m: t, n: t, k: dh }.write(&mut dp, t, false, 1.0);
                // Softmax: dS = P (dP - rowsum(dP P)).
                for (g, w) in dp.chunks_exact_mut(t).zip(p.chunks_exact(t)) {
                    let along = dot(g, w);
                    for (x, &pw) in g.iter_mut().zip(w) {
                        *x = pw * (*x - along);
                    }
                }
                // dQ = scale dS K; dK = scale dS^T Q.
                let scale = self.scale();
                Product { a: (&dp, t, 1), b: (&qkv[k..], row, 1), m: t, n: dh, k: t }.write(
                    &mut dqkv[q..],
                    row,
                    false,
                    scale,
                );
                Product { a: (&dp, 1, t), b: (&qkv[q..], row, 1), m: t, n: dh, k: t }.write(
                    &mut dqkv[k..],
                    row,
                    false,
                    scale,
                );
            }
        }
        dqkv
    }
}
