//! The simulated operator picking up the marker (physics rig): a reach over the marker, a descent,
//! a thumb-and-fingers pinch and a lift, planned the way a person watching the robot would move
//! their own wrist and hand. The plan is in the operator's tracking space: the clutch maps wrist
//! displacement one to one onto the robot's flange, so the operator moves their tracker by the
//! displacement they want to see at the flange. Each demonstration strays by a seeded aim, heading,
//! tempo and closing error scaled by the operator's skill, so some demonstrations fail.

use crate::config::GraspSkillConfig;
use crate::layout::HAND_DOF;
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

/// What the operator sees when starting the grasp.
pub(crate) struct GraspView {
    /// The marker's centre and axis in the robot world.
    pub marker_centre: Point3<f64>,
    pub marker_axis: Vector3<f64>,
    /// The robot's flange now (world) and the operator's own tracker and hand now.
    pub flange: Isometry3<f64>,
    pub tracker: (Vector3<f64>, UnitQuaternion<f64>),
    pub hand: [f64; HAND_DOF],
}

/// A planned reach, pinch and lift; after the last key the operator holds the marker up.
#[derive(Clone, Debug)]
pub(crate) struct GraspPlan {
    start_ns: u64,
    keys: Vec<Key>,
}

/// Seeded standard-normal draws for one demonstration.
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

impl GraspPlan {
    pub(crate) fn new(view: &GraspView, skill: &GraspSkillConfig, seed: u64, start_ns: u64) -> GraspPlan {
        let mut draw = Draws { seed, k: 0 };
        let scale = (1.5 - skill.skill).max(0.0);
        let aim = Vector3::new(draw.normal(), draw.normal(), 0.5 * draw.normal()) * skill.aim_error_m * scale;
        let heading_error = skill.heading_error_rad * scale * draw.normal();
        let closure_error = skill.closure_error * scale * draw.normal();
        let tempo = (1.0 + 0.15 * draw.normal()).clamp(0.7, 1.4);

        let rotation = pinch_rotation(&view.marker_axis, skill.pitch_rad, heading_error);
        let centre = view.marker_centre.coords + aim;
        let over = |h: f64| flange_over(&centre, &rotation, skill.grasp_point_in_flange_m, h);
        let approach = hand_shape(skill.thumb_closure, skill.approach_closure);
        let pinch = hand_shape(skill.thumb_closure + 0.1, skill.pinch_closure + closure_error);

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
        push(0.0, view.flange, view.hand);
        push(1.5, over(0.06), approach);
        push(2.5, over(0.0), approach);
        // A person waits for the robot's hand to settle before closing it.
        push(3.1, over(0.0), approach);
        push(3.9, over(0.0), pinch);
        push(5.4, over(0.15), pinch);
        GraspPlan { start_ns, keys }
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
        // Past the last key (a plan always has its five), the operator holds it.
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
