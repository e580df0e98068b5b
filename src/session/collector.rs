//! Keeps every frame and event of a run in memory: for replay comparisons, experiments and tests.

use super::observer::{TickObserver, TickReport};
use crate::control::{ControlEvent, Frame};
use std::sync::{Arc, Mutex};

/// What a [`FrameCollector`] gathered.
#[derive(Clone, Debug, Default)]
pub struct Collected {
    pub frames: Vec<Frame>,
    pub events: Vec<ControlEvent>,
}

/// An observer that keeps frames and events.
pub struct FrameCollector {
    shared: Arc<Mutex<Collected>>,
}

impl FrameCollector {
    pub fn new() -> (Self, Arc<Mutex<Collected>>) {
        let shared = Arc::new(Mutex::new(Collected::default()));
        (FrameCollector { shared: shared.clone() }, shared)
    }
}

impl TickObserver for FrameCollector {
    fn observe(&mut self, report: &TickReport) {
        let mut c = self.shared.lock().unwrap_or_else(|p| p.into_inner());
        c.events.extend(report.output.events.iter().cloned());
        if let Some(frame) = &report.output.frame {
            c.frames.push(frame.clone());
        }
    }
}
