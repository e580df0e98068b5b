//! One chunk-level TD3 gradient step (paper Algorithm dexlrl, learner part): the twin critics
//! regress on eq. critic-target at every step; in the joint phase the actor then minimises
//! eq. actor-loss through the freshly updated Q1, and the target copies follow by Polyak
//! averaging (the target actor only in the joint phase). During warm-up the actor is disabled,
//! so the next-chunk residual of the target is zero, as it was when the data was collected.
//!
//! The residual rules (eq. actor, accumulate, task-residual-mask) are the ones of
//! [`crate::rl::residual::ResidualSpace`], written as tensor ops so gradients reach the actor.

use super::ValueRange;
use crate::codec::model::{tensor2, tensor3};
use crate::config::RlConfig;
use crate::rl::adam::FusedAdam;
use crate::rl::nets::{ChunkActor, NetDims, SoftUpdate, TwinCritic};
use crate::rl::residual::{DimRole, ResidualSpace};
use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};

/// A training batch, row-major, `b` transitions. Chunks are `b x H x width`.
#[derive(Clone, Debug, Default)]
pub struct Batch {
    pub size: usize,
    pub token: Vec<f32>,
    pub state: Vec<f32>,
    pub reference: Vec<f32>,
    /// The stored, masked residual that was executed (with its exploration noise).
    pub residual: Vec<f32>,
    pub reward: Vec<f32>,
    /// 1 for a terminal transition.
    pub done: Vec<f32>,
    /// Next-chunk quantities; any values for terminal transitions (they are not bootstrapped).
    pub next_token: Vec<f32>,
    pub next_state: Vec<f32>,
    pub next_reference: Vec<f32>,
    /// 1 keeps the sample's reference input to the actor, 0 drops it (reference dropout).
    pub keep_reference: Vec<f32>,
}

impl Batch {
    /// `rl.batch_size` transitions of random values over chunks of `horizon` latent frames, one in
    /// ten terminal with reward -1, every other one keeping its reference: shapes, not data, for
    /// the benchmarks and the device checks.
    pub fn random(rl: &RlConfig, horizon: usize, seed: u64) -> Batch {
        let b = rl.batch_size;
        let mut r = crate::codec::init::Init::new(seed);
        let cw = horizon * crate::layout::LATENT_DIM;
        Batch {
            size: b,
            token: r.normal(b * rl.rl_token_dim),
            state: r.normal(b * crate::layout::JOINT_DIM),
            reference: r.normal(b * cw),
            residual: r.normal(b * cw).iter().map(|v| 0.01 * v).collect(),
            reward: (0..b).map(|i| if i % 10 == 0 { -1.0 } else { 0.0 }).collect(),
            done: (0..b).map(|i| if i % 10 == 0 { 1.0 } else { 0.0 }).collect(),
            next_token: r.normal(b * rl.rl_token_dim),
            next_state: r.normal(b * crate::layout::JOINT_DIM),
            next_reference: r.normal(b * cw),
            keep_reference: (0..b).map(|i| (i % 2) as f32).collect(),
        }
    }
}

/// Losses of one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepLosses {
    pub critic: f64,
    /// `None` in the warm-up phase.
    pub actor: Option<f64>,
    pub mean_q: f64,
}

/// Why a step failed.
#[derive(Debug, thiserror::Error)]
pub enum UpdateError {
    #[error("batch field {field} has {got} values, expected {expected}")]
    Shape { field: &'static str, got: usize, expected: usize },
    #[error("tensor backend: {0}")]
    Backend(String),
    #[error("the learner lost its networks after an earlier failure")]
    Lost,
}

/// Widths of the learner's inputs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LearnerDims {
    pub token: usize,
    pub state: usize,
}

