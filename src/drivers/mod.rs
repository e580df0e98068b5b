//! Real device drivers. Each runs on its own named thread, fills a [`crate::devices::slot::LatestSlot`]
//! and publishes a [`stats::DriverStats`]; the device-trait methods only read those and never block.
//! A device fault is a counter and a `last_error`, never a panic. Wire formats are in
//! `devices/PROTOCOLS.md`.

pub mod device_report;
pub(crate) mod frame_convert;
pub mod glove_frame;
pub mod glove_link;
pub mod glove_sink;
pub mod link_auth;
pub mod one_euro;
pub mod robot_bridge;
pub mod serial_glove;
pub mod sim_robot_endpoint;
pub mod stats;
pub mod thread;
pub mod udp_glove;
pub mod udp_trackers;
pub(crate) mod v4l2_camera;
pub(crate) mod v4l2_sys;
