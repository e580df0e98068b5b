//! One hand's trained codec at inference: standardize, run the posterior mean or the decoder,
//! de-standardize. Inputs and outputs are plain row-major `f32` slices in radians.

use super::CodecError;
use super::data::{HandWindows, Standardizer};
use super::fast::FastNet;
use super::vae::{Architecture, HandVae};
use crate::layout::{HAND_DOF, Side};

/// Windows per forward pass when encoding or decoding many at once (bounds memory).
const BATCH: usize = 256;

/// A trained hand codec, ready for inference.
pub struct HandCodec {
    pub side: Side,
    pub arch: Architecture,
    pub(crate) vae: HandVae,
    pub stats: Standardizer,
    /// b^z per latent dimension.
    pub envelope: Vec<f32>,
    fast_encoder: FastNet,
    fast_decoder: FastNet,
}

impl HandCodec {
    /// Wrap a checked VAE (on a device without autodiff) with its statistics.
    pub fn new(
        side: Side,
        arch: Architecture,
        vae: HandVae,
        stats: Standardizer,
        envelope: Vec<f32>,
    ) -> Result<Self, CodecError> {
        let fast_encoder = FastNet::from_net(&vae.encoder)?;
        let fast_decoder = FastNet::from_net(&vae.decoder)?;
        Ok(HandCodec { side, arch, vae, stats, envelope, fast_encoder, fast_decoder })
    }

    fn check(&self, q0: &[f32], per_window: &[f32], width: usize, what: &str) -> Result<usize, CodecError> {
        let n = q0.len() / HAND_DOF;
        let chunk = self.arch.horizon * width;
        if q0.len() % HAND_DOF != 0 || per_window.len() != n * chunk {
            return Err(CodecError::Input(format!(
                "{what}: {} values for {} chunk starts, expected {} ({} x {width} per chunk)",
                per_window.len(),
                n,
                n * chunk,
                self.arch.horizon
            )));
        }
        if q0.iter().chain(per_window).any(|v| !v.is_finite()) {
            return Err(CodecError::Input(format!("{what}: non-finite input")));
        }
        Ok(n)
    }

    /// Posterior means `n x H x L` of relative actions `n x H x 20` (radians) given `q0` `n x 20`.
    pub fn encode(&self, q0: &[f32], actions: &[f32]) -> Result<Vec<f32>, CodecError> {
        let n = self.check(q0, actions, HAND_DOF, "encode")?;
        let h = self.arch.horizon;
        let mut out = Vec::with_capacity(n * h * self.arch.latent_dim);
        for start in (0..n).step_by(BATCH) {
            let b = BATCH.min(n - start);
            let mut a = actions[start * h * HAND_DOF..(start + b) * h * HAND_DOF].to_vec();
            self.stats.normalize_actions(&mut a);
            let mut c = q0[start * HAND_DOF..(start + b) * HAND_DOF].to_vec();
            self.stats.normalize_q0(&mut c);
            let l = self.arch.latent_dim;
            let post = self.fast_encoder.forward(&a, &c, b);
            for row in post.chunks_exact(2 * l) {
                out.extend_from_slice(&row[..l]);
            }
        }
        Ok(out)
    }

    /// Relative actions `n x H x 20` (radians) from latents `n x H x L` given `q0` `n x 20`.
    /// With `clamp`, each latent is first limited to the envelope `[-b^z, b^z]`.
    pub fn decode(&self, q0: &[f32], latents: &[f32], clamp: bool) -> Result<Vec<f32>, CodecError> {
        let l = self.arch.latent_dim;
        let n = self.check(q0, latents, l, "decode")?;
        let h = self.arch.horizon;
        let mut out = Vec::with_capacity(n * h * HAND_DOF);
        for start in (0..n).step_by(BATCH) {
            let b = BATCH.min(n - start);
            let mut z = latents[start * h * l..(start + b) * h * l].to_vec();
            if clamp {
                self.clamp_latents(&mut z);
            }
            let mut c = q0[start * HAND_DOF..(start + b) * HAND_DOF].to_vec();
            self.stats.normalize_q0(&mut c);
            let mut a = self.fast_decoder.forward(&z, &c, b);
            self.stats.denormalize_actions(&mut a);
            out.extend(a);
        }
        Ok(out)
    }

    /// Limit latents (`.. x L`) to the envelope in place.
    pub(crate) fn clamp_latents(&self, z: &mut [f32]) {
        for row in z.chunks_exact_mut(self.arch.latent_dim) {
            for (v, b) in row.iter_mut().zip(&self.envelope) {
                *v = v.clamp(-b, *b);
            }
        }
    }

    /// Encode then decode (posterior mean, no clamp): the reconstruction of `windows`.
    pub(crate) fn reconstruct(&self, windows: &HandWindows) -> Result<Vec<f32>, CodecError> {
        let z = self.encode(&windows.q0, &windows.actions)?;
        self.decode(&windows.q0, &z, false)
    }
}
