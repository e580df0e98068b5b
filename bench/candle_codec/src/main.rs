//! One training step (forward, backward, AdamW) of dexloop's hand codec in candle: the same
//! architecture, loss and optimiser as `src/codec/` (burn) and `bench/pytorch_codec.py`
//! (PyTorch), so the three can be timed in one sitting with one thread count.
//!
//! Usage: `RAYON_NUM_THREADS=2 cargo run --release -- [batch ...]` (default: 256 4096).

use candle_core::{D, DType, Device, Result, Tensor, Var};
use candle_nn::{Linear, Module, Optimizer, VarBuilder, VarMap};
use std::time::Instant;

const HAND_DOF: usize = 20;
const HORIZON: usize = 32;
const LATENT: usize = 9;
const D_MODEL: usize = 128;
const LAYERS: usize = 3;
const HEADS: usize = 4;
const MLP_RATIO: usize = 2;
const LAYER_NORM_EPS: f32 = 1e-5;

/// Learnable LayerNorm through `layer_norm_slow`: candle's fused `ops::layer_norm` (what
/// `candle_nn::LayerNorm` uses on contiguous input) has no backward and would leave the norm
/// parameters and everything below them without gradient.
struct Norm {
    weight: Tensor,
    bias: Tensor,
}

impl Norm {
    fn new(vb: VarBuilder) -> Result<Self> {
        let weight = vb.get_with_hints(D_MODEL, "weight", candle_nn::Init::Const(1.0))?;
        let bias = vb.get_with_hints(D_MODEL, "bias", candle_nn::Init::Const(0.0))?;
        Ok(Self { weight, bias })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        candle_nn::ops::layer_norm_slow(x, &self.weight, &self.bias, LAYER_NORM_EPS)
    }
}

struct Block {
    norm1: Norm,
    qkv: Linear,
    out: Linear,
    norm2: Norm,
    fc1: Linear,
    fc2: Linear,
}

impl Block {
    fn new(vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            norm1: Norm::new(vb.pp("norm1"))?,
            qkv: candle_nn::linear(D_MODEL, 3 * D_MODEL, vb.pp("attn.qkv"))?,
            out: candle_nn::linear(D_MODEL, D_MODEL, vb.pp("attn.out"))?,
            norm2: Norm::new(vb.pp("norm2"))?,
            fc1: candle_nn::linear(D_MODEL, MLP_RATIO * D_MODEL, vb.pp("mlp.fc1"))?,
            fc2: candle_nn::linear(MLP_RATIO * D_MODEL, D_MODEL, vb.pp("mlp.fc2"))?,
        })
    }

    fn attention(&self, x: &Tensor) -> Result<Tensor> {
        let (b, t, d) = x.dims3()?;
        let d_head = d / HEADS;
        // [q heads | k heads | v heads], head-major, as in the safetensors layout.
        let qkv = self.qkv.forward(x)?.reshape((b, t, 3 * HEADS, d_head))?.transpose(1, 2)?;
        let q = qkv.narrow(1, 0, HEADS)?.contiguous()?;
        let k = qkv.narrow(1, HEADS, HEADS)?.contiguous()?;
        let v = qkv.narrow(1, 2 * HEADS, HEADS)?.contiguous()?;
        let scores = (q.matmul(&k.t()?.contiguous()?)? / (d_head as f64).sqrt())?;
        let ctx = candle_nn::ops::softmax(&scores, D::Minus1)?.matmul(&v)?;
        self.out.forward(&ctx.transpose(1, 2)?.reshape((b, t, d))?)
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let x = (x + self.attention(&self.norm1.forward(x)?)?)?;
        let hidden = self.fc1.forward(&self.norm2.forward(&x)?)?.gelu_erf()?;
        x + self.fc2.forward(&hidden)?
    }
}

/// Tokens [q0, frame_1 .. frame_H] through pre-LN blocks; the head reads the frame tokens.
struct HandNet {
    frame_in: Linear,
    time_embed: Tensor,
    cond_in: Linear,
    cond_hidden: Linear,
    embed_norm: Norm,
    blocks: Vec<Block>,
    final_norm: Norm,
    head: Linear,
}

