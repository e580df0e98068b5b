//! What the takeover experiment's operator watches, and how its episodes are judged, on each rig.
//!
//! - Kinematic rig: the hold task of `sim::hold_task`; the marker is placed in the closed hand and a
//!   grip rule decides when it slips.
//! - Physics rig: the operator first picks the marker up by teleoperation; once it has been off the
//!   table in the right hand for a second, the policy takes over the held command and its grip
//!   drifts open, and MuJoCo decides whether the marker slips. The operator notices what a person
//!   at the robot sees: the robot's fingers opening, or the marker sliding in them. Success is
//!   judged from the marker alone: off the table, in the right hand, at the end.

use crate::clock::ns_to_secs;
use crate::control::Frame;
use crate::control::teleop::block_array;
use crate::layout::{Block, HAND_DOF, JOINTS_PER_FINGER};
use crate::physics::marker_task::{GRASP_LIFT_M, HELD_LIFT_M, MarkerObservation};
use crate::sim::hold_task::{HOLD_SIDE, HoldTask, marker_grip_fingers, marker_grip_posture};
use crate::sim::robot::SharedRobot;
use nalgebra::Point3;

/// How long the marker must be held 10 cm up before the policy takes it over (s): long enough for
/// it to settle in the pinch after the lift, which pivots it by centimetres.
const PICKED_FOR_S: f64 = 1.5;
/// How long after the policy takes over the operator takes in how the robot holds the marker (s):
/// fingers and marker settle by a tenth of a radian and a centimetre once the command is still.
const SETTLE_S: f64 = 1.0;
/// How far the marker's centre may move in the hand before the operator sees it slip (m).
const SLIDE_SEEN_M: f64 = 0.015;

pub(crate) enum TakeoverTask {
    Kinematic(HoldTask),
    Physics(PhysicsHold),
}

/// The physics rig's hold: the marker's observations and the grip the policy took over.
pub(crate) struct PhysicsHold {
    robot: SharedRobot,
    rest: Option<MarkerObservation>,
    last: Option<MarkerObservation>,
    held_since_ns: Option<u64>,
    /// When the policy took over and the robot's hand command then.
    taken: Option<(u64, [f64; HAND_DOF])>,
    /// What the operator sees once the robot has settled under the policy: its measured hand and
    /// where the marker sits in the palm's frame.
    settled: Option<([f64; HAND_DOF], Point3<f64>)>,
    /// The largest slide of the marker in the hand since then (m).
    slide_m: f64,
}

impl PhysicsHold {
    pub(crate) fn new(robot: SharedRobot) -> Self {
        PhysicsHold { robot, rest: None, last: None, held_since_ns: None, taken: None, settled: None, slide_m: 0.0 }
    }

    /// The marker off the table, touched by the holding hand.
    fn held(&self, o: &MarkerObservation) -> bool {
        let Some(rest) = &self.rest else { return false };
        !o.contacts.support
            && o.contacts.hand[HOLD_SIDE.index()]
            && o.pose.position_m.z - rest.pose.position_m.z >= HELD_LIFT_M
    }

    /// The marker's centre in the holding palm's frame, now.
    fn in_palm(&self) -> Option<Point3<f64>> {
        self.robot
            .with(|r| {
                let world = r.physics()?;
                let palm = world.body_pose(&format!("{}_palm_link", HOLD_SIDE.name()))?;
                let marker = world.marker_pose().position_m;
                Some(palm.rotation.inverse() * (marker - palm.position_m))
            })
            .map(Point3::from)
    }
}

