//! The deterministic 30 Hz control core and its parts: modes, teleop input, chunked policy execution,
//! the DAgger rollback buffer, alignment and takeover blend, alarms, and the safety stage.
//! Depends on no I/O module.

pub mod alarms;
pub mod alignment;
pub mod blend;
pub mod chunks;
pub mod core;
pub mod events;
pub mod latency;
pub mod policy_source;
pub mod request;
pub mod rollback;
pub mod safety;
pub mod teleop;

pub use self::core::{ControlCore, ControlInputs, Frame, StepOutput};
pub use alignment::Alignment;
pub use chunks::PolicyLatency;
pub use events::{AlarmSource, ControlEvent, EventKind, Mode};
pub use latency::TickLatency;
pub use policy_source::{
    BUILTIN_POLICY_VERSION, ChunkReply, ChunkRequest, PolicyChunk, PolicyFault, PolicySource, RtcPrefix, SharedPolicy,
    SourceCommand,
};
pub use request::ControlRequest;
