//! Device traits and the samples they produce. Every device has a simulated implementation in
//! [`crate::sim`] beside its real driver; the rest of the app is generic over these traits.
//!
//! Devices are polled for their *latest* sample and never block: a real driver fills a
//! [`slot::LatestSlot`] from its own thread, a simulated one computes the sample for the given time.

pub mod slot;

use crate::layout::{HAND_DOF, JointVector, Side};
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// A value with the time it was captured by its device (not the time it was read).
#[derive(Clone, Debug, PartialEq)]
pub struct Stamped<T> {
    pub capture_ns: u64,
    pub value: T,
}

impl<T> Stamped<T> {
    pub fn new(capture_ns: u64, value: T) -> Self {
        Stamped { capture_ns, value }
    }

    /// Age of the sample at `now_ns` (zero if it is from the future).
    pub fn age_ns(&self, now_ns: u64) -> u64 {
        now_ns.saturating_sub(self.capture_ns)
    }
}

/// A 6-DoF wrist tracker pose in the tracking-space frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackerPose {
    pub position_m: Vector3<f64>,
    pub orientation: UnitQuaternion<f64>,
    /// False while the tracking system has lost the tracker (occlusion, out of base-station view).
    pub valid: bool,
}

impl TrackerPose {
    pub(crate) fn space_from_tracker(&self) -> Isometry3<f64> {
        Isometry3::from_parts(self.position_m.into(), self.orientation)
    }
}

/// Raw glove sensor readings for one hand: 20 angles (radians, in the glove's own scale) and a
/// per-sensor confidence in 0..1.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GloveSample {
    pub angles_rad: [f64; HAND_DOF],
    pub confidence: [f64; HAND_DOF],
    /// The glove's own capture time in microseconds, on its clock, when it sends one (frame version
    /// 2); kept next to the station's capture time, never used in its place.
    pub device_time_us: Option<u64>,
}

/// The robot's measured state.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotState {
    pub q: JointVector,
    /// The robot's own e-stop is engaged.
    pub estop: bool,
    /// A fault the robot reported, if any.
    pub fault: Option<String>,
}

/// An RGB8 image, row-major, shared cheaply between the recorder, the policy client and the UI.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub rgb: Arc<Vec<u8>>,
}

impl Image {
    pub fn black(width: u32, height: u32) -> Self {
        Image { width, height, rgb: Arc::new(vec![0; (width * height * 3) as usize]) }
    }
}

/// Health of one device as the operator sees it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "state", content = "reason")]
pub enum DeviceHealth {
    Ok,
    Stale(String),
    Error(String),
}

/// Wrist trackers for both arms.
pub trait WristTrackers: Send {
    fn latest(&mut self, side: Side, now_ns: u64) -> Option<Stamped<TrackerPose>>;
}

/// Data gloves for both hands.
pub trait Gloves: Send {
    fn latest(&mut self, side: Side, now_ns: u64) -> Option<Stamped<GloveSample>>;
}

/// The robot: two arms and two hands behind one 54-D command interface.
pub trait Robot: Send {
    fn state(&mut self, now_ns: u64) -> Option<Stamped<RobotState>>;
    /// Hand over one command; never blocks.
    fn send_command(&mut self, q: &JointVector, now_ns: u64);
}

/// One camera stream.
pub trait Camera: Send {
    fn name(&self) -> &str;
    fn latest(&mut self, now_ns: u64) -> Option<Stamped<Image>>;
}
