//! The session engine: builds a station from a rig, runs the control loop on its thread, and feeds
//! its ticks to observers. The GUI and headless mode both drive it.

pub mod calibration;
pub mod cameras;
pub mod collector;
pub mod control_loop;
pub mod devices_check;
pub mod episode_replay;
pub mod episodes;
pub(crate) mod export_bench;
#[cfg(feature = "fleet")]
pub mod fleet_bench;
pub mod headless;
pub mod jitter;
pub mod live;
pub(crate) mod marker_watch;
pub mod observer;
pub mod physics_bench;
pub mod rig;
#[cfg(feature = "codec")]
pub mod rl_stack;
pub mod rl_view;
pub mod scenario;
pub(crate) mod sim_robot;
pub(crate) mod soak;
pub mod station;
pub mod summary;
