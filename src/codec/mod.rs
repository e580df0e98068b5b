//! The hand-action codec (paper Step 1): a per-hand chunk Transformer VAE that maps H x 20 hand
//! commands (relative to the chunk-start state) to H x 9 latents and back, assembled with the arm
//! blocks into the 54 <-> 32 action codec the policy, DAgger export and residual RL share.
//!
//! Map: [`model`] (the nets), [`vae`] (one hand's encoder + decoder, architecture), [`loss`],
//! [`data`] (windows, split, standardization), [`episodes`] (episode files, recordings, sim data),
//! [`train`] (one hand; on the CPU through `backprop`, hand-written gradients), [`pca`] (the Frame PCA baseline), [`metrics`], [`weights`] (safetensors
//! layout), [`card`] (model card and hash), [`hand`] (one hand at inference), [`action_codec`]
//! (E, D and the policy's `LatentDecoder`), [`pipeline`] (train/eval/sweep workflows),
//! [`export`] (latent targets), [`encode_job`] (encoding a session in the background), [`plot`].

pub mod action_codec;
mod backprop;
pub mod card;
pub mod compare;
pub mod data;
pub mod encode_job;
pub mod episodes;
mod error;
pub mod export;
pub mod fast;
pub mod hand;
pub mod init;
pub mod loss;
pub mod metrics;
pub mod model;
pub mod pca;
pub mod pipeline;
pub(crate) mod plot;
pub mod train;
pub mod vae;
pub mod weights;
pub mod zoo;

pub use action_codec::ActionCodec;
pub use card::CodecCard;
pub use data::{Episode, HandWindows, Standardizer};
pub use episodes::{SimDataOptions, load_episode_folder, load_episodes_from_recordings, sim_episodes};
pub use error::CodecError;
pub use hand::HandCodec;
pub use pipeline::{EvalReport, TrainOptions, evaluate, latent_sweep, train_codec};
pub use train::{Progress, TrainRun, TrainedHand, train_hand};
pub use vae::{Architecture, HandVae};
