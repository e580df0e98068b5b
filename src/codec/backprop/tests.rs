#![allow(clippy::unwrap_used)]

use super::*;
use crate::codec::init::Init;
use crate::codec::loss::{CodecLoss, vae_losses};
use crate::codec::model::{HandNet, tensor2, tensor3};
use burn::module::{Module, ModuleMapper, Param};
use burn::tensor::Tensor;

/// A small codec and a batch of two shards (the second partial), with the KL and all three
/// difference orders on.
fn setup() -> (Architecture, CodecConfig, usize, Vec<f32>, Vec<f32>, Vec<f32>) {
    let config = CodecConfig { d_model: 16, layers: 2, heads: 2, diff_weights: [1.0, 0.5, 0.25], ..Default::default() };
    let arch = Architecture::from_config(&config, 8);
    let b = SHARD_WINDOWS + 6;
    let mut rng = Init::new(11);
    // Large enough errors that some Huber terms are on their linear branch.
    let x: Vec<f32> = rng.normal(b * arch.horizon * HAND_DOF).iter().map(|v| 1.5 * v).collect();
    let q = rng.normal(b * HAND_DOF);
    let eps = rng.normal(b * arch.horizon * arch.latent_dim);
    (arch, config, b, x, q, eps)
}

/// A net whose every weight is replaced by its gradient in `grads`.
struct ToGradient<'a>(&'a burn::tensor::Gradients);

impl ModuleMapper for ToGradient<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let value = param.val();
        let grad = value.grad(self.0).unwrap_or_else(|| Tensor::zeros(value.dims(), &Device::flex()));
        Param::from_tensor(grad)
    }
}

fn flat(net: &mut Net) -> Vec<Vec<f32>> {
    net.tensors_mut().into_iter().map(|t| t.clone()).collect()
}

#[test]
fn the_hand_written_gradients_are_burn_autodiff_s() {
    let (arch, config, b, x, q, eps) = setup();
    let (h, l) = (arch.horizon, arch.latent_dim);
    let beta = 0.3;
    let device = Device::flex();
    let cpu = CpuTrainer::new(&HandVae::init(&arch, 3, &device), &arch, &config).unwrap();
    let mut ours = cpu.gradients(StepBatch { x: &x, q0: &q, eps: &eps, windows: b }, beta).unwrap();

    let auto = device.clone().autodiff();
    let vae = HandVae::init(&arch, 3, &auto);
    let (recon, kl) = vae_losses(
        &vae,
        &CodecLoss::new(&config, &auto),
        tensor3(x, [b, h, HAND_DOF], &auto),
        tensor2(q, [b, HAND_DOF], &auto),
        tensor3(eps, [b, h, l], &auto),
    );
    let value = |t: &Tensor<1>| f64::from(t.clone().into_data().try_to_vec::<f32>().unwrap()[0]);
    assert!((value(&recon) - ours.recon).abs() <= 1e-5 * ours.recon.abs(), "recon {} vs {}", value(&recon), ours.recon);
    assert!((value(&kl) - ours.kl).abs() <= 1e-5 * ours.kl.abs().max(1e-3), "kl {} vs {}", value(&kl), ours.kl);
    let grads = (recon + kl.mul_scalar(beta)).backward();
    let to_net = |net: HandNet| Net::from_burn(&net.map(&mut ToGradient(&grads))).unwrap();
    let (mut enc, mut dec) = (to_net(vae.encoder.clone()), to_net(vae.decoder.clone()));
    let theirs = [flat(&mut enc), flat(&mut dec)].concat();
    let mine = [flat(&mut ours.encoder), flat(&mut ours.decoder)].concat();
    assert_eq!(mine.len(), theirs.len());
    for (i, (a, t)) in mine.iter().zip(&theirs).enumerate() {
        let scale = t.iter().map(|v| v.abs()).fold(0.0f32, f32::max);
        assert!(scale > 0.0, "tensor {i} has no gradient in burn");
        let diff = a.iter().zip(t).map(|(a, t)| (a - t).abs()).fold(0.0f32, f32::max);
        assert!(diff <= 2e-4 * scale, "tensor {i}: gradients differ by {diff} (scale {scale})");
    }
}

#[test]
fn steps_repeat_bit_for_bit_at_one_and_two_threads() {
    let (arch, config, b, x, q, eps) = setup();
    let weights = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let mut cpu = CpuTrainer::new(&HandVae::init(&arch, 3, &Device::flex()), &arch, &config).unwrap();
            for _ in 0..3 {
                cpu.step(StepBatch { x: &x, q0: &q, eps: &eps, windows: b }, 1e-2, 1e-3).unwrap();
            }
            [flat(&mut cpu.encoder), flat(&mut cpu.decoder)].concat()
        })
    };
    let one = weights(1);
    assert_eq!(one, weights(2), "the shard sum must not depend on the thread count");
    let start = {
        let mut cpu = CpuTrainer::new(&HandVae::init(&arch, 3, &Device::flex()), &arch, &config).unwrap();
        [flat(&mut cpu.encoder), flat(&mut cpu.decoder)].concat()
    };
    assert_ne!(one, start, "three steps move the weights");
}

#[test]
fn a_snapshot_is_the_trained_weights_in_burn() {
    let (arch, config, b, x, q, eps) = setup();
    let device = Device::flex();
    let mut cpu = CpuTrainer::new(&HandVae::init(&arch, 3, &device), &arch, &config).unwrap();
    cpu.step(StepBatch { x: &x, q0: &q, eps: &eps, windows: b }, 1e-2, 0.0).unwrap();
    let mut copied = Net::from_burn(&cpu.snapshot(&device).decoder).unwrap();
    assert_eq!(flat(&mut copied), flat(&mut cpu.decoder));
}
