//! dexloop: the operator station for post-training a VLA policy on a bimanual dexterous robot.
//! See ARCHITECTURE.md for the map of modules and what each may import.

pub mod cli;
pub mod clock;
#[cfg(feature = "codec")]
pub mod codec;
#[cfg(feature = "codec")]
pub mod compute;
pub mod config;
pub mod control;
pub mod dataset;
pub mod devices;
pub mod drivers;
pub mod experiment;
#[cfg(feature = "fleet")]
pub mod fleet;
pub mod latent;
pub mod layout;
#[cfg(test)]
mod parser_fuzz;
pub mod physics;
pub mod policy;
pub(crate) mod realtime;
pub mod record;
pub mod retarget;
pub mod rl;
pub mod session;
pub mod sim;
pub(crate) mod thread_panic;
#[cfg(feature = "gui")]
pub mod ui;
pub mod viz;
#[cfg(feature = "codec")]
pub mod vla;
