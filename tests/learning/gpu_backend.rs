//! The GPU backend (feature `gpu`, burn's wgpu) agrees with the CPU backend on the three learners
//! at test size: the codec's, Step 2's and TD3's updates, from the same seeds and data. In CI the
//! GPU is Mesa's software Vulkan driver (lavapipe), so this checks the kernels and the wiring, not
//! speed. Tolerances are relative: the GPU sums in another order.
#![cfg(feature = "gpu")]

use super::common::skipped;
use burn::tensor::Device;
use dexloop::codec::Architecture;
use dexloop::codec::data::StepBatch;
use dexloop::codec::init::Init;
use dexloop::codec::train::Trainer;
use dexloop::compute::{describe, open};
use dexloop::config::{ChunkConfig, CodecConfig, ComputeDevice, RlConfig, SftConfig};
use dexloop::layout::HAND_DOF;
use dexloop::rl::ResidualSpace;
use dexloop::rl::td3::{Batch, LearnerDims, Td3};
use dexloop::vla::ActionSpace;
use dexloop::vla::bench::SyntheticUpdates;
use dexloop::vla::net::PolicyShape;
use dexloop::vla::samples::Normalization;

fn gpu() -> Option<Device> {
    match open(ComputeDevice::Gpu) {
        Ok(device) => Some(device),
        Err(e) => {
            skipped("the GPU backend against the CPU", &format!("a Vulkan driver (mesa-vulkan-drivers): {e}"));
            None
        }
    }
}

/// `a` and `b` agree to `rel` of their size (and `abs` near zero), element by element.
fn assert_close(what: &str, a: &[f64], b: &[f64], rel: f64, abs: f64) {
    assert_eq!(a.len(), b.len(), "{what}: {} against {} values", a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(x.is_finite() && y.is_finite(), "{what}[{i}]: {x} against {y}");
        assert!((x - y).abs() <= abs + rel * x.abs().max(y.abs()), "{what}[{i}]: cpu {x}, gpu {y}");
    }
}

/// One test, the learners one after another: run side by side, their first steps (where burn
/// compiles and autotunes each kernel, minutes on a software driver) contend for the one queue.
#[test]
fn the_three_learners_train_on_the_gpu_as_on_the_cpu() {
    let Some(gpu) = gpu() else { return };
    assert!(describe(&gpu).contains("wgpu"), "{}", describe(&gpu));
    codec_trains_alike(&gpu);
    step_2_updates_alike(&gpu);
    residual_learner_steps_alike(&gpu);
}

/// The codec's update (the VAE, the weighted multi-difference Huber loss, KL, AdamW) on the same
/// batches from the same seed. `codec train --device gpu` runs the whole pipeline through it.
fn codec_trains_alike(gpu: &Device) {
    let config = CodecConfig { d_model: 16, layers: 1, heads: 2, ..Default::default() };
    let arch = Architecture::from_config(&config, 16);
    let (b, h, l) = (32, arch.horizon, arch.latent_dim);
    let mut r = Init::new(5);
    let batches: Vec<_> =
        (0..3).map(|_| (r.normal(b * h * HAND_DOF), r.normal(b * HAND_DOF), r.normal(b * h * l))).collect();
    let losses = |device: &Device| {
        let mut trainer = Trainer::new(&arch, &config, 9, device);
        let mut out = Vec::new();
        for (x, q0, eps) in &batches {
            let (recon, kl) = trainer.step(StepBatch { x, q0, eps, windows: b }, 1e-3, 1e-3).unwrap();
            out.extend([recon, kl].map(|t| f64::from(t.into_data().try_to_vec::<f32>().unwrap()[0])));
        }
        out
    };
    assert_close("codec reconstruction loss and KL per step", &losses(&Device::flex()), &losses(gpu), 1e-3, 1e-6);
}

fn tiny_policy() -> (SftConfig, PolicyShape, Normalization) {
    let config =
        SftConfig { d_model: 16, heads: 2, prefix_layers: 1, expert_layers: 1, batch_size: 4, ..SftConfig::default() };
    let shape = PolicyShape::new(&config, vec!["head".into()], 54, 8);
    let norm = Normalization {
        state_mean: vec![0.0; 54],
        state_std: vec![1.0; 54],
        action_mean: vec![0.0; 54],
        action_std: vec![1.0; 54],
    };
    (config, shape, norm)
}

fn step_2_updates_alike(gpu: &Device) {
    let (config, shape, norm) = tiny_policy();
    let losses = |device: &Device| {
        let mut updates = SyntheticUpdates::new(&shape, &config, ActionSpace::Raw, &norm, None, device, 3);
        (0..3).map(|_| updates.run(1e-3).unwrap()).collect::<Vec<_>>()
    };
    assert_close("Step 2 loss per update", &losses(&Device::flex()), &losses(gpu), 1e-3, 1e-6);
}

fn residual_learner_steps_alike(gpu: &Device) {
    let rl = RlConfig { batch_size: 16, ..RlConfig::default().sim_scale() };
    let chunk = ChunkConfig::default();
    let batch = Batch::random(&rl, chunk.horizon, 3);
    let losses = |device: &Device| {
        let space = ResidualSpace::latent(&rl, &chunk);
        let mut td3 = Td3::new(space, LearnerDims { token: rl.rl_token_dim, state: 54 }, &rl, 7, device);
        let mut out = Vec::new();
        for joint in [false, true, true] {
            let step = td3.step(&batch, joint).unwrap();
            out.extend([step.critic, step.mean_q, step.actor.unwrap_or(0.0)]);
        }
        out
    };
    assert_close("TD3 critic loss, mean Q, actor loss per step", &losses(&Device::flex()), &losses(gpu), 1e-3, 1e-5);
}
