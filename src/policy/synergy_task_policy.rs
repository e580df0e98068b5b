//! The frozen reference policy of the residual-RL sim tasks ([`crate::sim::synergy_task`]), served
//! over openpi's protocol as a *latent* policy: each chunk's hand trajectory (closing onto the
//! episode's planned grasp) is encoded by the real hand codec, so the client decodes what a VLA
//! trained on codec latents would send. The `rl_token` carries the task features a critic needs.
//!
//! The scene of the current episode comes from a latest-value slot that the experiment fills
//! before each episode (the scene reset); a new scene in the slot starts the episode's clock, so
//! one connection serves a whole run.

use super::observation::Observation;
use super::protocol::{ActionSpace, ServerMetadata};
use super::sim_policy::{InferOutput, SimPolicy};
use crate::codec::ActionCodec;
use crate::devices::slot::LatestSlot;
use crate::layout::{Block, JOINT_DIM, JointVector, Side};
use crate::sim::synergy_task::{SynergyScene, token_features};
use std::sync::Arc;

/// Served by the residual-RL experiment.
pub(crate) struct SynergyTaskPolicy {
    codec: Arc<ActionCodec>,
    scenes: LatestSlot<SynergyScene>,
    /// The slot count of the scene being served.
    scene_count: u64,
    token_dim: usize,
    horizon: usize,
    executed: usize,
    period_s: f64,
    chunks: u64,
    /// The hands at the episode's first request (where the reference closes from).
    start: Option<JointVector>,
}

impl SynergyTaskPolicy {
    pub fn new(
        codec: Arc<ActionCodec>,
        scenes: LatestSlot<SynergyScene>,
        token_dim: usize,
        chunk: &crate::config::ChunkConfig,
        rate_hz: f64,
    ) -> Self {
        SynergyTaskPolicy {
            codec,
            scenes,
            scene_count: 0,
            token_dim,
            horizon: chunk.horizon,
            executed: chunk.executed,
            period_s: 1.0 / rate_hz,
            chunks: 0,
            start: None,
        }
    }
}

impl SimPolicy for SynergyTaskPolicy {
    fn metadata(&self) -> ServerMetadata {
        ServerMetadata {
            action_space: Some(ActionSpace::Latent),
            action_frame: None,
            action_horizon: Some(self.horizon),
            rl_token_dim: Some(self.token_dim),
            other: [
                ("policy".to_string(), "sim-synergy-reference".into()),
                ("codec".to_string(), self.codec.card.codec_id().into()),
            ]
            .into_iter()
            .collect(),
        }
    }

    fn infer(&mut self, obs: &Observation) -> Result<InferOutput, String> {
        let (count, scene) = self.scenes.get_with_count();
        let scene = scene.ok_or("RuntimeError: no scene was set for this episode")?;
        if count != self.scene_count {
            self.scene_count = count;
            self.chunks = 0;
            self.start = None;
        }
        let q0 = JointVector::from_slice(&obs.state)
            .ok_or_else(|| format!("ValueError: state has {} values, expected {JOINT_DIM}", obs.state.len()))?;
        let start = *self.start.get_or_insert(q0);
        let t0_s = (self.chunks * self.executed as u64) as f64 * self.period_s;
        self.chunks += 1;
        // Arms hold still; each hand follows the reference's closing trajectory.
        let commands: Vec<JointVector> = (1..=self.horizon)
            .map(|k| {
                let mut q = q0;
                for side in Side::BOTH {
                    let hand =
                        scene.reference_hand(side, start.block(Block::hand(side)), t0_s + k as f64 * self.period_s);
                    q.block_mut(Block::hand(side)).copy_from_slice(&hand);
                }
                q
            })
            .collect();
        let latent = self.codec.encode_chunk(&q0, &commands).map_err(|e| format!("RuntimeError: {e}"))?;
        let features = token_features(&scene, &q0, t0_s);
        if features.len() > self.token_dim {
            return Err(format!(
                "ValueError: rl_token_dim {} is too small for the {} task features",
                self.token_dim,
                features.len()
            ));
        }
        let mut token = features;
        token.resize(self.token_dim, 0.0);
        Ok(InferOutput { actions: latent.iter().map(|r| r.to_vec()).collect(), rl_token: Some(token) })
    }
}
