//! The simulated operator handling the marker (physics rig): picking it up from the table (a reach
//! over it, a descent, a thumb-and-fingers pinch and a lift), carrying it to the handover point,
//! taking it from the other hand, turning it about the vertical, and letting go. Each motion is planned the way a person watching
//! the robot would move their own wrist and hand. The plan is in the operator's tracking space: the
//! clutch maps wrist displacement one to one onto the robot's flange, so the operator moves their
//! tracker by the displacement they want to see at the flange. Each motion strays by a seeded aim,
//! heading, tempo and closing error scaled by the operator's skill, so some demonstrations fail.
//! After a pick's lift the operator looks: a marker still on the table is tried again from where it
//! now lies, up to `[operator.grasp] attempts` times, as a person teleoperating would; after a turn
//! they look again and turn what is left (up to twice more).

use crate::config::GraspSkillConfig;
use crate::layout::{HAND_DOF, Side};
use crate::physics::marker_task::{wrap_angle, yaw_between};
use crate::physics::pinch::{flange_over, hand_shape, pinch_rotation};
use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};

/// One keyframe: the tracker pose and the hand posture the operator passes through.
#[derive(Clone, Copy, Debug)]
struct Key {
    t_s: f64,
    position: Vector3<f64>,
    rotation: UnitQuaternion<f64>,
    hand: [f64; HAND_DOF],
}

/// What the operator sees when starting a motion.
pub(crate) struct GraspView {
    /// The hand that moves.
    pub side: Side,
    /// The marker's centre and axis in the robot world.
    pub marker_centre: Point3<f64>,
    pub marker_axis: Vector3<f64>,
    /// The axis the operator saw when the marker lay on the table.
    pub marker_axis_at_rest: Vector3<f64>,
    /// The robot's flange now (world) and the operator's own tracker and hand now.
    pub flange: Isometry3<f64>,
    pub tracker: (Vector3<f64>, UnitQuaternion<f64>),
    pub hand: [f64; HAND_DOF],
}

/// What the operator does with the marker: the scenario actions `operator_grasp`,
/// `operator_carry`, `operator_receive`, `operator_turn` and `operator_release`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MarkerMotion {
    /// Pick it up from the table and lift it 15 cm.
    Pick,
    /// Carry the held marker to the handover point (`[operator.grasp] handover_point_m`).
    Carry,
    /// Take the marker held by the other hand, pinching the end nearer this hand.
    Receive,
    /// Turn the held marker about the vertical through its centre, with the wrist and arm, until
    /// its axis is `angle_rad` (counter-clockwise seen from above) from where it lay: the operator
    /// sees how far the pick already turned it and turns the rest.
    Turn { angle_rad: f64 },
    /// Open the hand and withdraw it upwards.
    Release,
}

impl MarkerMotion {
    /// A number of its own for each motion, to seed its errors apart.
    pub(crate) fn stream(&self) -> u64 {
        match self {
            MarkerMotion::Pick => 0,
            MarkerMotion::Carry => 1,
            MarkerMotion::Receive => 2,
            MarkerMotion::Release => 3,
            MarkerMotion::Turn { .. } => 4,
        }
    }
}

/// What the operator makes of the marker after a lift.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum GraspLook {
    /// It came up with the hand: keep holding.
    Holding,
    /// Not there yet (a marker still on the table, a turn short of its target): do the motion
    /// again from what the operator sees now; the try's number.
    TryAgain(MarkerMotion, u32),
    /// Out of tries: stay as they are.
    GiveUp,
}

/// A planned motion; after the last key the operator holds still.
#[derive(Clone, Debug)]
pub(crate) struct GraspPlan {
    start_ns: u64,
    keys: Vec<Key>,
    motion: MarkerMotion,
    /// 1 for the first try.
    attempt: u32,
    /// The marker's height when the operator planned this try (m, robot world), and its axis
    /// where it lay.
    marker_z_m: f64,
    axis_at_rest: Vector3<f64>,
    looked: bool,
}

/// Seeded standard-normal draws for one motion.
struct Draws {
    seed: u64,
    k: u64,
}