/// Actor, twin critics, their targets and optimizers.
pub struct Td3 {
    space: ResidualSpace,
    dims: LearnerDims,
    actor: Option<ChunkActor>,
    critics: Option<TwinCritic>,
    target_actor: Option<ChunkActor>,
    target_critics: Option<TwinCritic>,
    actor_optim: FusedAdam,
    critic_optim: FusedAdam,
    rl: RlConfig,
    /// The critics' values lie in this range (from `rl.failure_reward`).
    value_range: ValueRange,
    discount: f64,
    device: Device,
    /// `[C, H]`: frame j's increment counts towards frame i while j <= min(i, C - 1).
    accumulate_t: Tensor<2>,
    /// `[1, 1, width]` masks of active arm and active hand dimensions.
    arm_mask: Tensor<3>,
    hand_mask: Tensor<3>,
    /// `[1, C * width]` bounds b^c.
    bounds: Tensor<2>,
}

impl Td3 {
    /// Fresh nets from `seed` on `device` (autodiff is added here).
    pub fn new(space: ResidualSpace, dims: LearnerDims, rl: &RlConfig, seed: u64, device: &Device) -> Self {
        let device = device.clone().autodiff();
        let (h, c, w) = (space.horizon, space.executed, space.width());
        let actor_dims =
            NetDims { token: dims.token, state: dims.state, chunk: c * w, hidden: rl.hidden_dim, out: c * w };
        let critic_dims = NetDims { out: 1, ..actor_dims };
        let actor = ChunkActor::init(&actor_dims, seed, &device);
        let critics = TwinCritic::init(&critic_dims, seed.wrapping_add(1000), &device);
        let mut acc = vec![0.0f32; c * h];
        for j in 0..c {
            for i in j..h {
                acc[j * h + i] = 1.0;
            }
        }
        let role_mask = |role: DimRole| -> Tensor<3> {
            let m: Vec<f32> = (0..w).map(|d| f32::from(u8::from(space.role(d) == role && space.active(d)))).collect();
            tensor3(m, [1, 1, w], &device)
        };
        let bounds: Vec<f32> = (0..c * w).map(|k| space.bound(k % w)).collect();
        Td3 {
            accumulate_t: tensor2(acc, [c, h], &device),
            arm_mask: role_mask(DimRole::Arm),
            hand_mask: role_mask(DimRole::Hand),
            bounds: tensor2(bounds, [1, c * w], &device),
            target_actor: Some(actor.clone().no_grad()),
            target_critics: Some(critics.clone().no_grad()),
            actor: Some(actor),
            critics: Some(critics),
            actor_optim: FusedAdam::new(rl.actor_adam_epsilon),
            // PyTorch's default, as in bench/pytorch_rl.py; only the actor's is tuned.
            critic_optim: FusedAdam::new(1e-8),
            discount: rl.chunk_discount(c),
            value_range: ValueRange::of_rewards(rl.failure_reward),
            rl: rl.clone(),
            space,
            dims,
            device,
        }
    }

    /// The range the critics' values are mapped into (serving copies map theirs the same way).
    pub(crate) fn value_range(&self) -> ValueRange {
        self.value_range
    }

    pub fn space(&self) -> &ResidualSpace {
        &self.space
    }

    /// The current actor (on the autodiff device).
    pub fn actor(&self) -> Result<&ChunkActor, UpdateError> {
        self.actor.as_ref().ok_or(UpdateError::Lost)
    }

    pub fn critics(&self) -> Result<&TwinCritic, UpdateError> {
        self.critics.as_ref().ok_or(UpdateError::Lost)
    }

    /// A critic head's output as a value (the tensor form of [`ValueRange::value`]).
    fn value(&self, head: Tensor<2>) -> Tensor<2> {
        let range = self.value_range;
        burn::tensor::activation::sigmoid(head).mul_scalar(range.high - range.low).add_scalar(range.low)
    }

    /// Eq. actor + accumulate + task-residual-mask on `[b, C * width]` pre-tanh outputs.
    fn residual(&self, pre: Tensor<2>) -> Tensor<3> {
        let (h, c, w) = (self.space.horizon, self.space.executed, self.space.width());
        let b = pre.dims()[0];
        let corr = pre.tanh() * self.bounds.clone();
        self.residual_from_corrections(corr.reshape([b, c, w]), b, h, c, w)
    }

