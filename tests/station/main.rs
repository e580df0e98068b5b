//! The station's integration tests in one binary (linking the tree once, not once per file):
//! control and safety, devices and drivers, recording and recovery, headless scenarios, DAgger,
//! the policy client and server, and the LeRobot export. Each module is one former test file and
//! keeps its tests' names (`cargo test --release --test station recording_session::`).
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "../common/mod.rs"]
mod common;

mod chunk_execution;
mod config_files;
mod control_safety;
mod dagger_properties;
mod dagger_scenarios;
mod determinism;
mod devices_check;
mod fleet_dataset;
mod kill_recover;
mod lerobot_export;
mod live_estop;
mod mcap_conformance;
mod openpi_conformance;
mod physics_rig;
mod policy_competence;
mod policy_faults;
mod recording_session;
mod remote_policy_faults;
mod robot_bridge;
mod scenario_faults;
mod serial_glove_pty;
mod takeover_experiment;
mod tracker_bridge;
mod udp_devices;
mod wuji_glove_bridge;
mod wuji_hand_endpoint;
