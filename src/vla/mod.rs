//! The station's own latent-action policy (paper Step 2): a small VLA trained by conditional flow
//! matching in the codec's latent space from the station's recordings, served in-process or on
//! the openpi protocol.
//!
//! Map: [`observation`] (views, patches, prompt tokens, augmentation), [`data`] (demonstrations
//! from recordings), [`samples`] (targets, normalisation, minibatches), [`flow`] (the flow-matching
//! path, flow time and Euler integration), [`net`] (backbone and action expert), [`loss`] (eq.
//! sft-loss with the frozen decoder), [`params`] (parameters by name, global clip, EMA),
//! [`train`], [`card`] (files), [`policy`] (inference), [`source`] (the `PolicySource`),
//! [`served`] (the openpi server's policy), [`readout`] and [`readout_train`] (the RL token).

pub mod bench;
pub mod card;
pub mod data;
pub mod flow;
pub mod loss;
pub mod net;
pub mod observation;
pub mod offline;
pub mod params;
pub mod policy;
pub mod readout;
pub mod readout_train;
pub mod samples;
pub mod served;
pub mod source;
pub mod train;

pub use policy::TrainedPolicy;
pub use samples::ActionSpace;
pub use source::LearnedPolicySource;
pub use train::{SftProgress, SftRun, train_policy};
