//! A trained policy behind `dexloop serve-policy --model`: the openpi server's [`SimPolicy`] seam,
//! answering each observation with the policy's chunk (latent H x 32, or raw H x 54 increments)
//! and, when the policy has a readout, its `rl_token`. The metadata names the codec the policy was
//! trained with, so a station with another codec refuses it.

use super::policy::TrainedPolicy;
use super::samples::ActionSpace;
use crate::devices::Image;
use crate::layout::{JOINT_DIM, JointVector};
use crate::policy::observation::Observation;
use crate::policy::protocol::{self, ServerMetadata};
use crate::policy::sim_policy::{InferOutput, SimPolicy};
use crate::policy::{DType, NdArray};
use std::sync::Arc;

/// A trained policy on the openpi protocol.
pub struct ServedPolicy {
    policy: TrainedPolicy,
    /// Observation key of each camera the policy reads, by camera name (the rig's).
    image_keys: Vec<(String, String)>,
    seed: u64,
    requests: u64,
}

impl ServedPolicy {
    pub fn new(policy: TrainedPolicy, image_keys: Vec<(String, String)>, seed: u64) -> anyhow::Result<Self> {
        for camera in &policy.card.architecture.cameras {
            anyhow::ensure!(
                image_keys.iter().any(|(name, _)| name == camera),
                "the policy reads camera {camera:?}, which the rig's policy endpoint has no observation key for"
            );
        }
        Ok(ServedPolicy { policy, image_keys, seed, requests: 0 })
    }
}

fn image_of(array: &NdArray, key: &str) -> Result<Image, String> {
    match (array.dtype(), array.shape()) {
        (DType::U8, [h, w, 3]) => {
            Ok(Image { width: *w as u32, height: *h as u32, rgb: Arc::new(array.data().to_vec()) })
        }
        (dtype, shape) => Err(format!("ValueError: image {key:?} is {dtype:?} {shape:?}, expected uint8 H x W x 3")),
    }
}

impl SimPolicy for ServedPolicy {
    fn metadata(&self) -> ServerMetadata {
        let card = &self.policy.card;
        let extra = [
            ("policy", serde_json::Value::from("dexloop-sft")),
            ("model", card.weights_sha256.get(..12).unwrap_or_default().into()),
            ("codec_id", card.codec_id.clone().into()),
            // It reads the real-time chunking keys (devices/PROTOCOLS.md).
            ("dexloop_rtc", true.into()),
        ];
        let mut meta = ServerMetadata::raw_relative(card.architecture.horizon, &extra);
        meta.rl_token_dim = self.policy.rl_token_dim();
        if card.action_space == ActionSpace::Latent {
            meta.action_space = Some(protocol::ActionSpace::Latent);
            meta.action_frame = None;
        }
        meta
    }

    fn infer(&mut self, obs: &Observation) -> Result<InferOutput, String> {
        if obs.state.len() != JOINT_DIM || obs.state.iter().any(|v| !v.is_finite()) {
            return Err(format!(
                "ValueError: state has {} values (finite expected), the policy needs {JOINT_DIM}",
                obs.state.len()
            ));
        }
        let mut q = JointVector::default();
        q.0.copy_from_slice(&obs.state);
        let mut images = Vec::new();
        for (name, key) in &self.image_keys {
            if let Some(array) = obs.image(key) {
                images.push((name.clone(), Arc::new(image_of(array, key)?)));
            }
        }
        let views = self.policy.views(&images).map_err(|e| format!("KeyError: {e:#}"))?;
        let prompt = obs.prompt.clone().unwrap_or_default();
        self.requests += 1;
        let seed = super::policy::chunk_seed(self.seed, self.requests);
        let chunk = self
            .policy
            .chunk_continuing(&views, &q, &prompt, seed, obs.rtc.as_ref())
            .map_err(|e| format!("RuntimeError: {e:#}"))?;
        let width = self.policy.card.architecture.action_dim;
        let actions = chunk.values.chunks_exact(width).map(<[f32]>::to_vec).collect();
        Ok(InferOutput { actions, rl_token: chunk.rl_token })
    }
}