impl Draws {
    fn normal(&mut self) -> f64 {
        self.k += 1;
        super::noise::normal(self.seed, STREAM_GRASP, self.k)
    }
}

const STREAM_GRASP: u64 = 61;

/// How long after the lift the operator looks whether the marker came up (s).
const LOOK_AFTER_LIFT_S: f64 = 0.5;

/// A marker this far above where it lay has come up with the hand (m).
const CAME_UP_M: f64 = 0.05;

/// A turn this close to its target is done (rad).
const TURN_DONE_RAD: f64 = 0.1;

/// How many times a person turns again after the first turn.
pub(crate) const TURN_CORRECTIONS: u32 = 2;

/// How far from the marker's centre the receiving hand pinches it, along its axis (m; found on
/// seeds 101-150 of the Transfer scenario: 2.5 to 4.5 cm all do about as well, 5.5 cm worse).
const RECEIVE_ALONG_AXIS_M: f64 = 0.035;

impl GraspPlan {
    pub(crate) fn new(
        motion: MarkerMotion,
        view: &GraspView,
        skill: &GraspSkillConfig,
        seed: u64,
        attempt: u32,
        start_ns: u64,
    ) -> GraspPlan {
        let mut draw = Draws { seed: seed ^ u64::from(attempt).wrapping_mul(0xA24B_AED4_963E_E407), k: 0 };
        let scale = (1.5 - skill.skill).max(0.0);
        let aim = Vector3::new(draw.normal(), draw.normal(), 0.5 * draw.normal()) * skill.aim_error_m * scale;
        let heading_error = skill.heading_error_rad * scale * draw.normal();
        let closure_error = skill.closure_error * scale * draw.normal();
        let tempo = (1.0 + 0.15 * draw.normal()).clamp(0.7, 1.4);

        // The left hand is the right one mirrored across its flange's x-z plane.
        let mut grasp_point = skill.grasp_point_in_flange_m;
        if view.side == Side::Left {
            grasp_point[1] = -grasp_point[1];
        }
        let rotation = pinch_rotation(&view.marker_axis, skill.pitch_rad, heading_error);
        let toward_side = match view.side {
            Side::Left => 1.0,
            Side::Right => -1.0,
        };
        let along = match motion {
            MarkerMotion::Receive => {
                view.marker_axis * (RECEIVE_ALONG_AXIS_M * toward_side * view.marker_axis.y.signum())
            }
            _ => Vector3::zeros(),
        };
        let centre = view.marker_centre.coords + along + aim;
        let over = |h: f64| flange_over(&centre, &rotation, grasp_point, h);
        let approach = hand_shape(skill.thumb_closure, skill.approach_closure, skill.outer_closure);
        // In the air the receiving hand closes a little less: further closing squeezes the
        // marker out of both hands.
        let pinch_closure = match motion {
            MarkerMotion::Receive => skill.receive_closure,
            _ => skill.pinch_closure,
        };
        let pinch = hand_shape(skill.thumb_pinch_closure, pinch_closure + closure_error, skill.outer_closure);

        // The tracker moves by the displacement wanted at the flange (see the module comment).
        let (tracker_p, tracker_r) = view.tracker;
        let to_tracker = |flange: &Isometry3<f64>| {
            let position = tracker_p + (flange.translation.vector - view.flange.translation.vector);
            let rotation = flange.rotation * view.flange.rotation.inverse() * tracker_r;
            (position, rotation)
        };
        let mut keys = Vec::new();
        let mut push = |t_s: f64, flange: Isometry3<f64>, hand: [f64; HAND_DOF]| {
            let (position, rotation) = to_tracker(&flange);
            keys.push(Key { t_s: t_s * tempo, position, rotation, hand });
        };
        let shifted =
            |d: Vector3<f64>| Isometry3::from_parts((view.flange.translation.vector + d).into(), view.flange.rotation);
        push(0.0, view.flange, view.hand);
        match motion {
            MarkerMotion::Pick | MarkerMotion::Receive => {
                push(1.5, over(0.06), approach);
                push(2.5, over(0.0), approach);
                // A person waits for the robot's hand to settle before closing it.
                push(3.1, over(0.0), approach);
                push(3.9, over(0.0), pinch);
                if motion == MarkerMotion::Pick {
                    push(5.4, over(0.15), pinch);
                }
            }
            MarkerMotion::Carry => {
                let to = Vector3::from(skill.handover_point_m) + aim - view.marker_centre.coords;
                push(1.5, shifted(to), view.hand);
            }
            MarkerMotion::Turn { angle_rad } => {
                let done = yaw_between(&view.marker_axis_at_rest, &view.marker_axis);
                let remaining = wrap_angle(angle_rad - done);
                let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), remaining + heading_error);
                let c = view.marker_centre.coords;
                let position = c + turn * (view.flange.translation.vector - c);
                push(2.5, Isometry3::from_parts(position.into(), turn * view.flange.rotation), view.hand);
            }
            MarkerMotion::Release => {
                push(0.8, view.flange, approach);
                push(1.8, shifted(Vector3::z() * 0.08), approach);
            }
        }
        // Picks and turns are looked at and done again.
        let looked = !matches!(motion, MarkerMotion::Pick | MarkerMotion::Turn { .. });
        let (marker_z_m, axis_at_rest) = (view.marker_centre.z, view.marker_axis_at_rest);
        GraspPlan { start_ns, keys, motion, attempt, marker_z_m, axis_at_rest, looked }
    }

    /// The motion and the try this plan is (1 = the first).
    pub(crate) fn motion(&self) -> (MarkerMotion, u32) {
        (self.motion, self.attempt)
    }

    /// Whether the operator is due to look at the marker at `t_ns`: the lift or turn is over and
    /// they have not looked yet.
    pub(crate) fn look_due(&self, t_ns: u64) -> bool {
        let lifted_at_s = self.keys.last().map_or(0.0, |k| k.t_s);
        !self.looked && crate::clock::ns_to_secs(t_ns.saturating_sub(self.start_ns)) >= lifted_at_s + LOOK_AFTER_LIFT_S
    }

    /// The operator looked at the marker, now at height `marker_z_m` with axis `axis`: whether
    /// the motion did what it was for (it came up with the hand; it is turned as far as wanted).
    pub(crate) fn looked_at(&mut self, marker_z_m: f64, axis: &Vector3<f64>) -> bool {
        self.looked = true;
        match self.motion {
            MarkerMotion::Turn { angle_rad } => {
                wrap_angle(angle_rad - yaw_between(&self.axis_at_rest, axis)).abs() <= TURN_DONE_RAD
            }
            _ => marker_z_m - self.marker_z_m >= CAME_UP_M,
        }
    }

    /// The keyframes around `t_ns` and how far between them (smoothed), or the last key held.
    fn at(&self, t_ns: u64) -> (Key, Key, f64) {
        let t = crate::clock::ns_to_secs(t_ns.saturating_sub(self.start_ns));
        for pair in self.keys.windows(2) {
            if t < pair[1].t_s {
                let span = (pair[1].t_s - pair[0].t_s).max(1e-6);
                let x = ((t - pair[0].t_s) / span).clamp(0.0, 1.0);
                return (pair[0], pair[1], x * x * (3.0 - 2.0 * x));
            }
        }
        // Past the last key (a plan always has at least two), the operator holds it.
        let last = self.keys[self.keys.len() - 1];
        (last, last, 1.0)
    }

    /// The operator's wrist in tracking space at `t_ns`.
    pub(crate) fn wrist(&self, t_ns: u64) -> (Vector3<f64>, UnitQuaternion<f64>) {
        let (a, b, s) = self.at(t_ns);
        (a.position + s * (b.position - a.position), a.rotation.slerp(&b.rotation, s))
    }

    /// The operator's hand posture at `t_ns`.
    pub(crate) fn hand(&self, t_ns: u64) -> [f64; HAND_DOF] {
        let (a, b, s) = self.at(t_ns);
        let mut q = [0.0; HAND_DOF];
        for j in 0..HAND_DOF {
            q[j] = a.hand[j] + s * (b.hand[j] - a.hand[j]);
        }
        q
    }
}
