//! The inference path: the same network as [`HandNet`], as plain loops around `gemm` on weights
//! copied out once. Why: at batch 1 a burn forward is ~100 small dispatched ops (0.64 ms per
//! hand, and two hands on two threads did not overlap); this runs a hand in 0.44 ms and both
//! hands in parallel (0.53 ms a chunk). Training keeps using burn; a unit
//! test pins the two paths to the same numbers.

use super::CodecError;
use super::model::{Dense, HandNet, NORM_EPS, Norm};

/// A tensor's values, copied out.
pub(crate) fn values<const D: usize>(t: burn::tensor::Tensor<D>) -> Result<Vec<f32>, CodecError> {
    t.into_data().try_to_vec::<f32>().map_err(|e| CodecError::Backend(format!("{e:?}")))
}

/// `y = x W + b` with `W` row-major `[in, out]`.
#[derive(Clone)]
pub(crate) struct Lin {
    w: Vec<f32>,
    b: Vec<f32>,
    d_in: usize,
    d_out: usize,
}

impl Lin {
    pub(crate) fn from(d: &Dense) -> Result<Self, CodecError> {
        let [d_in, d_out] = d.weight.dims();
        Ok(Lin { w: values(d.weight.val())?, b: values(d.bias.val())?, d_in, d_out })
    }

    /// From a row-major `[d_in, d_out]` weight and a bias (a snapshot read back from the wire);
    /// `None` when the lengths disagree.
    pub(crate) fn from_parts(w: Vec<f32>, b: Vec<f32>, d_in: usize, d_out: usize) -> Option<Self> {
        (w.len() == d_in.checked_mul(d_out)? && b.len() == d_out).then_some(Lin { w, b, d_in, d_out })
    }

    /// Weight, bias and shape, for writing the layer out.
    pub(crate) fn parts(&self) -> (&[f32], &[f32], usize, usize) {
        (&self.w, &self.b, self.d_in, self.d_out)
    }

    /// Damage a weight, as a torn copy would (fault tests).
    #[cfg(test)]
    pub(crate) fn poison(&mut self) {
        self.b[0] = f32::NAN;
    }

    /// Input width.
    pub(crate) fn d_in(&self) -> usize {
        self.d_in
    }

    pub(crate) fn all_finite(&self) -> bool {
        self.w.iter().chain(&self.b).all(|v| v.is_finite())
    }

    /// `rows x in` -> `rows x out`.
    pub(crate) fn apply(&self, x: &[f32], rows: usize) -> Vec<f32> {
        // Big batches (encoding a session) use both cores; a single chunk stays on one.
        let parallelism = if rows * self.d_in * self.d_out >= 1 << 24 {
            gemm::Parallelism::Rayon(0)
        } else {
            gemm::Parallelism::None
        };
        let mut out = Vec::with_capacity(rows * self.d_out);
        for _ in 0..rows {
            out.extend_from_slice(&self.b);
        }
        // SAFETY: the three buffers are row-major with the stated sizes (checked by the caller's
        // shapes: x is rows x d_in, w is d_in x d_out, out is rows x d_out).
        unsafe {
            gemm::gemm(
                rows,
                self.d_out,
                self.d_in,
                out.as_mut_ptr(),
                1,
                self.d_out as isize,
                true,
                x.as_ptr(),
                1,
                self.d_in as isize,
                self.w.as_ptr(),
                1,
                self.d_out as isize,
                1.0f32,
                1.0f32,
                false,
                false,
                false,
                parallelism,
            );
        }
        out
    }
}

#[derive(Clone)]
pub(crate) struct Ln {
    g: Vec<f32>,
    b: Vec<f32>,
}

impl Ln {
    pub(crate) fn from(n: &Norm) -> Result<Self, CodecError> {
        Ok(Ln { g: values(n.gamma.val())?, b: values(n.beta.val())? })
    }

    /// From gain and bias; `None` when their lengths differ.
    pub(crate) fn from_parts(g: Vec<f32>, b: Vec<f32>) -> Option<Self> {
        (g.len() == b.len()).then_some(Ln { g, b })
    }

    pub(crate) fn parts(&self) -> (&[f32], &[f32]) {
        (&self.g, &self.b)
    }

    pub(crate) fn all_finite(&self) -> bool {
        self.g.iter().chain(&self.b).all(|v| v.is_finite())
    }

    pub(crate) fn apply(&self, x: &[f32]) -> Vec<f32> {
        let d = self.g.len();
        let mut out = vec![0.0f32; x.len()];
        for (row, o) in x.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
            let mean = row.iter().sum::<f32>() / d as f32;
            let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / d as f32;
            let inv = 1.0 / (var + NORM_EPS as f32).sqrt();
            for j in 0..d {
                o[j] = (row[j] - mean) * inv * self.g[j] + self.b[j];
            }
        }
        out
    }
}

