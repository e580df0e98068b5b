//! The learning side's integration tests in one binary (feature `codec`): the hand-action codec's
//! files, model and training, and residual RL (the release learning run is the ignored test,
//! `cargo test --release --test learning -- --ignored`).
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "../common/mod.rs"]
mod common;

mod codec_compare;
mod codec_files;
mod codec_model;
mod codec_repro;
mod codec_training;
mod fleet;
mod gpu_backend;
mod policy_sft;
mod rl_experiment;
mod rl_noise_conformance;
