//! The layers of the codec's nets with their hand-written gradients: a dense map, LayerNorm and
//! GELU, each a forward that keeps what its backward needs. Matrix products go through `gemm` on
//! one thread: the caller runs shards of the batch side by side instead.

use crate::codec::fast::erf_and_gauss;
use crate::codec::model::NORM_EPS;

/// `dst (m x n) = [dst +] a (m x k) * b (k x n)`, every matrix given by its row and column
/// strides, so a transpose is a swap of strides.
pub(super) struct Product<'a> {
    pub a: (&'a [f32], usize, usize),
    pub b: (&'a [f32], usize, usize),
    pub m: usize,
    pub n: usize,
    pub k: usize,
}

impl Product<'_> {
    /// Write (or with `accumulate`, add) `scale * a b` into `dst`, row stride `dst_rs`.
    pub(super) fn write(&self, dst: &mut [f32], dst_rs: usize, accumulate: bool, scale: f32) {
        let (a, a_rs, a_cs) = self.a;
        let (b, b_rs, b_cs) = self.b;
        let (m, n, k) = (self.m, self.n, self.k);
        if m == 0 || n == 0 {
            return;
        }
        let last = |rs: usize, cs: usize, rows: usize, cols: usize| (rows - 1) * rs + (cols.max(1) - 1) * cs;
        assert!(dst.len() > last(dst_rs, 1, m, n), "product output too short");
        if k > 0 {
            assert!(a.len() > last(a_rs, a_cs, m, k) && b.len() > last(b_rs, b_cs, k, n), "product input too short");
        }
        // SAFETY: the asserts above keep every index gemm touches inside the three slices, and
        // `dst` is borrowed mutably, so it cannot alias `a` or `b`.
        unsafe {
            gemm::gemm(
                m,
                n,
                k,
                dst.as_mut_ptr(),
                1,
                dst_rs as isize,
                accumulate,
                a.as_ptr(),
                a_cs as isize,
                a_rs as isize,
                b.as_ptr(),
                b_cs as isize,
                b_rs as isize,
                1.0f32,
                scale,
                false,
                false,
                false,
                gemm::Parallelism::None,
            );
        }
    }
}

/// `y = x W + b`, `W` row-major `[in, out]`.
pub(super) fn dense(x: &[f32], rows: usize, w: &[f32], b: &[f32]) -> Vec<f32> {
    let (d_out, d_in) = (b.len(), w.len() / b.len().max(1));
    let mut y = Vec::with_capacity(rows * d_out);
    for _ in 0..rows {
        y.extend_from_slice(b);
    }
    Product { a: (x, d_in, 1), b: (w, d_out, 1), m: rows, n: d_out, k: d_in }.write(&mut y, d_out, true, 1.0);
    y
}

/// The weight gradients of [`dense`]: adds `x^T dy` to `dw` and the column sums of `dy` to `db`.
pub(super) fn dense_weight_grads(x: &[f32], dy: &[f32], rows: usize, dw: &mut [f32], db: &mut [f32]) {
    let d_out = db.len();
    let d_in = dw.len() / d_out.max(1);
    Product { a: (x, 1, d_in), b: (dy, d_out, 1), m: d_in, n: d_out, k: rows }.write(dw, d_out, true, 1.0);
    for row in dy.chunks_exact(d_out) {
        add_into(db, row);
    }
}

/// The input gradient of [`dense`]: `dy W^T`.
pub(super) fn dense_input_grad(dy: &[f32], rows: usize, w: &[f32], d_out: usize) -> Vec<f32> {
    let d_in = w.len() / d_out.max(1);
    let mut dx = vec![0.0f32; rows * d_in];
    Product { a: (dy, d_out, 1), b: (w, 1, d_out), m: rows, n: d_in, k: d_out }.write(&mut dx, d_in, false, 1.0);
    dx
}

/// A LayerNorm's output with the normalized input and inverse deviation per row, for its backward.
pub(super) struct Normed {
    pub y: Vec<f32>,
    xhat: Vec<f32>,
    rstd: Vec<f32>,
}

