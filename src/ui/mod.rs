//! The operator console (feature `gui`): an egui view and input surface over the session engine
//! ([`crate::session::live`]). Panels only draw the live snapshot and turn keys and clicks into
//! operator actions; the engine decides what they do, so headless runs lack nothing.

pub mod alignment_view;
pub mod app;
pub mod assets;
pub mod camera_views;
pub mod devices_panel;
pub mod episode_panel;
pub mod frame_bench;
pub mod keys;
pub mod rl_panel;
pub mod skeleton;
pub mod textures;
pub mod timeline;
pub mod window;

pub use app::ConsoleApp;
pub use window::{display_available, run_console};
