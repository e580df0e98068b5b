//! The simulated rig: a seeded operator, a lagging robot, rendered cameras and a scripted policy.
//! Simulation is a first-class mode of the same graph: these types implement the device traits.

pub mod camera;
pub(crate) mod carry_task;
pub(crate) mod delayed_policy;
pub(crate) mod grip;
pub mod hold_task;
pub(crate) mod marker_grasp;
pub mod noise;
pub mod operator;
pub mod robot;
pub(crate) mod scripted_policy;
pub mod synergy_task;

use std::sync::{Arc, Mutex};

/// A simulated device shared between the views the rig needs of it (trackers and gloves of one
/// operator) and the scenario that injects its faults.
pub struct Shared<T>(Arc<Mutex<T>>);

impl<T> Clone for Shared<T> {
    fn clone(&self) -> Self {
        Shared(Arc::clone(&self.0))
    }
}

impl<T> Shared<T> {
    pub fn new(device: T) -> Self {
        Shared(Arc::new(Mutex::new(device)))
    }

    /// Run `f` on the device; a poisoned lock still gives the device (its state stays usable).
    pub fn with<R>(&self, f: impl FnOnce(&mut T) -> R) -> R {
        f(&mut self.0.lock().unwrap_or_else(|p| p.into_inner()))
    }
}