impl TakeoverTask {
    /// Take the frame of one tick (and, on physics, the marker as it is now).
    pub(crate) fn observe(&mut self, frame: &Frame, now_ns: u64) {
        match self {
            TakeoverTask::Kinematic(task) => {
                if let Some(m) = &frame.measured {
                    task.step(&m.value, now_ns);
                }
            }
            TakeoverTask::Physics(hold) => {
                let Some(o) = hold.robot.with(|r| r.physics().map(|w| w.marker_observation())) else { return };
                hold.rest.get_or_insert(o);
                let up = hold.rest.is_some_and(|r| o.pose.position_m.z - r.pose.position_m.z >= GRASP_LIFT_M);
                hold.held_since_ns = match hold.held(&o) && up {
                    true => Some(hold.held_since_ns.unwrap_or(now_ns)),
                    false => None,
                };
                let settling = hold.taken.is_some_and(|(t, _)| ns_to_secs(now_ns - t) >= SETTLE_S);
                if let (true, None, Some(m), Some(at)) = (settling, hold.settled, &frame.measured, hold.in_palm()) {
                    hold.settled = Some((block_array(&m.value, Block::hand(HOLD_SIDE)), at));
                }
                if let (Some((_, at)), Some(now)) = (hold.settled, hold.in_palm()) {
                    hold.slide_m = hold.slide_m.max((now - at).norm());
                }
                hold.last = Some(o);
            }
        }
    }

    /// The marker is in the hand, ready for the policy to hold it.
    pub(crate) fn picked_up(&self, now_ns: u64) -> bool {
        match self {
            TakeoverTask::Kinematic(_) => true,
            TakeoverTask::Physics(hold) => {
                hold.held_since_ns.is_some_and(|since| ns_to_secs(now_ns - since) >= PICKED_FOR_S)
            }
        }
    }

    /// The policy takes over the robot as `frame` left it.
    pub(crate) fn policy_starts(&mut self, frame: &Frame, now_ns: u64) {
        if let TakeoverTask::Physics(hold) = self {
            hold.taken = Some((now_ns, block_array(&frame.executed, Block::hand(HOLD_SIDE))));
        }
    }

    /// How far the grip has visibly gone (rad, or the slide in cm on physics, whichever is more):
    /// what makes the operator react.
    pub(crate) fn seen_error(&self, frame: &Frame) -> f64 {
        let Some(m) = &frame.measured else { return 0.0 };
        match self {
            TakeoverTask::Kinematic(task) if task.acquired => task.grip.error_rad(&m.value),
            TakeoverTask::Kinematic(_) => 0.0,
            TakeoverTask::Physics(hold) => {
                let Some((grip, _)) = &hold.settled else { return 0.0 };
                let hand = m.value.block(Block::hand(HOLD_SIDE));
                let opened = gripping_joints().map(|j| (hand[j] - grip[j]).abs()).fold(0.0, f64::max);
                // A slide the operator can see counts as much as fingers opening past notice.
                opened.max(if hold.slide_m >= SLIDE_SEEN_M { f64::INFINITY } else { 0.0 })
            }
        }
    }

    /// The robot's grip on the marker (its hand command): what the correction restores.
    pub(crate) fn grip(&self) -> [f64; HAND_DOF] {
        match self {
            TakeoverTask::Physics(PhysicsHold { taken: Some((_, command)), .. }) => *command,
            _ => marker_grip_posture(),
        }
    }

    /// The marker is still held: the grip rule, or on physics the marker itself.
    pub(crate) fn success(&self) -> bool {
        match self {
            TakeoverTask::Kinematic(task) => task.holding(),
            TakeoverTask::Physics(hold) => hold.taken.is_some() && hold.last.as_ref().is_some_and(|o| hold.held(o)),
        }
    }

    /// The policy got the marker in the hand (always, on the kinematic rig).
    pub(crate) fn was_picked(&self) -> bool {
        match self {
            TakeoverTask::Kinematic(_) => true,
            TakeoverTask::Physics(hold) => hold.taken.is_some(),
        }
    }
}

/// The joints of the fingers that carry the marker, within one hand.
pub(crate) fn gripping_joints() -> impl Iterator<Item = usize> {
    marker_grip_fingers().into_iter().flat_map(|f| f * JOINTS_PER_FINGER..(f + 1) * JOINTS_PER_FINGER)
}
