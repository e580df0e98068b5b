//! What the simulated policy server runs: the [`SimPolicy`] trait and the trivial [`HoldSimPolicy`].
//! Task-aware sim policies implement the same trait; the server does not care which one it serves.

use super::observation::Observation;
use super::protocol::ServerMetadata;
use crate::config::ChunkConfig;
use crate::layout::JOINT_DIM;

/// One inference: `actions` has H rows of the declared action space's width (54 raw or 32
/// latent); `rl_token`, if any, has the declared `rl_token_dim` values.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct InferOutput {
    pub actions: Vec<Vec<f32>>,
    pub rl_token: Option<Vec<f32>>,
}

/// A policy the simulated server can serve.
pub trait SimPolicy: Send {
    /// The metadata frame sent on every connect (action space, frame, horizon, token width, name).
    fn metadata(&self) -> ServerMetadata;

    /// A client connected; a new episode may start. Default: nothing.
    fn on_connect(&mut self) {}

    /// Answer one observation. An `Err` is reported to the client as a server error (a traceback
    /// text frame, then close code 1011), as openpi does for a raised exception.
    fn infer(&mut self, obs: &Observation) -> Result<InferOutput, String>;
}

/// Returns all-zero relative actions (hold still) and no RL token: the cheapest possible policy,
/// for measuring protocol overhead.
#[derive(Clone, Copy, Debug)]
pub struct HoldSimPolicy {
    horizon: usize,
}

impl HoldSimPolicy {
    pub fn new(chunk: &ChunkConfig) -> HoldSimPolicy {
        HoldSimPolicy { horizon: chunk.horizon }
    }
}

impl SimPolicy for HoldSimPolicy {
    fn metadata(&self) -> ServerMetadata {
        ServerMetadata::raw_relative(self.horizon, &[("policy", "hold".into())])
    }

    fn infer(&mut self, _obs: &Observation) -> Result<InferOutput, String> {
        Ok(InferOutput { actions: vec![vec![0.0; JOINT_DIM]; self.horizon], rl_token: None })
    }
}
