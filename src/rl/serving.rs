//! The serving side of paper Algorithm dexlrl, one call per chunk: the actor's bounded correction
//! (zero in warm-up), exploration noise (none in evaluation), eq. accumulate and the task mask,
//! `z = z_ref + dz` with hand latents clamped to b^z; the step is kept for the replay buffer
//! (z_ref and dz separately) until the operator labels the episode.
//!
//! It never waits: the actor is whatever snapshot was last offered and checked. A snapshot that
//! fails its check, or an actor call that fails, leaves the last good actor (or the zero residual:
//! the reference alone) in charge and is reported as an alarm message.

use super::learner::Phase;
use super::noise::ExplorationNoise;
use super::replay::{Episode, Step};
use super::residual::{ResidualSpace, compose_latent};
use super::snapshot::ActorSnapshot;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

/// One chunk's observation as the residual sees it.
pub(crate) struct ChunkInput<'a> {
    /// h_rl.
    pub token: &'a [f32],
    /// q at the chunk start.
    pub state: &'a [f32],
    /// z_ref (or a_ref for the raw variant), H x width.
    pub reference: &'a [f32],
}

/// What to execute for one chunk.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct ResidualChunk {
    /// `z_ref + dz`, hand latents clamped: H x width, for the decoder.
    pub action: Vec<f32>,
    /// The masked residual that was applied.
    pub residual: Vec<f32>,
    /// The actor snapshot that produced it (`None`: actor disabled or unavailable).
    pub actor_version: Option<u64>,
    /// An actor fault met on this chunk (the residual fell back to zero + noise).
    pub alarm: Option<String>,
}

/// What the serving loop executed since the last [`ResidualServing::take_stats`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct ServingStats {
    pub chunks: usize,
    /// Chunks whose correction came from an actor snapshot.
    pub actor_chunks: usize,
    /// Sum of squares and count of the applied residual's active values over the executed frames.
    pub residual_sq: f64,
    pub residual_values: usize,
}

impl ServingStats {
    /// RMS of the applied residual (latent units, or rad for the raw variant).
    pub(crate) fn residual_rms(&self) -> f64 {
        if self.residual_values == 0 { 0.0 } else { (self.residual_sq / self.residual_values as f64).sqrt() }
    }
}

/// Why an episode could not go to the learner.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub(crate) enum LabelError {
    #[error("episode of {chunks} chunks ended without a success/failure label; it is kept out of the replay buffer")]
    Missing { chunks: usize },
}

/// The per-chunk residual policy of one run.
pub(crate) struct ResidualServing {
    space: ResidualSpace,
    noise: ExplorationNoise,
    /// b^z per hand latent (ignored by the raw variant, whose space is 54-D).
    envelopes: super::residual::HandEnvelopes,
    phase: Phase,
    /// Evaluation mode: no exploration noise.
    evaluating: bool,
    actor: Option<Arc<ActorSnapshot>>,
    /// Critic Q1, for the value of each executed chunk (shown live; never used to act).
    critic: Option<Arc<ActorSnapshot>>,
    /// Q1 of the current episode's chunks, oldest first.
    values: Vec<f64>,
    rng: ChaCha8Rng,
    steps: Vec<Step>,
    stats: ServingStats,
}

impl ResidualServing {
    /// Each hand's latent envelope the composed chunk is clamped to.
    #[cfg(test)]
    pub(crate) fn envelopes(&self) -> &super::residual::HandEnvelopes {
        &self.envelopes
    }

    pub fn new(
        space: ResidualSpace,
        noise: ExplorationNoise,
        envelopes: super::residual::HandEnvelopes,
        seed: u64,
    ) -> Self {
        ResidualServing {
            space,
            noise,
            envelopes,
            phase: Phase::Warmup,
            evaluating: false,
            actor: None,
            critic: None,
            values: Vec::new(),
            rng: ChaCha8Rng::seed_from_u64(seed),
            steps: Vec::new(),
            stats: ServingStats::default(),
        }
    }

    /// What was executed since the last call.
    pub(crate) fn take_stats(&mut self) -> ServingStats {
        std::mem::take(&mut self.stats)
    }

    /// Residual dimensions per frame: 32 (latent) or 54 (the raw baseline).
    pub fn width(&self) -> usize {
        self.space.width()
    }

    #[cfg(test)]
    pub fn phase(&self) -> Phase {
        self.phase
    }

    pub(crate) fn set_phase(&mut self, phase: Phase) {
        self.phase = phase;
    }

    pub(crate) fn set_evaluating(&mut self, evaluating: bool) {
        self.evaluating = evaluating;
    }

    /// The version of the actor in charge.
    #[cfg(test)]
    pub(crate) fn actor_version(&self) -> Option<u64> {
        self.actor.as_ref().map(|a| a.version)
    }