impl HandNet {
    fn new(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Self> {
        let blocks = (0..LAYERS).map(|i| Block::new(vb.pp(format!("blocks.{i}")))).collect::<Result<_>>()?;
        Ok(Self {
            frame_in: candle_nn::linear(in_dim, D_MODEL, vb.pp("frame_in"))?,
            time_embed: vb.get_with_hints((HORIZON, D_MODEL), "time_embed", candle_nn::Init::Randn { mean: 0.0, stdev: 0.02 })?,
            cond_in: candle_nn::linear(HAND_DOF, D_MODEL, vb.pp("cond_in"))?,
            cond_hidden: candle_nn::linear(D_MODEL, D_MODEL, vb.pp("cond_hidden"))?,
            embed_norm: Norm::new(vb.pp("embed_norm"))?,
            blocks,
            final_norm: Norm::new(vb.pp("final_norm"))?,
            head: candle_nn::linear(D_MODEL, out_dim, vb.pp("head"))?,
        })
    }

    fn forward(&self, x: &Tensor, q0: &Tensor) -> Result<Tensor> {
        let frames = self.frame_in.forward(x)?.broadcast_add(&self.time_embed)?;
        let cond = self.cond_hidden.forward(&self.cond_in.forward(q0)?.gelu_erf()?)?.unsqueeze(1)?;
        let mut h = self.embed_norm.forward(&Tensor::cat(&[&cond, &frames], 1)?)?;
        for block in &self.blocks {
            h = block.forward(&h)?;
        }
        let h = self.final_norm.forward(&h)?;
        self.head.forward(&h.narrow(1, 1, HORIZON)?)
    }
}

/// Huber with threshold tau, written from differentiable primitives.
fn huber(e: &Tensor, tau: f64) -> Result<Tensor> {
    let a = e.abs()?;
    let small = a.clamp(0.0, tau)?;
    ((small.sqr()? * 0.5)? + ((a - &small)? * tau)?)
}

/// The paper's loss: weighted Huber on the 0th, 1st and 2nd temporal differences of the
/// reconstruction error, plus beta * KL (summed over latent dims, mean over frames and batch).
fn codec_loss(enc: &HandNet, dec: &HandNet, a: &Tensor, q0: &Tensor, weights: &Tensor, beta: f64) -> Result<Tensor> {
    let out = enc.forward(a, q0)?;
    let mu = out.narrow(2, 0, LATENT)?;
    let logvar = out.narrow(2, LATENT, LATENT)?.clamp(-12.0, 6.0)?;
    let z = (&mu + (logvar.clone() * 0.5)?.exp()?.mul(&mu.randn_like(0.0, 1.0)?)?)?;
    let mut e = (dec.forward(&z, q0)? - a)?;
    let mut loss = Tensor::zeros((), DType::F32, a.device())?;
    for (k, lambda) in [1.0, 0.2, 0.05].into_iter().enumerate() {
        if k > 0 {
            let t = e.dim(1)?;
            e = (e.narrow(1, 1, t - 1)? - e.narrow(1, 0, t - 1)?)?;
        }
        let term = huber(&e, 1.0)?.broadcast_mul(weights)?.mean_all()?;
        loss = (loss + (term * lambda)?)?;
    }
    let kl = ((mu.sqr()? + logvar.exp()? - &logvar)? - 1.0)?.mean_all()?;
    loss + (kl * (0.5 * LATENT as f64 * beta))?
}

fn median_ms(mut f: impl FnMut() -> Result<()>, min_seconds: f64, min_iters: usize) -> Result<(f64, usize)> {
    f()?; // warm-up
    let mut times = Vec::new();
    let start = Instant::now();
    while times.len() < min_iters || start.elapsed().as_secs_f64() < min_seconds {
        let t0 = Instant::now();
        f()?;
        times.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    Ok((times[times.len() / 2], times.len()))
}

fn peak_rss_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let kib = status.lines().find_map(|l| l.strip_prefix("VmHWM:")).and_then(|v| v.split_whitespace().next()?.parse::<f64>().ok());
    kib.unwrap_or(f64::NAN) / 1024.0
}

fn main() -> Result<()> {
    let batches: Vec<usize> = std::env::args().skip(1).filter_map(|a| a.parse().ok()).collect();
    let batches = if batches.is_empty() { vec![256, 4096] } else { batches };
    let device = Device::Cpu;
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &device);
    let enc = HandNet::new(HAND_DOF, 2 * LATENT, vb.pp("encoder"))?;
    let dec = HandNet::new(LATENT, HAND_DOF, vb.pp("decoder"))?;
    let vars: Vec<Var> = varmap.all_vars();
    let count = |prefix: &str| -> usize {
        varmap.data().lock().map(|m| m.iter().filter(|(k, _)| k.starts_with(prefix)).map(|(_, v)| v.elem_count()).sum()).unwrap_or(0)
    };
    println!("candle {}: encoder {} / decoder {} parameters, {} threads", "0.11.1", count("encoder."), count("decoder."), candle_core::utils::get_num_threads());

    let weights = Tensor::new(&[[1f32; 12].as_slice(), [0.5f32; 8].as_slice()].concat()[..], &device)?;
    let params = candle_nn::ParamsAdamW { lr: 3e-4, weight_decay: 1e-4, ..Default::default() };
    let mut opt = candle_nn::AdamW::new(vars.clone(), params)?;

    // Every parameter must receive a gradient (the reason for `Norm`).
    let a = Tensor::randn(0f32, 1.0, (8, HORIZON, HAND_DOF), &device)?;
    let q0 = Tensor::randn(0f32, 1.0, (8, HAND_DOF), &device)?;
    let grads = codec_loss(&enc, &dec, &a, &q0, &weights, 1e-4)?.backward()?;
    let missing = vars.iter().filter(|v| grads.get(v.as_tensor()).is_none()).count();
    println!("parameters without gradient: {missing} of {}", vars.len());

    for b in batches {
        let a = Tensor::randn(0f32, 1.0, (b, HORIZON, HAND_DOF), &device)?;
        let q0 = Tensor::randn(0f32, 1.0, (b, HAND_DOF), &device)?;
        let (ms, iters) = median_ms(
            || opt.backward_step(&codec_loss(&enc, &dec, &a, &q0, &weights, 0.0)?),
            if b < 1024 { 3.0 } else { 5.0 },
            3,
        )?;
        println!("train_step_b{b}: median {ms:.1} ms over {iters} steps");
    }
    println!("peak_rss_mib: {:.0}", peak_rss_mib());
    Ok(())
}
