//! One hand's VAE: encoder and decoder [`HandNet`]s with the reparameterised posterior.

use super::model::{HandNet, NetShape};
use burn::module::Module;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

/// What fixes the shapes of a hand codec (the `architecture` of the model card).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Architecture {
    pub hand_dof: usize,
    pub latent_dim: usize,
    pub horizon: usize,
    pub d_model: usize,
    pub layers: usize,
    pub heads: usize,
    pub mlp_ratio: usize,
}

impl Architecture {
    /// The architecture a config asks for, with chunk length `horizon`.
    pub fn from_config(config: &crate::config::CodecConfig, horizon: usize) -> Self {
        Architecture {
            hand_dof: crate::layout::HAND_DOF,
            latent_dim: config.latent_dim,
            horizon,
            d_model: config.d_model,
            layers: config.layers,
            heads: config.heads,
            mlp_ratio: config.mlp_ratio,
        }
    }

    /// Shape of the encoder: 20 -> (mu, logvar) per frame.
    pub fn encoder(&self) -> NetShape {
        self.net(self.hand_dof, 2 * self.latent_dim)
    }

    /// Shape of the decoder: latent -> 20 per frame.
    pub fn decoder(&self) -> NetShape {
        self.net(self.latent_dim, self.hand_dof)
    }

    fn net(&self, in_dim: usize, out_dim: usize) -> NetShape {
        NetShape {
            in_dim,
            out_dim,
            cond_dim: self.hand_dof,
            horizon: self.horizon,
            d_model: self.d_model,
            layers: self.layers,
            heads: self.heads,
            mlp_ratio: self.mlp_ratio,
        }
    }

    /// Structural sanity (a card may carry anything).
    pub(crate) fn validate(&self) -> Result<(), String> {
        if self.hand_dof != crate::layout::HAND_DOF {
            return Err(format!("hand_dof is {}, this robot's hands have {}", self.hand_dof, crate::layout::HAND_DOF));
        }
        if self.latent_dim == 0 || self.horizon == 0 || self.d_model == 0 || self.layers == 0 || self.mlp_ratio == 0 {
            return Err("architecture has a zero size".into());
        }
        if self.heads == 0 || self.d_model % self.heads != 0 {
            return Err(format!("{} heads do not divide d_model {}", self.heads, self.d_model));
        }
        if self.d_model > 4096 || self.layers > 64 || self.horizon > 4096 || self.mlp_ratio > 64 {
            return Err("architecture is implausibly large".into());
        }
        Ok(())
    }
}

/// Bounds of log sigma^2 inside the reparameterisation (keeps exp finite while KL is off).
pub(crate) const LOGVAR_RANGE: (f64, f64) = (-12.0, 6.0);

/// Initial log sigma^2 of the posterior.
const INIT_LOGVAR: f32 = -5.0;

/// Encoder and decoder of one hand.
#[derive(Module, Debug)]
pub struct HandVae {
    pub encoder: HandNet,
    pub decoder: HandNet,
}

impl HandVae {
    /// Freshly initialised weights from `seed`.
    pub fn init(arch: &Architecture, seed: u64, device: &Device) -> Self {
        let l = arch.latent_dim;
        HandVae {
            // Start with a narrow posterior (sigma ~ 0.08): with sigma ~ 1 the decoder first sees
            // mostly noise and reconstruction learns far slower. The KL term widens it as needed.
            encoder: HandNet::init(&arch.encoder(), seed, device).with_head_bias(l..2 * l, INIT_LOGVAR, device),
            decoder: HandNet::init(&arch.decoder(), seed.wrapping_add(1), device),
        }
    }

    /// Posterior `(mu, logvar)`, each `[B, H, L]`, of standardized actions `[B, H, 20]` given
    /// standardized q0 `[B, 20]`.
    pub fn encode(&self, actions: Tensor<3>, q0: Tensor<2>) -> (Tensor<3>, Tensor<3>) {
        let out = self.encoder.forward(actions, q0);
        let latent = out.dims()[2] / 2;
        let mu = out.clone().narrow(2, 0, latent);
        let logvar = out.narrow(2, latent, latent);
        (mu, logvar)
    }

    /// Standardized actions `[B, H, 20]` from latents `[B, H, L]` given standardized q0.
    pub fn decode(&self, z: Tensor<3>, q0: Tensor<2>) -> Tensor<3> {
        self.decoder.forward(z, q0)
    }
}
