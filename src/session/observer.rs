//! What the control loop hands out after every tick, and the trait of those who receive it
//! (summary, collector, recorder, UI, Rerun, experiment judges). Observers only enqueue.

use crate::control::{ChunkReply, ControlCore, StepOutput};
use crate::devices::{GloveSample, Image, Stamped, TrackerPose};
use crate::layout::Side;

/// What observers see of one tick.
pub struct TickReport<'a> {
    pub now_ns: u64,
    /// The core after this tick (mode, alarms, rollback window), for observers that show state.
    pub core: &'a ControlCore,
    pub output: &'a StepOutput,
    /// Samples that are new since the previous tick.
    pub new_trackers: Vec<(Side, Stamped<TrackerPose>)>,
    pub new_gloves: Vec<(Side, Stamped<GloveSample>)>,
    pub new_images: Vec<(String, Stamped<Image>)>,
    /// The policy reply handed to the core this tick.
    pub policy_reply: Option<&'a ChunkReply>,
}

/// Receives every tick. Must return quickly: it runs on the control thread.
pub trait TickObserver: Send {
    fn observe(&mut self, report: &TickReport);
}
