//! The codec loss (paper eqs. codec-loss, weighted-huber, huber): weighted Huber on the 0th, 1st
//! and 2nd temporal differences of the standardized relative actions, plus a weighted KL term.

use super::vae::{HandVae, LOGVAR_RANGE};
use crate::config::CodecConfig;
use crate::layout::{HAND_DOF, finger_of};
use burn::tensor::{Device, Tensor};

/// Per-joint weights `w_j` from the per-finger weights (thumb first).
pub(crate) fn joint_weights(config: &CodecConfig) -> [f32; HAND_DOF] {
    std::array::from_fn(|j| config.finger_weights[finger_of(j)] as f32)
}

/// The constant parts of the loss, built once per training run.
pub struct CodecLoss {
    weights: Tensor<3>,
    tau: f64,
    lambdas: [f64; 3],
}

impl CodecLoss {
    pub fn new(config: &CodecConfig, device: &Device) -> Self {
        let w = super::model::tensor1(joint_weights(config).to_vec(), device);
        CodecLoss { weights: w.reshape([1, 1, HAND_DOF]), tau: config.huber_tau, lambdas: config.diff_weights }
    }

    /// `sum_k lambda_k L_WH^(k)`, averaged over the batch. `pred`, `target`: `[B, H, 20]`.
    pub fn reconstruction(&self, pred: Tensor<3>, target: Tensor<3>) -> Tensor<1> {
        let mut e = pred - target;
        let mut total: Option<Tensor<1>> = None;
        for (k, lambda) in self.lambdas.iter().enumerate() {
            if self.lambdas[k..].iter().all(|l| *l == 0.0) {
                break;
            }
            if k > 0 {
                // The difference of the errors is the error of the differences (linearity).
                let h = e.dims()[1];
                e = e.clone().narrow(1, 1, h - 1) - e.narrow(1, 0, h - 1);
            }
            if *lambda == 0.0 {
                continue;
            }
            // mean over (t, j) of w_j * huber(e) is sum / (20 (H - k)), as in the paper.
            let term = self.weighted_huber(e.clone()).mul_scalar(*lambda);
            total = Some(match total {
                Some(t) => t + term,
                None => term,
            });
        }
        total.unwrap_or_else(|| Tensor::zeros([1], &e.device()))
    }

    fn weighted_huber(&self, e: Tensor<3>) -> Tensor<1> {
        let a = e.abs();
        // Smooth split: quadratic up to tau, linear beyond; equals the paper's two-branch form.
        let quad = a.clone().clamp_max(self.tau);
        let lin = a - quad.clone();
        let huber = quad.square().mul_scalar(0.5) + lin.mul_scalar(self.tau);
        (huber * self.weights.clone()).mean().reshape([1])
    }
}

/// KL(N(mu, sigma^2) || N(0, I)), summed over latent dims and averaged over batch and frames.
/// `mu`, `logvar`: `[B, H, L]`.
pub fn kl_divergence(mu: Tensor<3>, logvar: Tensor<3>) -> Tensor<1> {
    let [_, _, latent] = mu.dims();
    let per = (mu.square() + logvar.clone().exp() - logvar).sub_scalar(1.0);
    per.mean().mul_scalar(0.5 * latent as f64).reshape([1])
}

/// The batch-mean reconstruction loss and KL of one pass (`x`: `m x H x 20`) through burn.
pub(crate) fn vae_losses(
    model: &HandVae,
    loss_fn: &CodecLoss,
    x: Tensor<3>,
    q: Tensor<2>,
    eps: Tensor<3>,
) -> (Tensor<1>, Tensor<1>) {
    let (mu, logvar) = model.encode(x.clone(), q.clone());
    let logvar = logvar.clamp(LOGVAR_RANGE.0, LOGVAR_RANGE.1);
    let z = mu.clone() + logvar.clone().mul_scalar(0.5).exp() * eps;
    let recon = loss_fn.reconstruction(model.decode(z, q), x);
    (recon, kl_divergence(mu, logvar))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::codec::model::tensor3;

    fn value(t: Tensor<1>) -> f32 {
        t.into_data().try_to_vec::<f32>().unwrap()[0]
    }

    #[test]
    fn huber_matches_the_two_branch_definition() {
        let device = Device::flex();
        let config = CodecConfig { diff_weights: [1.0, 0.0, 0.0], ..Default::default() };
        let loss = CodecLoss::new(&config, &device);
        let w = joint_weights(&config);
        // One frame, errors of 0.5 (quadratic) and 3.0 (linear) on alternating joints.
        let errs: Vec<f32> = (0..HAND_DOF).map(|j| if j % 2 == 0 { 0.5 } else { 3.0 }).collect();
        let expected: f32 =
            errs.iter().zip(w).map(|(e, w)| w * if *e <= 1.0 { 0.5 * e * e } else { e - 0.5 }).sum::<f32>()
                / HAND_DOF as f32;
        let got = value(loss.reconstruction(
            tensor3(errs, [1, 1, HAND_DOF], &device),
            tensor3(vec![0.0; HAND_DOF], [1, 1, HAND_DOF], &device),
        ));
        assert!((got - expected).abs() < 1e-6, "{got} vs {expected}");
    }

    #[test]
    fn differences_penalise_jitter_not_offsets() {
        let device = Device::flex();
        let config = CodecConfig { diff_weights: [0.0, 1.0, 0.0], ..Default::default() };
        let loss = CodecLoss::new(&config, &device);
        let zeros = tensor3(vec![0.0; 4 * HAND_DOF], [1, 4, HAND_DOF], &device);
        let offset = tensor3(vec![0.3; 4 * HAND_DOF], [1, 4, HAND_DOF], &device);
        assert!(value(loss.reconstruction(offset, zeros.clone())).abs() < 1e-7);
        let jitter: Vec<f32> = (0..4 * HAND_DOF).map(|i| if (i / HAND_DOF) % 2 == 0 { 0.1 } else { -0.1 }).collect();
        assert!(value(loss.reconstruction(tensor3(jitter, [1, 4, HAND_DOF], &device), zeros)) > 0.0);
    }

    #[test]
    fn kl_is_zero_at_the_prior() {
        let device = Device::flex();
        let z = tensor3(vec![0.0; 18], [1, 2, 9], &device);
        assert!(value(kl_divergence(z.clone(), z.clone())).abs() < 1e-7);
        let mu = tensor3(vec![1.0; 18], [1, 2, 9], &device);
        assert!((value(kl_divergence(mu, z)) - 4.5).abs() < 1e-5);
    }
}
