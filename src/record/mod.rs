//! Recordings: one MCAP file per episode, written by a background thread, plus the session index,
//! the reader, `inspect` and `recover`. The wire format (topics, schemas, metadata) is documented
//! in devices/PROTOCOLS.md, section "Recordings (MCAP)".
//!
//! - [`recorder`]: the `recorder` thread and its byte-limited queue ([`Recorder`]).
//! - [`writer`]: one episode file: `.partial`, timed chunk flushes, atomic finish.
//! - [`encode`] / [`messages`] / [`schema`]: what is recorded, as JSON with JSON schemas.
//! - [`meta`]: episode metadata records. [`index`]: the session index and labels.
//! - [`reader`], [`inspect`] (with [`latency_summary`]), [`recover`]: reading back, reporting, salvaging.
//!
//! Depends on `control`, `devices`, `layout` and `clock` types only; never on the UI.

mod base64;
pub mod cameras;
pub mod encode;
pub mod error;
pub mod fixtures;
pub(crate) mod fsutil;
pub mod index;
pub mod inputs;
pub(crate) mod inspect;
pub(crate) mod jpeg;
pub(crate) mod latency_summary;
pub(crate) mod messages;
pub mod meta;
pub mod reader;
pub mod recorder;
pub mod recover;
pub mod repair;
mod scan;
pub(crate) mod schema;
pub mod writer;

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests;

pub use encode::{FRAMES_KEY, RecordMessage};
pub use error::RecordError;
pub use index::{EpisodeEntry, FileState, SessionIndex, label, reclassify};
#[cfg(test)]
use inspect::InspectReport;
pub(crate) use inspect::inspect;
#[cfg(test)]
use messages::LogLevel;
pub use meta::{EpisodeEnd, EpisodeKind, EpisodeMeta, Outcome, sha256_hex};
pub use reader::{RecordedFrame, read_frames};
pub use recorder::{Backpressure, Disposition, EpisodeSummary, Recorder, RecorderOptions, RecorderStats};
pub use recover::{RecoverReport, recover};
pub use repair::{RepairReport, recover_session, repair_index};
pub use writer::{Compression, EpisodeWriter, WriterOptions};
