//! Live visualisation in Rerun (feature `viz`): both arms and hands as 3D skeletons (robot and
//! operator), the wrist trackers, the cameras, the executed / operator / policy commands per
//! block, the blend alpha, events and alarms as text, and RL progress. Entity paths and timelines
//! are listed in devices/PROTOCOLS.md, section "Rerun entity paths".
//!
//! - [`session`]: [`LiveViz`], the entry point (refuses to start without the feature).
//! - [`target`]: `--rerun spawn|connect=<url>|save=<file.rrd>` (parsed in every build).
//! - [`logger`]: the `rerun` thread and its bounded channel; drops are counted.
//! - [`observer`]: the control loop's [`crate::session::observer::TickObserver`].
//! - [`recording`]: a recorded episode through the same logger.

pub mod session;
pub mod target;

#[cfg(feature = "viz")]
pub mod logger;
#[cfg(feature = "viz")]
pub mod message;
#[cfg(feature = "viz")]
pub mod observer;
#[cfg(feature = "viz")]
pub mod recording;
#[cfg(feature = "viz")]
mod skeleton;

pub use session::LiveViz;
pub use target::RerunTarget;

#[cfg(feature = "viz")]
pub use logger::{VizLogger, VizSender, VizStats};
