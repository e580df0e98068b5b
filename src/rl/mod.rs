//! Latent residual RL (paper Step 4): a chunk-level TD3 learner whose bounded residual lives in the
//! hand codec's latent space, trained from terminal success/failure labels while a frozen
//! reference policy keeps acting.
//!
//! Map: [`residual`] (eqs. actor, accumulate, task-residual-mask, the b^z clamp and the actor-loss
//! penalties, for the latent and the raw joint-space variant), [`td3`] (critic target, Polyak,
//! rewards), [`noise`] (white arm and Brownian hand exploration), [`replay`] (the persisted,
//! recency-weighted buffer). With feature `codec` (burn): [`nets`] (actor and twin critics),
//! [`adam`] (their optimizer, one pass per parameter), [`td3`]'s step (one TD3 update), [`snapshot`]
//! (the actor copied out for serving), [`learner`] (the background thread), [`busy_learner`] (one
//! kept training on synthetic episodes, for load benches), [`serving`] (one call per chunk), [`policy_source`] (serving as the control
//! core's `PolicySource` over the reference policy and the codec), [`matching`] (the raw baseline's
//! hand noise and bound matched to the latent variant's joint-space scale).

pub mod noise;
pub mod replay;
pub mod residual;
pub mod td3;

#[cfg(feature = "codec")]
pub mod adam;
#[cfg(feature = "codec")]
pub(crate) mod busy_learner;
#[cfg(feature = "codec")]
pub(crate) mod host_values;
#[cfg(feature = "codec")]
pub mod learner;
#[cfg(feature = "codec")]
pub(crate) mod learner_link;
#[cfg(feature = "codec")]
pub(crate) mod matching;
#[cfg(feature = "codec")]
pub mod nets;
#[cfg(feature = "codec")]
pub mod policy_source;
#[cfg(feature = "codec")]
pub mod serving;
#[cfg(feature = "codec")]
pub mod snapshot;

pub use noise::{ExplorationNoise, powerlaw_noise, spectrum_slope};
pub use replay::{Episode, LoadReport, ReplayBuffer, ReplayError, Sample, Step, StepDims};
pub use residual::{DimRole, ResidualSpace, compose_latent, residual_norm_sq, smoothness};
