//! The sim marker-holding task's reference policy, served over openpi's protocol with a tunable
//! competence: each episode (one client connection) the grip drifts open with probability
//! `1 - competence`, so about `competence` of the episodes succeed.

use super::observation::Observation;
use super::protocol::{DEFAULT_RL_TOKEN_DIM, ServerMetadata};
use super::sim_policy::{InferOutput, SimPolicy};
use crate::config::{ChunkConfig, ControlConfig};
use crate::layout::{JOINT_DIM, JointVector};
use crate::sim::hold_task::{HoldTask, HoldTaskSpec, reference_chunk};
use crate::sim::noise;

/// Drift speed of a failing episode's grip (rad/s).
const FAILING_DRIFT_RAD_PER_S: f64 = 0.2;

/// Served by `dexloop serve-policy --task hold --competence C`.
pub(crate) struct MarkerHoldPolicy {
    competence: f64,
    seed: u64,
    episode: u64,
    spec: HoldTaskSpec,
    chunks: u64,
    horizon: usize,
    executed: usize,
    period_s: f64,
}

impl MarkerHoldPolicy {
    pub fn new(competence: f64, seed: u64, chunk: &ChunkConfig, control: &ControlConfig) -> Self {
        MarkerHoldPolicy {
            competence: competence.clamp(0.0, 1.0),
            seed,
            episode: 0,
            spec: HoldTaskSpec { drift_start_s: 3.0, drift_rad_per_s: 0.0 },
            chunks: 0,
            horizon: chunk.horizon,
            executed: chunk.executed,
            period_s: 1.0 / control.rate_hz,
        }
    }
}

impl SimPolicy for MarkerHoldPolicy {
    fn metadata(&self) -> ServerMetadata {
        ServerMetadata::raw_relative(
            self.horizon,
            &[("policy", "sim-marker-hold".into()), ("competence", self.competence.into())],
        )
    }

    fn on_connect(&mut self) {
        self.episode += 1;
        let fails = noise::uniform(self.seed, 1, self.episode) >= self.competence;
        self.spec = HoldTaskSpec {
            drift_start_s: 2.0 + 2.0 * noise::uniform(self.seed, 2, self.episode),
            drift_rad_per_s: if fails { FAILING_DRIFT_RAD_PER_S } else { 0.0 },
        };
        self.chunks = 0;
    }

    fn infer(&mut self, obs: &Observation) -> Result<InferOutput, String> {
        let q0 = JointVector::from_slice(&obs.state)
            .ok_or_else(|| format!("ValueError: state has {} values, expected {JOINT_DIM}", obs.state.len()))?;
        let t0_s = (self.chunks * self.executed as u64) as f64 * self.period_s;
        self.chunks += 1;
        let frames = reference_chunk(&self.spec, t0_s, &q0, self.horizon, self.period_s);
        let actions = frames.iter().map(|f| (0..JOINT_DIM).map(|i| (f[i] - q0[i]) as f32).collect()).collect();
        // What a critic needs to tell this episode apart: time and how far the grip has opened.
        let mut token = vec![0.0f32; DEFAULT_RL_TOKEN_DIM];
        token[0] = t0_s as f32;
        token[1] = (HoldTask::new(self.spec).grip.error_rad(&q0)) as f32;
        Ok(InferOutput { actions, rl_token: Some(token) })
    }
}
