//! Beyond one station (feature `fleet`): a remote residual learner, a dataset host and presence,
//! over Zenoh. A station without a fleet file runs on its own, as it always can.
//!
//! Map: [`keys`] (the key expressions, by role and id), [`session`] (opening Zenoh from a fleet
//! file; a router in-process), [`identity`] (Ed25519 signing and the trusted keys), [`wire`] (the
//! one envelope: header, body, checksum, signature), [`messages`] (the headers), [`inbox`] (a
//! folder of atomically written messages: the learner's ledger and replay data), [`learner_host`]
//! (`dexloop learner serve`), [`remote_learner`] (a station's end of it, a `LearnerLink`, with its sender thread),
//! [`dataset_host`] (`dexloop dataset serve`, and a station's publisher), [`service`] (a host's background thread), [`presence`] (liveliness,
//! status answers and `dexloop fleet status`). The fleet's benches are `session::fleet_bench`. Design and sizing: docs/fleet.md.

pub mod dataset_host;
pub mod identity;
pub mod inbox;
pub mod keys;
pub mod learner_host;
pub mod messages;
pub mod presence;
pub(crate) mod remote_learner;
pub mod service;
pub mod session;
pub mod wire;