    /// Take a new snapshot if it checks out; otherwise keep the last good one.
    pub(crate) fn offer_snapshot(
        &mut self,
        snapshot: Arc<ActorSnapshot>,
    ) -> Result<(), super::snapshot::SnapshotError> {
        adopt_if_good(&mut self.actor, snapshot)
    }

    /// Take a new critic snapshot if it checks out (a bad one leaves the last good one).
    pub(crate) fn offer_critic(&mut self, snapshot: Arc<ActorSnapshot>) -> Result<(), super::snapshot::SnapshotError> {
        adopt_if_good(&mut self.critic, snapshot)
    }

    /// The critic's value of each chunk executed in the current episode, oldest first.
    pub(crate) fn episode_values(&self) -> &[f64] {
        &self.values
    }

    /// One chunk (Algorithm dexlrl, serving loop body).
    pub fn act(&mut self, input: &ChunkInput) -> ResidualChunk {
        let (c, w) = (self.space.executed, self.space.width());
        if input.reference.len() != self.space.horizon * w {
            // Not a chunk of this run's shape: execute the reference alone, keep nothing.
            return ResidualChunk {
                action: input.reference.to_vec(),
                residual: vec![0.0; input.reference.len()],
                actor_version: None,
                alarm: Some(format!(
                    "reference chunk has {} values, the residual needs {} (H x {w}); using the reference alone",
                    input.reference.len(),
                    self.space.horizon * w
                )),
            };
        }
        let mut alarm = None;
        let mut actor_version = None;
        let mut corrections = vec![0.0f32; c * w];
        if self.phase == Phase::Joint
            && let Some(actor) = &self.actor
        {
            match actor.forward(input.token, input.state, &input.reference[..c * w]) {
                Ok(pre) => {
                    corrections = self.space.bound_output(&pre);
                    actor_version = Some(actor.version);
                }
                Err(e) => alarm = Some(format!("residual actor: {e}; using the reference alone")),
            }
        }
        if !self.evaluating {
            for (v, e) in corrections.iter_mut().zip(self.noise.sample(&self.space, &mut self.rng)) {
                *v += e;
            }
        }
        let residual = self.space.residual(&corrections);
        self.stats.chunks += 1;
        self.stats.actor_chunks += usize::from(actor_version.is_some());
        for (k, v) in residual.iter().enumerate().take(c * w) {
            if self.space.active(k % w) {
                self.stats.residual_sq += f64::from(*v).powi(2);
                self.stats.residual_values += 1;
            }
        }
        let action = if w == crate::layout::LATENT_DIM {
            compose_latent(input.reference, &residual, &self.envelopes)
        } else {
            input.reference.iter().zip(&residual).map(|(a, b)| a + b).collect()
        };
        if let Some(critic) = &self.critic {
            if let Some(Ok(q)) = critic.value(input.token, input.state, &input.reference[..c * w], &residual[..c * w]) {
                self.values.push(f64::from(q));
            }
        }
        if !self.evaluating {
            self.steps.push(Step {
                token: input.token.to_vec(),
                state: input.state.to_vec(),
                reference: input.reference.to_vec(),
                residual: residual.clone(),
            });
        }
        ResidualChunk { action, residual, actor_version, alarm }
    }

    /// Chunks collected in the current episode.
    #[cfg(test)]
    pub(crate) fn pending_chunks(&self) -> usize {
        self.steps.len()
    }

    /// Close the episode with the operator's label (`None`: no label was given).
    pub(crate) fn finish_episode(&mut self, success: Option<bool>) -> Result<Episode, LabelError> {
        let steps = std::mem::take(&mut self.steps);
        self.values.clear();
        match success {
            Some(success) => Ok(Episode { steps, success }),
            None => Err(LabelError::Missing { chunks: steps.len() }),
        }
    }
}