    fn residual_from_corrections(&self, corr: Tensor<3>, b: usize, h: usize, c: usize, w: usize) -> Tensor<3> {
        // Arm: running sums, held after C, via [b*w, C] x [C, H].
        let per_dim = corr.clone().swap_dims(1, 2).reshape([b * w, c]);
        let arm = per_dim.matmul(self.accumulate_t.clone()).reshape([b, w, h]).swap_dims(1, 2);
        // Hand: the corrections themselves, zero after C.
        let hand = if h > c { Tensor::cat(vec![corr, Tensor::zeros([b, h - c, w], &self.device)], 1) } else { corr };
        arm * self.arm_mask.clone() + hand * self.hand_mask.clone()
    }

    /// The executed frames of a `[b, H, width]` chunk as `[b, C * width]`.
    fn executed(&self, chunk: Tensor<3>) -> Tensor<2> {
        let b = chunk.dims()[0];
        let (c, w) = (self.space.executed, self.space.width());
        chunk.narrow(1, 0, c).reshape([b, c * w])
    }

    fn check(&self, batch: &Batch) -> Result<(), UpdateError> {
        let b = batch.size;
        let chunk = self.space.horizon * self.space.width();
        for (field, got, expected) in [
            ("token", batch.token.len(), b * self.dims.token),
            ("state", batch.state.len(), b * self.dims.state),
            ("reference", batch.reference.len(), b * chunk),
            ("residual", batch.residual.len(), b * chunk),
            ("reward", batch.reward.len(), b),
            ("done", batch.done.len(), b),
            ("next_token", batch.next_token.len(), b * self.dims.token),
            ("next_state", batch.next_state.len(), b * self.dims.state),
            ("next_reference", batch.next_reference.len(), b * chunk),
            ("keep_reference", batch.keep_reference.len(), b),
        ] {
            if got != expected {
                return Err(UpdateError::Shape { field, got, expected });
            }
        }
        Ok(())
    }

    /// Eq. critic-target for every sample of `batch`, through the target critics (and, in the joint
    /// phase, the target actor's next residual; in warm-up a zero one): `[b, 1]`, no gradient.
    fn critic_targets(&self, batch: &Batch, joint: bool) -> Result<Tensor<2>, UpdateError> {
        let (b, h, w) = (batch.size, self.space.horizon, self.space.width());
        let dev = &self.device;
        let t2 = |v: &[f32], cols: usize| tensor2(v.to_vec(), [b, cols], dev);
        let next_token = t2(&batch.next_token, self.dims.token);
        let next_state = t2(&batch.next_state, self.dims.state);
        let next_reference = tensor3(batch.next_reference.clone(), [b, h, w], dev);

        // Eq. critic-target with the target actor's (or, in warm-up, a zero) next residual.
        let target_critics = self.target_critics.as_ref().ok_or(UpdateError::Lost)?;
        let next_dz = if joint {
            let target_actor = self.target_actor.as_ref().ok_or(UpdateError::Lost)?;
            let pre =
                target_actor.forward(next_token.clone(), next_state.clone(), self.executed(next_reference.clone()));
            self.residual(pre)
        } else {
            Tensor::zeros([b, h, w], dev)
        };
        let next_action = self.executed(next_reference + next_dz);
        let q1n = self.value(target_critics.q1.forward(next_token.clone(), next_state.clone(), next_action.clone()));
        let q2n = self.value(target_critics.q2.forward(next_token, next_state, next_action));
        let not_done = tensor2(batch.done.iter().map(|d| 1.0 - d).collect(), [b, 1], dev);
        let reward = tensor2(batch.reward.clone(), [b, 1], dev);
        Ok((reward + not_done * q1n.min_pair(q2n).mul_scalar(self.discount)).detach())
    }

