//! Live Rerun logging (feature `viz`, on by default).
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "../common/mod.rs"]
mod common;

mod rerun_logging;
