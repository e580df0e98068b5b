//! Training-data views of recordings: the DAgger round manifest and the LeRobot export.

pub mod lerobot;
pub mod manifest;