/// LayerNorm over rows of width `gamma.len()` (biased variance, PyTorch's epsilon).
pub(super) fn layer_norm(x: &[f32], gamma: &[f32], beta: &[f32]) -> Normed {
    let d = gamma.len();
    let mut xhat = vec![0.0f32; x.len()];
    let mut y = vec![0.0f32; x.len()];
    let mut rstd = Vec::with_capacity(x.len() / d);
    for ((row, h), o) in x.chunks_exact(d).zip(xhat.chunks_exact_mut(d)).zip(y.chunks_exact_mut(d)) {
        let mean = sum(row) / d as f32;
        for j in 0..d {
            h[j] = row[j] - mean;
        }
        let inv = 1.0 / (dot(h, h) / d as f32 + NORM_EPS as f32).sqrt();
        for j in 0..d {
            h[j] *= inv;
            o[j] = h[j] * gamma[j] + beta[j];
        }
        rstd.push(inv);
    }
    Normed { y, xhat, rstd }
}

impl Normed {
    /// Adds to `dgamma` and `dbeta`, returns the input's gradient.
    pub(super) fn backward(&self, dy: &[f32], gamma: &[f32], dgamma: &mut [f32], dbeta: &mut [f32]) -> Vec<f32> {
        let d = gamma.len();
        let mut dx = vec![0.0f32; dy.len()];
        let rows = dy.chunks_exact(d).zip(self.xhat.chunks_exact(d)).zip(dx.chunks_exact_mut(d)).zip(&self.rstd);
        for (((g, h), out), &inv) in rows {
            for j in 0..d {
                dgamma[j] += g[j] * h[j];
                dbeta[j] += g[j];
                out[j] = g[j] * gamma[j];
            }
            let (mean_g, mean_gh) = (sum(out) / d as f32, dot(out, h) / d as f32);
            for j in 0..d {
                out[j] = inv * (out[j] - mean_g - h[j] * mean_gh);
            }
        }
        dx
    }
}

/// Exact (erf) GELU of every value, and its slope there (what the backward multiplies by): one
/// exponential per value serves both. The loop is compiled twice, for the baseline CPU and for
/// AVX2 with FMA (picked at run time; the card records the CPU's features).
pub(super) fn gelu(x: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let mut y = vec![0.0f32; x.len()];
    let mut slope = vec![0.0f32; x.len()];
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has the features the function is compiled for (checked just above).
        unsafe { gelu_avx2(x, &mut y, &mut slope) };
        return (y, slope);
    }
    gelu_loop(x, &mut y, &mut slope);
    (y, slope)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn gelu_avx2(x: &[f32], y: &mut [f32], slope: &mut [f32]) {
    gelu_loop(x, y, slope);
}

#[inline(always)]
fn gelu_loop(x: &[f32], y: &mut [f32], slope: &mut [f32]) {
    const INV_SQRT_TAU: f32 = 0.398_942_3;
    for ((o, s), &v) in y.iter_mut().zip(slope.iter_mut()).zip(x) {
        // erf(v / sqrt 2) and e^(-v^2 / 2).
        let (erf, gauss) = erf_and_gauss(v * std::f32::consts::FRAC_1_SQRT_2);
        let cdf = 0.5 * (1.0 + erf);
        *o = v * cdf;
        *s = cdf + v * INV_SQRT_TAU * gauss;
    }
}

/// `a *= b`, element by element (a gradient through an elementwise map, given its slope).
pub(super) fn mul_into(a: &mut [f32], b: &[f32]) {
    for (x, y) in a.iter_mut().zip(b) {
        *x *= y;
    }
}

/// The sum of `x` in eight interleaved lanes: vectorizes, and its order is fixed.
#[inline(always)]
pub(super) fn sum(x: &[f32]) -> f32 {
    let mut lanes = [0.0f32; 8];
    let chunks = x.chunks_exact(8);
    let tail: f32 = chunks.remainder().iter().sum();
    for c in chunks {
        for i in 0..8 {
            lanes[i] += c[i];
        }
    }
    lanes.iter().sum::<f32>() + tail
}

/// The dot product of `a` and `b`, as [`sum`].
#[inline(always)]
pub(super) fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            lanes[i] += x[i] * y[i];
        }
    }
    lanes.iter().sum::<f32>() + tail
}

/// `a += b`, element by element.
pub(super) fn add_into(a: &mut [f32], b: &[f32]) {
    for (x, y) in a.iter_mut().zip(b) {
        *x += y;
    }
}
