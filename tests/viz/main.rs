//! Live Rerun logging (feature `viz`, off by default: `cargo test --release --features viz --test viz`).
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "../common/mod.rs"]
mod common;

mod rerun_logging;
