//! The paper's marker tasks, judged from the marker alone: its pose and which hands touch it, as a
//! person watching the table would judge them. Nothing here reads a joint coordinate of the robot,
//! the command, or the policy.
//!
//! - Grasp: the marker is lifted 10 cm above where it lay and held there, off the table, for 2 s.
//! - Transfer: one hand lifts it (3 cm, off the table, only that hand touching it, 0.5 s), then the
//!   other hand holds it alone, lifted, for 1 s.
//! - Rotate: one hand lifts it and turns its axis about the world's vertical by the target angle,
//!   within the tolerance, and holds it there for 1 s.

use crate::clock::secs_to_ns;
use crate::layout::Side;
use nalgebra::{Point3, UnitQuaternion};
use serde::{Deserialize, Serialize};

/// Height above its resting height the marker must be held for Grasp (m) and for the other tasks.
pub const GRASP_LIFT_M: f64 = 0.10;
pub const HELD_LIFT_M: f64 = 0.03;
/// Default tolerance of Rotate (rad): 15 degrees.
pub const ROTATE_TOLERANCE_RAD: f64 = 0.2618;

/// Pose of a rigid body in the world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyPose {
    pub position_m: Point3<f64>,
    pub rotation: UnitQuaternion<f64>,
}

/// Which hands touch the marker now.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MarkerContacts {
    /// Indexed by [`Side::index`].
    pub hand: [bool; 2],
    /// The marker rests on the table (or the floor).
    pub support: bool,
}

/// Which marker task a scenario is judged on.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum MarkerTask {
    Grasp,
    Transfer {
        from: Side,
    },
    /// Turn the marker's axis about world +z by `angle_rad` (counter-clockwise seen from above).
    Rotate {
        hand: Side,
        angle_rad: f64,
        #[serde(default = "default_tolerance")]
        tolerance_rad: f64,
    },
}

fn default_tolerance() -> f64 {
    ROTATE_TOLERANCE_RAD
}

/// What the judge sees at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MarkerObservation {
    pub t_ns: u64,
    pub pose: BodyPose,
    /// The marker's axis (unit, towards the cap).
    pub axis: nalgebra::Vector3<f64>,
    pub contacts: MarkerContacts,
}

/// The verdict and the evidence it rests on.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct MarkerOutcome {
    pub task: String,
    pub success: bool,
    /// When the task was met (s after the first observation).
    pub success_t_s: Option<f64>,
    /// Highest lift above the resting height (m).
    pub max_lift_m: f64,
    /// Longest time the marker was held off the table (s).
    pub longest_hold_s: f64,
    /// Where the marker ended (m, world frame).
    pub final_position_m: [f64; 3],
    /// The marker fell to the floor.
    pub dropped_to_floor: bool,
    /// How far its axis had turned about world +z at the end (rad, from where it lay).
    pub final_turn_rad: f64,
}

/// Watches one episode's marker and decides the task.
pub struct MarkerJudge {
    task: MarkerTask,
    rest: Option<MarkerObservation>,
    /// Since when the current condition has held (ns), per phase.
    holding_since_ns: Option<u64>,
    lifted_since_ns: Option<u64>,
    /// Transfer: the first hand had it alone, lifted, long enough.
    first_phase_done: bool,
    outcome: MarkerOutcome,
}

impl MarkerJudge {
    pub fn new(task: MarkerTask) -> Self {
        MarkerJudge {
            task,
            rest: None,
            holding_since_ns: None,
            lifted_since_ns: None,
            first_phase_done: false,
            outcome: MarkerOutcome { task: task_name(&task).to_string(), ..Default::default() },
        }
    }

