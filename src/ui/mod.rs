//! The operator console (feature `gui`): an egui view and input surface over the session engine
//! ([`crate::session::live`]). Panels only draw the live snapshot and turn keys and clicks into
//! operator actions; the engine decides what they do, so headless runs lack nothing.

pub(crate) mod alignment_view;
pub mod app;
pub mod assets;
pub(crate) mod camera_views;
pub(crate) mod devices_panel;
pub(crate) mod episode_panel;
pub(crate) mod frame_bench;
pub mod keys;
pub(crate) mod rl_panel;
pub(crate) mod skeleton;
pub(crate) mod textures;
pub mod timeline;
pub mod window;

pub use app::ConsoleApp;
pub use window::{display_available, run_console};
