//! The deterministic 30 Hz control core and its parts: modes, the safety stage, hand blends and the
//! policy-source seam. Depends on no I/O module.

pub mod blend;
pub mod core;
pub mod events;
pub mod policy_source;
pub mod safety;

pub use self::core::{ControlCore, ControlInputs, ControlRequest, Frame, StepOutput};
pub use events::{AlarmSource, ControlEvent, EventKind, Mode};
pub use policy_source::{ChunkReply, ChunkRequest, PolicyChunk, PolicyFault, PolicySource};