    /// Take one observation; the first one is the marker at rest.
    pub fn observe(&mut self, o: &MarkerObservation) {
        let rest = *self.rest.get_or_insert(*o);
        let lift = o.pose.position_m.z - rest.pose.position_m.z;
        let out = &mut self.outcome;
        out.max_lift_m = out.max_lift_m.max(lift);
        out.final_position_m = [o.pose.position_m.x, o.pose.position_m.y, o.pose.position_m.z];
        out.final_turn_rad = yaw_between(&rest.axis, &o.axis);
        out.dropped_to_floor |= lift < -0.1;
        let off_table = !o.contacts.support && lift > 0.01;
        match off_table {
            true => {
                let since = *self.lifted_since_ns.get_or_insert(o.t_ns);
                out.longest_hold_s = out.longest_hold_s.max(crate::clock::ns_to_secs(o.t_ns - since));
            }
            false => self.lifted_since_ns = None,
        }
        if out.success {
            return;
        }
        let touching = |side: Side| o.contacts.hand[side.index()];
        let (condition, needed_s) = match self.task {
            MarkerTask::Grasp => (off_table && lift >= GRASP_LIFT_M && o.contacts.hand.iter().any(|h| *h), 2.0),
            MarkerTask::Transfer { from } => {
                let to = other(from);
                if !self.first_phase_done {
                    let alone = off_table && lift >= HELD_LIFT_M && touching(from) && !touching(to);
                    if self.hold(alone, o.t_ns, 0.5) {
                        self.first_phase_done = true;
                        self.holding_since_ns = None;
                    }
                    return;
                }
                (off_table && lift >= HELD_LIFT_M && touching(to) && !touching(from), 1.0)
            }
            MarkerTask::Rotate { hand, angle_rad, tolerance_rad } => {
                let turned = yaw_between(&rest.axis, &o.axis);
                let on_target = (wrap_angle(turned - angle_rad)).abs() <= tolerance_rad;
                (off_table && lift >= HELD_LIFT_M && touching(hand) && !touching(other(hand)) && on_target, 1.0)
            }
        };
        if self.hold(condition, o.t_ns, needed_s) {
            let out = &mut self.outcome;
            out.success = true;
            out.success_t_s = Some(crate::clock::ns_to_secs(o.t_ns - rest.t_ns));
        }
    }

    /// Track a condition that must hold for `needed_s` without a break; true once it has.
    fn hold(&mut self, condition: bool, t_ns: u64, needed_s: f64) -> bool {
        if !condition {
            self.holding_since_ns = None;
            return false;
        }
        let since = *self.holding_since_ns.get_or_insert(t_ns);
        t_ns - since >= secs_to_ns(needed_s)
    }

    pub fn outcome(&self) -> &MarkerOutcome {
        &self.outcome
    }
}

fn task_name(task: &MarkerTask) -> &'static str {
    match task {
        MarkerTask::Grasp => "grasp",
        MarkerTask::Transfer { .. } => "transfer",
        MarkerTask::Rotate { .. } => "rotate",
    }
}

fn other(side: Side) -> Side {
    match side {
        Side::Left => Side::Right,
        Side::Right => Side::Left,
    }
}

/// Angle (rad) that turns `from` onto `to` about world +z, both projected on the horizontal plane.
/// A marker has two ends, so the axis keeps its direction (cap first): the angle is in (-pi, pi].
/// How far `to` is turned from `from` about world +z (rad, in (-pi, pi]).
pub fn yaw_between(from: &nalgebra::Vector3<f64>, to: &nalgebra::Vector3<f64>) -> f64 {
    wrap_angle(to.y.atan2(to.x) - from.y.atan2(from.x))
}