/// Put a new snapshot version into `slot` once it checks out; a bad one leaves the last good one.
fn adopt_if_good(
    slot: &mut Option<Arc<ActorSnapshot>>,
    snapshot: Arc<ActorSnapshot>,
) -> Result<(), super::snapshot::SnapshotError> {
    if slot.as_ref().is_some_and(|held| held.version == snapshot.version) {
        return Ok(());
    }
    snapshot.check()?;
    *slot = Some(snapshot);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::init::Init;
    use crate::codec::model::Dense;
    use crate::config::{ChunkConfig, ResidualScope, RlConfig};
    use crate::rl::nets::{ChunkActor, NetDims};
    use burn::module::Param;
    use burn::tensor::Device;

    const H: usize = 6;
    const C: usize = 4;

    fn serving(scope: ResidualScope) -> ResidualServing {
        let rl = RlConfig { scope, ..RlConfig::default() };
        let space = ResidualSpace::latent(&rl, &ChunkConfig { horizon: H, executed: C });
        ResidualServing::new(space, ExplorationNoise::from_config(&rl), [vec![1.0; 9], vec![1.0; 9]], 3)
    }

    fn actor(version: u64, bias: f32) -> Arc<ActorSnapshot> {
        let dims = NetDims { token: 4, state: 54, chunk: C * 32, hidden: 8, out: C * 32 };
        let device = Device::flex();
        let mut a = ChunkActor::init(&dims, 1, &device);
        a.head = Dense::init(8, dims.out, &mut Init::new(2), &device);
        a.head.bias = Param::from_tensor(crate::codec::model::tensor1(vec![bias; dims.out], &device));
        Arc::new(ActorSnapshot::from_actor(&a, version).unwrap())
    }

    fn input() -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        (vec![0.1; 4], vec![0.0; 54], vec![0.5; H * 32])
    }

    #[test]
    fn warmup_explores_around_the_reference_and_evaluation_is_the_reference() {
        let mut s = serving(ResidualScope::RightHand);
        s.offer_snapshot(actor(1, 5.0)).unwrap();
        let (t, q, r) = input();
        let out = s.act(&ChunkInput { token: &t, state: &q, reference: &r });
        assert_eq!(out.actor_version, None, "the actor is disabled in warm-up");
        assert!(out.residual.iter().any(|v| *v != 0.0), "exploration noise");
        for i in 0..H {
            for d in 0..23 {
                assert_eq!(out.action[i * 32 + d], 0.5, "masked dims stay at the reference");
            }
        }
        s.set_evaluating(true);
        let out = s.act(&ChunkInput { token: &t, state: &q, reference: &r });
        assert_eq!(out.action, r);
        assert_eq!(s.pending_chunks(), 1, "evaluation chunks are not training data");
    }

    #[test]
    fn the_joint_phase_executes_the_actor_within_its_bounds() {
        let mut s = serving(ResidualScope::Full);
        s.set_phase(Phase::Joint);
        s.set_evaluating(true);
        s.offer_snapshot(actor(4, 50.0)).unwrap();
        let (t, q, r) = input();
        let out = s.act(&ChunkInput { token: &t, state: &q, reference: &r });
        assert_eq!(out.actor_version, Some(4));
        // Saturated tanh: hand latents +0.10 per active frame (0.5 + 0.1), arms +0.002 per frame.
        assert!((out.action[7] - 0.6).abs() < 1e-5);
        assert!((out.action[(C - 1) * 32] - (0.5 + 0.002 * C as f32)).abs() < 1e-5);
        assert!((out.action[(H - 1) * 32] - (0.5 + 0.002 * C as f32)).abs() < 1e-5, "arm held after C");
        assert_eq!(out.action[(H - 1) * 32 + 7], 0.5, "hand residual zero after C");
    }

    #[test]
    fn a_bad_snapshot_or_actor_fault_keeps_the_last_good_actor_or_the_reference() {
        let mut s = serving(ResidualScope::Full);
        s.set_phase(Phase::Joint);
        s.set_evaluating(true);
        s.offer_snapshot(actor(1, 0.0)).unwrap();
        let (t, q, r) = input();
        // A wrong-sized token makes the actor call fail: reference alone, with an alarm.
        let out = s.act(&ChunkInput { token: &t[..3], state: &q, reference: &r });
        assert_eq!(out.action, r);
        assert!(out.alarm.as_deref().is_some_and(|a| a.contains("token")), "{:?}", out.alarm);
        assert_eq!(s.actor_version(), Some(1));
    }

    #[test]
    fn a_reference_of_the_wrong_shape_is_executed_alone() {
        let mut s = serving(ResidualScope::Full);
        let (t, q, r) = input();
        let out = s.act(&ChunkInput { token: &t, state: &q, reference: &r[..5 * 32] });
        assert_eq!(out.action, r[..5 * 32].to_vec());
        assert!(out.alarm.is_some_and(|a| a.contains("160 values")));
        assert_eq!(s.pending_chunks(), 0);
    }

    #[test]
    fn episodes_need_a_label() {
        let mut s = serving(ResidualScope::Full);
        let (t, q, r) = input();
        for _ in 0..3 {
            s.act(&ChunkInput { token: &t, state: &q, reference: &r });
        }
        assert_eq!(s.finish_episode(None), Err(LabelError::Missing { chunks: 3 }));
        s.act(&ChunkInput { token: &t, state: &q, reference: &r });
        let e = s.finish_episode(Some(false)).unwrap();
        assert_eq!((e.steps.len(), e.success), (1, false));
        assert_eq!(e.steps[0].reference, r);
    }
}
