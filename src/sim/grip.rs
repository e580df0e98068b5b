//! A physics-lite model of holding an object in a dexterous hand, shared by the simulated tasks.
//!
//! An object stays in the hand while the gripping fingers stay near a grip posture and move slowly.
//! It slips out when the grip opens too far, or when the gripping fingers move fast (a jerk shakes it
//! loose, as a command jump does on a real hand). These are the physical reasons a blend that jumps,
//! or exploration that moves fingers independently, loses objects.

use crate::layout::{Block, HAND_DOF, JOINTS_PER_FINGER, JointVector, Side};
use serde::Serialize;

/// Grip thresholds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct GripLimits {
    /// Largest distance of a gripping joint from the grip posture before the object slips (rad).
    pub max_error_rad: f64,
    /// Largest speed of a gripping joint while holding (rad/s).
    pub max_speed_rad_per_s: f64,
}

impl Default for GripLimits {
    fn default() -> Self {
        GripLimits { max_error_rad: 0.35, max_speed_rad_per_s: 3.0 }
    }
}

/// Why an object left the hand.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SlipCause {
    GripOpened,
    FingersTooFast,
}

/// The grip of one hand on one object.
#[derive(Clone, Debug, PartialEq)]
pub struct Grip {
    pub side: Side,
    /// The posture that holds the object.
    pub posture: [f64; HAND_DOF],
    /// Which fingers (0 = thumb) carry the object.
    pub fingers: Vec<usize>,
    pub limits: GripLimits,
    pub held: bool,
    pub slip: Option<(u64, SlipCause)>,
    last: Option<(u64, [f64; HAND_DOF])>,
}

impl Grip {
    pub fn new(side: Side, posture: [f64; HAND_DOF], fingers: Vec<usize>, limits: GripLimits) -> Self {
        Grip { side, posture, fingers, limits, held: true, slip: None, last: None }
    }

    fn gripping_joints(&self) -> impl Iterator<Item = usize> + '_ {
        self.fingers.iter().flat_map(|f| f * JOINTS_PER_FINGER..(f + 1) * JOINTS_PER_FINGER)
    }

    /// Largest distance of a gripping joint from the grip posture.
    pub(crate) fn error_rad(&self, q: &JointVector) -> f64 {
        let hand = q.block(Block::hand(self.side));
        self.gripping_joints().map(|j| (hand[j] - self.posture[j]).abs()).fold(0.0, f64::max)
    }

    /// Advance with the robot's true joint positions at `t_ns`.
    pub fn step(&mut self, q: &JointVector, t_ns: u64) {
        let mut hand = [0.0; HAND_DOF];
        hand.copy_from_slice(q.block(Block::hand(self.side)));
        if self.held {
            if self.error_rad(q) > self.limits.max_error_rad {
                self.drop_object(t_ns, SlipCause::GripOpened);
            } else if let Some((t0, prev)) = self.last
                && t_ns > t0
            {
                let dt = (t_ns - t0) as f64 * 1e-9;
                let speed = self.gripping_joints().map(|j| (hand[j] - prev[j]).abs() / dt).fold(0.0, f64::max);
                if speed > self.limits.max_speed_rad_per_s {
                    self.drop_object(t_ns, SlipCause::FingersTooFast);
                }
            }
        }
        self.last = Some((t_ns, hand));
    }

    fn drop_object(&mut self, t_ns: u64, cause: SlipCause) {
        self.held = false;
        self.slip = Some((t_ns, cause));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hand_q(v: f64) -> JointVector {
        let mut q = JointVector::zeros();
        for i in Block::HandRight.joint_range() {
            q[i] = v;
        }
        q
    }

    #[test]
    fn opening_or_jerking_drops_the_object() {
        let mut g = Grip::new(Side::Right, [0.5; HAND_DOF], vec![0, 1, 2], GripLimits::default());
        g.step(&hand_q(0.5), 0);
        g.step(&hand_q(0.52), 33_000_000);
        assert!(g.held);
        g.step(&hand_q(0.70), 66_000_000);
        assert_eq!(g.slip.map(|s| s.1), Some(SlipCause::FingersTooFast));
        let mut g = Grip::new(Side::Right, [0.5; HAND_DOF], vec![0, 1, 2], GripLimits::default());
        for k in 0..40 {
            g.step(&hand_q(0.5 + 0.01 * k as f64), k * 33_000_000);
        }
        assert_eq!(g.slip.map(|s| s.1), Some(SlipCause::GripOpened));
    }
}