/// e^x for f32 from plain arithmetic, so loops over it vectorize (libm's expf does not):
/// round-to-nearest by the 1.5 * 2^23 trick, Cody-Waite reduction, degree-6 Taylor polynomial.
/// Relative error below 3e-7 on the clamped range.
#[inline(always)]
pub(crate) fn exp_f32(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let n = (x * std::f32::consts::LOG2_E + MAGIC) - MAGIC;
    let r = x - n * 0.693_145_75 - n * 1.428_606_8e-6;
    let p = 1.0 + r * (1.0 + r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    f32::from_bits(((n as i32 + 127) << 23) as u32) * p
}

/// erf with |error| < 2e-7 (Abramowitz & Stegun 7.1.26), enough for f32 GELU.
#[inline(always)]
fn erf(x: f32) -> f32 {
    erf_and_gauss(x).0
}

/// erf(x) and the factor e^(-x^2) it is computed from (GELU's slope reuses it).
#[inline(always)]
pub(crate) fn erf_and_gauss(x: f32) -> (f32, f32) {
    let a = x.abs();
    let t = 1.0 / (1.0 + 0.327_591_1 * a);
    let poly = t * (0.254_829_6 + t * (-0.284_496_72 + t * (1.421_413_8 + t * (-1.453_152 + t * 1.061_405_4))));
    let gauss = exp_f32(-a * a);
    ((1.0 - poly * gauss).copysign(x), gauss)
}

fn gelu(x: &mut [f32]) {
    for v in x {
        *v = 0.5 * *v * (1.0 + erf(*v * std::f32::consts::FRAC_1_SQRT_2));
    }
}

struct FastBlock {
    norm1: Ln,
    qkv: Lin,
    out: Lin,
    norm2: Ln,
    fc1: Lin,
    fc2: Lin,
    heads: usize,
}

/// One encoder or decoder, ready for allocation-light CPU inference.
pub(crate) struct FastNet {
    frame_in: Lin,
    time_embed: Vec<f32>,
    cond_in: Lin,
    cond_hidden: Lin,
    embed_norm: Ln,
    blocks: Vec<FastBlock>,
    final_norm: Ln,
    head: Lin,
    horizon: usize,
    d: usize,
}

impl FastNet {
    /// Copy the weights out of a (non-autodiff) burn net.
    pub(crate) fn from_net(net: &HandNet) -> Result<Self, CodecError> {
        let [horizon, d] = net.time_embed.dims();
        let blocks = net
            .blocks
            .iter()
            .map(|b| {
                Ok(FastBlock {
                    norm1: Ln::from(&b.norm1)?,
                    qkv: Lin::from(&b.qkv)?,
                    out: Lin::from(&b.out)?,
                    norm2: Ln::from(&b.norm2)?,
                    fc1: Lin::from(&b.fc1)?,
                    fc2: Lin::from(&b.fc2)?,
                    heads: b.heads,
                })
            })
            .collect::<Result<Vec<_>, CodecError>>()?;
        Ok(FastNet {
            frame_in: Lin::from(&net.frame_in)?,
            time_embed: values(net.time_embed.val())?,
            cond_in: Lin::from(&net.cond_in)?,
            cond_hidden: Lin::from(&net.cond_hidden)?,
            embed_norm: Ln::from(&net.embed_norm)?,
            blocks,
            final_norm: Ln::from(&net.final_norm)?,
            head: Lin::from(&net.head)?,
            horizon,
            d,
        })
    }

    /// `x`: `b x H x in`, `cond`: `b x cond` (standardized), returns `b x H x out`. Shapes are
    /// the caller's contract ([`super::hand::HandCodec`] checks them).
    pub fn forward(&self, x: &[f32], cond: &[f32], b: usize) -> Vec<f32> {
        let (h, d) = (self.horizon, self.d);
        let t = h + 1;
        let frames = self.frame_in.apply(x, b * h);
        let mut c = self.cond_in.apply(cond, b);
        gelu(&mut c);
        let c = self.cond_hidden.apply(&c, b);
        let mut tokens = vec![0.0f32; b * t * d];
        for s in 0..b {
            tokens[s * t * d..s * t * d + d].copy_from_slice(&c[s * d..(s + 1) * d]);
            for k in 0..h {
                let dst = &mut tokens[(s * t + 1 + k) * d..(s * t + 2 + k) * d];
                let src = &frames[(s * h + k) * d..(s * h + k + 1) * d];
                let pos = &self.time_embed[k * d..(k + 1) * d];
                for j in 0..d {
                    dst[j] = src[j] + pos[j];
                }
            }
        }
        let mut x = self.embed_norm.apply(&tokens);
        for block in &self.blocks {
            block.forward(&mut x, b, t, d);
        }
        let x = self.final_norm.apply(&x);
        let mut frames_out = Vec::with_capacity(b * h * d);
        for s in 0..b {
            frames_out.extend_from_slice(&x[(s * t + 1) * d..(s + 1) * t * d]);
        }
        self.head.apply(&frames_out, b * h)
    }
}

impl FastBlock {
    fn forward(&self, x: &mut [f32], b: usize, t: usize, d: usize) {
        let qkv = self.qkv.apply(&self.norm1.apply(x), b * t);
        let heads = self.heads;
        let dh = d / heads;
        let scale = 1.0 / (dh as f32).sqrt();
        let mut ctx = vec![0.0f32; b * t * d];
        let mut scores = vec![0.0f32; t * t];
        let row = 3 * d;
        for s in 0..b {
            let base = s * t * row;
            for hd in 0..heads {
                let q = qkv[base + hd * dh..].as_ptr();
                let k = qkv[base + d + hd * dh..].as_ptr();
                let v = qkv[base + 2 * d + hd * dh..].as_ptr();
                // SAFETY: q/k/v point into qkv with row stride 3d and t rows of dh columns; the
                // score and context buffers are sized t x t and b x t x d.
                unsafe {
                    gemm::gemm(
                        t,
                        t,
                        dh,
                        scores.as_mut_ptr(),
                        1,
                        t as isize,
                        false,
                        q,
                        1,
                        row as isize,
                        k,
                        row as isize,
                        1,
                        0.0f32,
                        scale,
                        false,
                        false,
                        false,
                        gemm::Parallelism::None,
                    );
                }
                for r in scores.chunks_exact_mut(t) {
                    let m = r.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                    let mut sum = 0.0;
                    for v in r.iter_mut() {
                        *v = exp_f32(*v - m);
                    }
                    for v in r.iter() {
                        sum += *v;
                    }
                    let inv = 1.0 / sum;
                    for v in r.iter_mut() {
                        *v *= inv;
                    }
                }
                // SAFETY: as above; ctx rows of this sample and head start at s*t*d + hd*dh.
                unsafe {
                    gemm::gemm(
                        t,
                        dh,
                        t,
                        ctx[s * t * d + hd * dh..].as_mut_ptr(),
                        1,
                        d as isize,
                        false,
                        scores.as_ptr(),
                        1,
                        t as isize,
                        v,
                        1,
                        row as isize,
                        0.0f32,
                        1.0f32,
                        false,
                        false,
                        false,
                        gemm::Parallelism::None,
                    );
                }
            }
        }
        let attn = self.out.apply(&ctx, b * t);
        for (xi, a) in x.iter_mut().zip(&attn) {
            *xi += a;
        }
        let mut hidden = self.fc1.apply(&self.norm2.apply(x), b * t);
        gelu(&mut hidden);
        let mlp = self.fc2.apply(&hidden, b * t);
        for (xi, m) in x.iter_mut().zip(&mlp) {
            *xi += m;
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::codec::init::Init;
    use crate::codec::model::{tensor2, tensor3};
    use crate::codec::vae::{Architecture, HandVae};
    use crate::config::CodecConfig;
    use burn::tensor::Device;

    #[test]
    fn exp_and_erf_are_accurate() {
        for i in -2000..2000 {
            let x = i as f32 * 0.01;
            let e = exp_f32(x);
            assert!(((e - x.exp()) / x.exp()).abs() < 1e-6, "exp({x}) = {e}");
        }
        let erf_ref = [(0.0f32, 0.0f32), (0.5, 0.520_499_9), (1.0, 0.842_700_8), (-2.0, -0.995_322_3), (4.0, 1.0)];
        for (x, want) in erf_ref {
            assert!((erf(x) - want).abs() < 3e-7, "erf({x})");
        }
    }

    #[test]
    fn fast_path_matches_burn() {
        let device = Device::flex();
        let arch =
            Architecture::from_config(&CodecConfig { d_model: 32, layers: 2, heads: 4, ..Default::default() }, 32);
        let vae = HandVae::init(&arch, 9, &device);
        let mut rng = Init::new(2);
        for (net, in_dim) in [(&vae.encoder, 20usize), (&vae.decoder, 9)] {
            let b = 3;
            let x = rng.normal(b * 32 * in_dim);
            let c = rng.normal(b * 20);
            let fast = FastNet::from_net(net).unwrap().forward(&x, &c, b);
            let slow = net.forward(tensor3(x, [b, 32, in_dim], &device), tensor2(c, [b, 20], &device));
            let slow = slow.into_data().try_to_vec::<f32>().unwrap();
            assert_eq!(fast.len(), slow.len());
            let err = fast.iter().zip(&slow).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            assert!(err < 2e-4, "fast and burn paths differ by {err}");
        }
    }
}