/// `a` wrapped into (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let mut a = a % std::f64::consts::TAU;
    if a > std::f64::consts::PI {
        a -= std::f64::consts::TAU;
    } else if a <= -std::f64::consts::PI {
        a += std::f64::consts::TAU;
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn obs(t_s: f64, z: f64, axis: Vector3<f64>, hand: [bool; 2], support: bool) -> MarkerObservation {
        MarkerObservation {
            t_ns: secs_to_ns(t_s),
            pose: BodyPose { position_m: Point3::new(0.45, -0.25, z), rotation: UnitQuaternion::identity() },
            axis,
            contacts: MarkerContacts { hand, support },
        }
    }

    fn run(task: MarkerTask, samples: impl Iterator<Item = MarkerObservation>) -> MarkerOutcome {
        let mut judge = MarkerJudge::new(task);
        for o in samples {
            judge.observe(&o);
        }
        judge.outcome().clone()
    }

    const REST_Z: f64 = -0.21;

    #[test]
    fn grasp_needs_ten_centimetres_off_the_table_for_two_seconds() {
        let y = Vector3::y();
        let lifted = |t: f64, h: f64| obs(t, REST_Z + h, y, [false, true], false);
        let mut samples = vec![obs(0.0, REST_Z, y, [false, false], true)];
        samples.extend((1..=100).map(|k| lifted(k as f64 * 0.03, 0.12)));
        let ok = run(MarkerTask::Grasp, samples.clone().into_iter());
        assert!(ok.success, "{ok:?}");
        assert!((ok.success_t_s.unwrap() - 2.03).abs() < 0.05);
        // 9 cm is not 10 cm; 1.9 s is not 2 s; held by nobody is a marker in flight.
        let low = samples.iter().map(|o| if o.t_ns > 0 { lifted(ns(o), 0.09) } else { *o });
        assert!(!run(MarkerTask::Grasp, low).success);
        let short = samples.iter().take(64).copied();
        assert!(!run(MarkerTask::Grasp, short).success);
        let flying = samples.iter().map(|o| MarkerObservation { contacts: MarkerContacts::default(), ..*o });
        assert!(!run(MarkerTask::Grasp, flying).success);
        // A marker that never leaves the table fails.
        let still = (0..200).map(|k| obs(k as f64 * 0.03, REST_Z, y, [false, true], true));
        let out = run(MarkerTask::Grasp, still);
        assert!(!out.success && out.max_lift_m.abs() < 1e-9);
    }

    fn ns(o: &MarkerObservation) -> f64 {
        crate::clock::ns_to_secs(o.t_ns)
    }

    #[test]
    fn transfer_needs_the_first_hand_alone_then_the_second_hand_alone() {
        let y = Vector3::y();
        let h = REST_Z + 0.05;
        let mut samples = vec![obs(0.0, REST_Z, y, [false, false], true)];
        samples.extend((1..=30).map(|k| obs(k as f64 * 0.03, h, y, [false, true], false)));
        samples.extend((31..=40).map(|k| obs(k as f64 * 0.03, h, y, [true, true], false)));
        samples.extend((41..=80).map(|k| obs(k as f64 * 0.03, h, y, [true, false], false)));
        let from_right = MarkerTask::Transfer { from: Side::Right };
        assert!(run(from_right, samples.clone().into_iter()).success);
        // The wrong way round, or a second hand that never lets the first go, fails.
        assert!(!run(MarkerTask::Transfer { from: Side::Left }, samples.clone().into_iter()).success);
        let shared = samples.iter().map(|o| {
            let mut o = *o;
            if o.contacts.hand[0] {
                o.contacts.hand[1] = true;
            }
            o
        });
        assert!(!run(from_right, shared).success);
    }

    #[test]
    fn rotate_is_judged_on_the_axis_turned_about_the_vertical() {
        let task = MarkerTask::Rotate { hand: Side::Right, angle_rad: 0.8, tolerance_rad: ROTATE_TOLERANCE_RAD };
        let turned = |a: f64| Vector3::new(-a.sin(), a.cos(), 0.0);
        let episode = |a: f64| {
            let mut s = vec![obs(0.0, REST_Z, turned(0.0), [false, false], true)];
            s.extend((1..=60).map(|k| obs(k as f64 * 0.03, REST_Z + 0.05, turned(a), [false, true], false)));
            s
        };
        assert!(run(task, episode(0.8).into_iter()).success);
        assert!(run(task, episode(0.8 + 0.25).into_iter()).success);
        assert!(!run(task, episode(0.8 + 0.3).into_iter()).success);
        assert!(!run(task, episode(-0.8).into_iter()).success);
        assert!((yaw_between(&turned(0.0), &turned(3.0)) - 3.0).abs() < 1e-9);
        assert!((yaw_between(&turned(0.0), &turned(-3.0)) + 3.0).abs() < 1e-9);
    }
}
