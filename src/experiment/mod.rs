//! Headless experiments that show a mechanism of the method matters, run through the real control
//! core, loop and simulated rig on the virtual clock.

pub mod chunking;
pub(crate) mod curve_plot;
#[cfg(feature = "codec")]
pub mod imitation;
#[cfg(feature = "codec")]
pub mod residual_rl;
pub mod takeover;
pub(crate) mod takeover_task;
#[cfg(feature = "codec")]
pub mod task_reach;