    /// One critic step, then (if `joint`) one actor step, then the Polyak updates.
    pub fn step(&mut self, batch: &Batch, joint: bool) -> Result<StepLosses, UpdateError> {
        self.check(batch)?;
        let (b, h, w) = (batch.size, self.space.horizon, self.space.width());
        let dev = &self.device;
        let t2 = |v: &[f32], cols: usize| tensor2(v.to_vec(), [b, cols], dev);
        let t3 = |v: &[f32]| tensor3(v.to_vec(), [b, h, w], dev);
        let token = t2(&batch.token, self.dims.token);
        let state = t2(&batch.state, self.dims.state);
        let reference = t3(&batch.reference);
        let y = self.critic_targets(batch, joint)?;

        let critics = self.critics.take().ok_or(UpdateError::Lost)?;
        let action = self.executed(reference.clone() + t3(&batch.residual));
        let q1 = self.value(critics.q1.forward(token.clone(), state.clone(), action.clone()));
        let q2 = self.value(critics.q2.forward(token.clone(), state.clone(), action));
        let critic_loss = (q1.clone() - y.clone()).square().mean() + (q2 - y).square().mean();
        let grads = GradientsParams::from_grads(critic_loss.backward(), &critics);
        let critics = self.critic_optim.step(self.rl.critic_lr, critics, grads).map_err(UpdateError::Backend)?;
        let mean_q = scalar(q1.mean())?;
        let critic = scalar(critic_loss)?;

        let actor_loss = if joint {
            let actor = self.actor.take().ok_or(UpdateError::Lost)?;
            let keep = tensor2(batch.keep_reference.clone(), [b, 1], dev);
            let pre = actor.forward(token.clone(), state.clone(), self.executed(reference.clone()) * keep);
            let dz = self.residual(pre);
            let z = reference + dz.clone();
            // A constant copy of Q1: the actor loss needs gradients through Q1's input only, not
            // for its weights (skipping those is a third of the backward pass through Q1).
            let q1 = critics.q1.clone().no_grad();
            let q = self.value(q1.forward(token, state, self.executed(z.clone())));
            let residual_penalty = dz.square().sum_dims(&[1, 2]).mean();
            let second =
                z.clone().narrow(1, 2, h - 2) - z.clone().narrow(1, 1, h - 2).mul_scalar(2.0) + z.narrow(1, 0, h - 2);
            let smooth_penalty = second.square().sum_dims(&[1, 2]).div_scalar((h - 2) as f64).mean();
            let loss = q.mean().mul_scalar(-self.rl.beta_q)
                + residual_penalty.mul_scalar(self.rl.beta_residual)
                + smooth_penalty.mul_scalar(self.rl.beta_smooth);
            let mut all = loss.backward();
            let grads = GradientsParams::from_module(&mut all, &actor);
            let actor = self.actor_optim.step(self.rl.actor_lr, actor, grads).map_err(UpdateError::Backend)?;
            let value = scalar(loss)?;
            let target = self.target_actor.take().ok_or(UpdateError::Lost)?;
            self.target_actor = Some(target.soft_update(&actor, self.rl.polyak));
            self.actor = Some(actor);
            Some(value)
        } else {
            None
        };
        let target = self.target_critics.take().ok_or(UpdateError::Lost)?;
        self.target_critics = Some(target.soft_update(&critics, self.rl.polyak));
        self.critics = Some(critics);
        Ok(StepLosses { critic, actor: actor_loss, mean_q })
    }

    /// The actor's pre-tanh output for one observation (the slow burn path; serving uses the
    /// plain-Rust snapshot).
    #[cfg(test)]
    pub(crate) fn actor_output(
        &self,
        token: &[f32],
        state: &[f32],
        reference: &[f32],
    ) -> Result<Vec<f32>, UpdateError> {
        let (h, w) = (self.space.horizon, self.space.width());
        let actor = self.actor()?;
        let dev = &self.device;
        let out = actor.forward(
            tensor2(token.to_vec(), [1, self.dims.token], dev),
            tensor2(state.to_vec(), [1, self.dims.state], dev),
            self.executed(tensor3(reference.to_vec(), [1, h, w], dev)),
        );
        out.into_data().try_to_vec::<f32>().map_err(|e| UpdateError::Backend(format!("{e:?}")))
    }

