//! The latent-action seam: how a chunk in the codec's 32-D latent layout becomes executable joint
//! commands. The openpi client and the residual-RL serving step decode through it; the hand codec
//! implements it. It lives apart from both so neither imports the other.

use crate::layout::{JointVector, LATENT_DIM};
use std::sync::Arc;

/// Decodes a latent chunk into executable commands. Implemented by the hand codec.
pub trait LatentDecoder: Send {
    /// `latent` has H rows `arm_left[7], zhand_left[9], arm_right[7], zhand_right[9]`; `q0` is the
    /// measured chunk-start state. Returns H absolute joint commands, `q_cmd_t = q0 + D(z; q0)_t`.
    fn decode(&self, latent: &[[f32; LATENT_DIM]], q0: &JointVector) -> Result<Vec<JointVector>, String>;

    /// A short identifier for recordings (codec name and version).
    fn describe(&self) -> String;
}

/// The decoder to use until a trained codec is loaded. It refuses every latent chunk, so a latent
/// server without a codec produces a fault the operator sees, never made-up hand commands.
#[derive(Clone, Copy, Debug, Default)]
pub struct ArmsOnlyDecoder;

impl LatentDecoder for ArmsOnlyDecoder {
    fn decode(&self, _latent: &[[f32; LATENT_DIM]], _q0: &JointVector) -> Result<Vec<JointVector>, String> {
        Err("no codec loaded: cannot decode latent actions".into())
    }

    fn describe(&self) -> String {
        "none".into()
    }
}

/// One loaded codec serves several users (the client, the residual source, the matching).
impl<T: LatentDecoder + Sync + ?Sized> LatentDecoder for Arc<T> {
    fn decode(&self, latent: &[[f32; LATENT_DIM]], q0: &JointVector) -> Result<Vec<JointVector>, String> {
        (**self).decode(latent, q0)
    }

    fn describe(&self) -> String {
        (**self).describe()
    }
}
