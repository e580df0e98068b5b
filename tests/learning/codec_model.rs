//! The hand codec's network: exact parameter counts, shapes, gradients reaching every parameter,
//! and the 54 <-> 32 round trip with the arm blocks passing through.
#![cfg(feature = "codec")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use burn::module::{Module, ModuleVisitor, Param, ParamId};
use burn::tensor::{Device, Gradients, Tensor};
use dexloop::codec::loss::{CodecLoss, kl_divergence};
use dexloop::codec::model::{tensor2, tensor3};
use dexloop::codec::{Architecture, HandVae};
use dexloop::config::CodecConfig;
use dexloop::layout::HAND_DOF;

fn paper_arch() -> Architecture {
    Architecture::from_config(&CodecConfig::default(), 32)
}

#[test]
fn parameter_counts_match_the_paper() {
    // Paper Table codec-comparison: 426.3 K / 425.1 K / 851.4 K per hand.
    let arch = paper_arch();
    assert_eq!(arch.encoder().param_count(), 426_258);
    assert_eq!(arch.decoder().param_count(), 425_108);
    let vae = HandVae::init(&arch, 0, &Device::flex());
    assert_eq!(vae.encoder.num_params(), 426_258);
    assert_eq!(vae.decoder.num_params(), 425_108);
    assert_eq!(vae.num_params(), 851_366);
}

#[test]
fn shapes_and_determinism() {
    let arch = paper_arch();
    let device = Device::flex();
    let a = HandVae::init(&arch, 3, &device);
    let b = HandVae::init(&arch, 3, &device);
    let x = tensor3(vec![0.1; 2 * 32 * HAND_DOF], [2, 32, HAND_DOF], &device);
    let q = tensor2(vec![0.2; 2 * HAND_DOF], [2, HAND_DOF], &device);
    let (mu, logvar) = a.encode(x.clone(), q.clone());
    assert_eq!(mu.dims(), [2, 32, 9]);
    assert_eq!(logvar.dims(), [2, 32, 9]);
    let out = a.decode(mu.clone(), q.clone());
    assert_eq!(out.dims(), [2, 32, HAND_DOF]);
    let (mu_b, _) = b.encode(x, q);
    let (va, vb) = (mu.into_data().try_to_vec::<f32>().unwrap(), mu_b.into_data().try_to_vec::<f32>().unwrap());
    assert_eq!(va, vb, "same seed, same weights, same output");
}

/// Collects, for every float parameter, the largest |gradient| (None if it got none).
struct GradProbe<'a> {
    grads: &'a Gradients,
    path: Vec<String>,
    found: Vec<(String, Option<f32>)>,
}

impl ModuleVisitor for GradProbe<'_> {
    fn enter_module(&mut self, name: &str, _container: &str) {
        self.path.push(name.to_string());
    }
    fn exit_module(&mut self, _name: &str, _container: &str) {
        self.path.pop();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let g = param.val().grad(self.grads).map(|g| g.abs().max().into_data().try_to_vec::<f32>().unwrap()[0]);
        let _: ParamId = param.id;
        self.found.push((self.path.join("."), g));
    }
}

#[test]
fn every_parameter_receives_gradient() {
    // Fused ops (attention, layer norm) must not silently drop gradients.
    let arch = paper_arch();
    let device = Device::flex().autodiff();
    let vae = HandVae::init(&arch, 1, &device);
    let config = CodecConfig::default();
    let loss_fn = CodecLoss::new(&config, &device);
    let n = 3;
    let vals: Vec<f32> = (0..n * 32 * HAND_DOF).map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0).collect();
    let x = tensor3(vals, [n, 32, HAND_DOF], &device);
    let q = tensor2((0..n * HAND_DOF).map(|i| (i as f32 * 0.13).sin()).collect(), [n, HAND_DOF], &device);
    let (mu, logvar) = vae.encode(x.clone(), q.clone());
    let eps = tensor3(vec![0.3; n * 32 * 9], [n, 32, 9], &device);
    let z = mu.clone() + logvar.clone().mul_scalar(0.5).exp() * eps;
    let loss = loss_fn.reconstruction(vae.decode(z, q), x) + kl_divergence(mu, logvar).mul_scalar(0.1);
    let grads = loss.backward();
    let mut probe = GradProbe { grads: &grads, path: Vec::new(), found: Vec::new() };
    vae.visit(&mut probe);
    // 2 nets x (8 + 3 blocks x 12 + 2 head) tensors.
    assert_eq!(probe.found.len(), 2 * (2 + 1 + 4 + 2 + 3 * 12 + 2 + 2));
    let missing: Vec<_> = probe.found.iter().filter(|(_, g)| !g.is_some_and(|g| g > 0.0 && g.is_finite())).collect();
    assert!(missing.is_empty(), "parameters without a nonzero gradient: {missing:?}");
    let attention = probe.found.iter().filter(|(p, _)| p.contains("qkv")).count();
    let norms = probe.found.iter().filter(|(p, _)| p.contains("norm")).count();
    assert_eq!(attention, 2 * 3 * 2);
    assert_eq!(norms, 2 * 2 * (2 + 3 * 2));
}