    /// Q1 and Q2 of one stored transition's action.
    pub fn critic_values(
        &self,
        token: &[f32],
        state: &[f32],
        reference: &[f32],
        residual: &[f32],
    ) -> Result<(f64, f64), UpdateError> {
        let (h, w) = (self.space.horizon, self.space.width());
        let critics = self.critics()?;
        let dev = &self.device;
        let tok = tensor2(token.to_vec(), [1, self.dims.token], dev);
        let st = tensor2(state.to_vec(), [1, self.dims.state], dev);
        let z: Vec<f32> = reference.iter().zip(residual).map(|(a, b)| a + b).collect();
        let action = self.executed(tensor3(z, [1, h, w], dev));
        let q1 = self.value(critics.q1.forward(tok.clone(), st.clone(), action.clone()));
        let q2 = self.value(critics.q2.forward(tok, st, action));
        Ok((scalar(q1.reshape([1]))?, scalar(q2.reshape([1]))?))
    }
}

fn scalar(t: Tensor<1>) -> Result<f64, UpdateError> {
    let v = t.into_data().try_to_vec::<f32>().map_err(|e| UpdateError::Backend(format!("{e:?}")))?;
    Ok(f64::from(v.first().copied().unwrap_or(f32::NAN)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{ChunkConfig, ResidualScope};
    use crate::rl::residual::residual_norm_sq;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn paper_sized_nets_have_table_model_zoo_parameter_counts() {
        let rl = RlConfig::default();
        let chunk = ChunkConfig::default();
        let c = chunk.executed * 32;
        let actor = NetDims { token: rl.rl_token_dim, state: 54, chunk: c, hidden: rl.hidden_dim, out: c };
        let critic = NetDims { out: 1, ..actor };
        assert_eq!(actor.param_count(), 1_212_960);
        assert_eq!(critic.param_count(), 1_007_617);
        assert_eq!(actor.param_count() + 2 * critic.param_count(), 3_228_194); // 3.23 M
        let device = Device::flex();
        assert_eq!(ChunkActor::init(&actor, 0, &device).num_params(), actor.param_count());
        assert_eq!(TwinCritic::init(&critic, 0, &device).num_params(), 2 * critic.param_count());
    }

    fn small() -> (RlConfig, ResidualSpace, LearnerDims) {
        let rl = RlConfig { hidden_dim: 32, ..RlConfig::default() };
        let chunk = ChunkConfig { horizon: 6, executed: 4 };
        (rl.clone(), ResidualSpace::latent(&rl, &chunk), LearnerDims { token: 8, state: 54 })
    }

    #[test]
    fn the_zero_initialised_head_starts_at_a_zero_residual() {
        let (rl, space, dims) = small();
        let td3 = Td3::new(space, dims, &rl, 3, &Device::flex());
        let out = td3.actor_output(&[0.3; 8], &[0.1; 54], &[0.5; 6 * 32]).unwrap();
        assert_eq!(out.len(), 4 * 32);
        assert!(out.iter().all(|v| *v == 0.0));
    }

    #[test]
    fn tensor_residual_equals_the_reference_rules() {
        let rl = RlConfig { hidden_dim: 16, scope: ResidualScope::RightHand, ..RlConfig::default() };
        let space = ResidualSpace::latent(
            &RlConfig { scope: ResidualScope::Full, ..rl.clone() },
            &ChunkConfig { horizon: 6, executed: 4 },
        );
        for space in [space.clone(), ResidualSpace::latent(&rl, &ChunkConfig { horizon: 6, executed: 4 })] {
            let td3 = Td3::new(space.clone(), LearnerDims { token: 2, state: 54 }, &rl, 1, &Device::flex());
            let mut rng = ChaCha8Rng::seed_from_u64(2);
            let pre: Vec<f32> = (0..2 * 4 * 32).map(|_| rng.random_range(-2.0..2.0)).collect();
            let got =
                td3.residual(tensor2(pre.clone(), [2, 4 * 32], &td3.device)).into_data().try_to_vec::<f32>().unwrap();
            for s in 0..2 {
                let want = space.residual(&space.bound_output(&pre[s * 128..(s + 1) * 128]));
                for (g, w) in got[s * 192..(s + 1) * 192].iter().zip(&want) {
                    assert!((g - w).abs() < 1e-6, "{g} vs {w}");
                }
            }
        }
    }

    /// A contextual bandit with one-chunk episodes: the episode fails unless the first right-hand
    /// latent residual is positive. Critics learn it from exploration data; the actor then moves
    /// its residual up, against the residual penalty.
    #[test]
    fn critics_learn_the_label_and_the_actor_climbs_them() {
        let (rl, space, dims) = small();
        let rl = RlConfig { actor_lr: 1e-3, critic_lr: 1e-3, ..rl };
        let mut td3 = Td3::new(space.clone(), dims, &rl, 5, &Device::flex());
        let noise = crate::rl::ExplorationNoise::from_config(&rl);
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let dim = 23; // right hand latent 0
        let (h, w, b) = (6, 32, 64);
        let make_batch = |rng: &mut ChaCha8Rng| {
            let mut batch = Batch { size: b, ..Batch::default() };
            for _ in 0..b {
                let token: Vec<f32> = (0..8).map(|_| rng.random_range(-1.0..1.0)).collect();
                let dz = space.residual(&noise.sample(&space, rng));
                let success = dz[dim] > 0.0;
                batch.token.extend(&token);
                batch.state.extend([0.0f32; 54]);
                batch.reference.extend(vec![0.0f32; h * w]);
                batch.residual.extend(&dz);
                batch.reward.push(if success { 0.0 } else { -1.0 });
                batch.done.push(1.0);
                batch.next_token.extend(&token);
                batch.next_state.extend([0.0f32; 54]);
                batch.next_reference.extend(vec![0.0f32; h * w]);
                batch.keep_reference.push(1.0);
            }
            batch
        };
        let mut first = None;
        let mut last = 0.0;
        for _ in 0..150 {
            let losses = td3.step(&make_batch(&mut rng), false).unwrap();
            assert!(losses.actor.is_none());
            first.get_or_insert(losses.critic);
            last = losses.critic;
        }
        assert!(last < 0.6 * first.unwrap(), "critic loss {first:?} -> {last}");
        let mut probe = vec![0.0f32; h * w];
        probe[dim] = 0.1;
        let (good, _) = td3.critic_values(&[0.0; 8], &[0.0; 54], &vec![0.0; h * w], &probe).unwrap();
        probe[dim] = -0.1;
        let (bad, _) = td3.critic_values(&[0.0; 8], &[0.0; 54], &vec![0.0; h * w], &probe).unwrap();
        assert!(good > bad + 0.2, "Q(+) {good} vs Q(-) {bad}");
        for _ in 0..150 {
            let losses = td3.step(&make_batch(&mut rng), true).unwrap();
            assert!(losses.actor.is_some_and(f64::is_finite));
        }
        let pre = td3.actor_output(&[0.0; 8], &[0.0; 54], &vec![0.0; h * w]).unwrap();
        let dz = space.residual(&space.bound_output(&pre));
        assert!(dz[dim] > 0.02, "actor residual on the rewarded dim: {}", dz[dim]);
        assert!(residual_norm_sq(&dz).is_finite());
    }

    /// The serving side's critic copy maps its output into the reachable returns as the learner does.
    #[test]
    fn the_critic_snapshot_gives_the_learner_s_value() {
        use crate::rl::snapshot::ActorSnapshot;
        let (rl, space, dims) = small();
        let (h, c, w) = (6, 4, 32);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut draw = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-1.0..1.0)).collect() };
        let (token, state, reference, residual) = (draw(8), draw(54), draw(h * w), draw(h * w));
        let td3 = Td3::new(space, dims, &rl, 4, &Device::flex());
        let (want, _) = td3.critic_values(&token, &state, &reference, &residual).unwrap();
        assert!((-1.0..=0.0).contains(&want), "Q {want} outside the reachable returns");
        let snapshot = ActorSnapshot::from_critic(&td3.critics().unwrap().q1, td3.value_range(), 1).unwrap();
        let got = snapshot.value(&token, &state, &reference[..c * w], &residual[..c * w]).unwrap().unwrap();
        assert!((f64::from(got) - want).abs() < 1e-5, "snapshot {got} vs learner {want}");
        // An actor's copy has no value.
        let actor = ActorSnapshot::from_actor(td3.actor().unwrap(), 1).unwrap();
        assert!(actor.value(&token, &state, &reference[..c * w], &residual[..c * w]).is_none());
    }

    #[test]
    fn wrong_batch_shapes_are_named() {
        let (rl, space, dims) = small();
        let mut td3 = Td3::new(space, dims, &rl, 5, &Device::flex());
        let err = td3.step(&Batch { size: 2, ..Batch::default() }, false).unwrap_err().to_string();
        assert!(err.contains("token has 0 values, expected 16"), "{err}");
    }
    /// A batch of random transitions, every third one terminal.
    fn random_batch(b: usize, dims: &LearnerDims, h: usize, w: usize, rng: &mut ChaCha8Rng) -> Batch {
        let mut random = |n: usize| (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect::<Vec<f32>>();
        let mut batch = Batch { size: b, ..Batch::default() };
        for i in 0..b {
            batch.token.extend(random(dims.token));
            batch.state.extend(random(dims.state));
            batch.reference.extend(random(h * w));
            batch.residual.extend(random(h * w));
            batch.reward.push(if i % 3 == 2 { -1.0 } else { 0.0 });
            batch.done.push(if i % 3 == 2 { 1.0 } else { 0.0 });
            batch.next_token.extend(random(dims.token));
            batch.next_state.extend(random(dims.state));
            batch.next_reference.extend(random(h * w));
            batch.keep_reference.push(1.0);
        }
        batch
    }

    #[test]
    fn the_tensor_critic_target_is_the_scalar_rule() {
        let (rl, space, dims) = small();
        let (h, w) = (space.horizon, space.width());
        let td3 = Td3::new(space, dims, &rl, 5, &Device::flex());
        let batch = random_batch(6, &dims, h, w, &mut ChaCha8Rng::seed_from_u64(5));
        let y = td3.critic_targets(&batch, false).unwrap().into_data().try_to_vec::<f32>().unwrap();
        // Fresh target critics are copies of the online ones; in warm-up the next residual is zero.
        let discount = rl.chunk_discount(td3.space.executed) as f32;
        for i in 0..batch.size {
            let row = |v: &[f32], n: usize| v[i * n..(i + 1) * n].to_vec();
            let (q1, q2) = td3
                .critic_values(
                    &row(&batch.next_token, dims.token),
                    &row(&batch.next_state, dims.state),
                    &row(&batch.next_reference, h * w),
                    &vec![0.0; h * w],
                )
                .unwrap();
            let expected =
                super::super::critic_target(batch.reward[i], batch.done[i] == 1.0, discount, q1 as f32, q2 as f32);
            assert!((y[i] - expected).abs() < 1e-6, "sample {i}: tensor {} against scalar {expected}", y[i]);
        }
        assert!(y.iter().any(|v| *v != 0.0) && y.iter().any(|v| *v == -1.0), "{y:?}");
    }

    #[test]
    fn the_target_copies_follow_the_scalar_polyak_rule() {
        let (rl, space, dims) = small();
        // A large tau, so the target's move is far above the comparison's tolerance.
        let rl = RlConfig { polyak: 0.5, ..rl };
        let (h, w) = (space.horizon, space.width());
        let mut td3 = Td3::new(space, dims, &rl, 6, &Device::flex());
        let values = |t: &TwinCritic| {
            let mut v = t.q1.trunk.fc1.weight.val().into_data().try_to_vec::<f32>().unwrap();
            v.extend(t.q2.head.bias.val().into_data().try_to_vec::<f32>().unwrap());
            v
        };
        let before = values(td3.target_critics.as_ref().unwrap());
        td3.step(&random_batch(8, &dims, h, w, &mut ChaCha8Rng::seed_from_u64(6)), false).unwrap();
        let online = values(td3.critics().unwrap());
        let target = values(td3.target_critics.as_ref().unwrap());
        let mut expected = before.clone();
        super::super::polyak(&mut expected, &online, rl.polyak as f32);
        assert_ne!(before, online, "the critic step moved nothing");
        assert!(target.iter().zip(&before).any(|(t, b)| (t - b).abs() > 1e-5), "the target did not follow");
        for (k, (t, e)) in target.iter().zip(&expected).enumerate() {
            assert!((t - e).abs() < 1e-6, "weight {k}: target {t} against scalar {e}");
        }
    }
}
