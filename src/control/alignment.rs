//! Operator/robot hand alignment before a DAgger takeover: how far the operator's retargeted hand is
//! from the robot's held hand, per joint, per finger and at most, and whether that is under threshold.

use crate::layout::{Block, FINGERS, HAND_DOF, JOINTS_PER_FINGER, JointVector, Side};
use serde::{Deserialize, Serialize};

/// Alignment of one hand.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HandAlignment {
    /// Operator minus robot, per joint (rad).
    pub joint_error_rad: [f64; HAND_DOF],
    /// Largest absolute joint error of each finger, thumb first (rad).
    pub finger_error_rad: [f64; FINGERS],
    pub max_error_rad: f64,
}

/// Alignment of both hands against the threshold.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Alignment {
    pub hands: [HandAlignment; 2],
    pub max_error_rad: f64,
    pub threshold_rad: f64,
    /// Whether the operator's live hand input is available at all.
    pub operator_live: bool,
    pub aligned: bool,
}

fn hand_alignment(operator: &JointVector, robot: &JointVector, side: Side) -> HandAlignment {
    let block = Block::hand(side);
    let (op, rb) = (operator.block(block), robot.block(block));
    let mut joint = [0.0; HAND_DOF];
    let mut finger = [0.0f64; FINGERS];
    for j in 0..HAND_DOF {
        joint[j] = op[j] - rb[j];
        let f = j / JOINTS_PER_FINGER;
        finger[f] = finger[f].max(joint[j].abs());
    }
    let max = finger.iter().copied().fold(0.0, f64::max);
    HandAlignment { joint_error_rad: joint, finger_error_rad: finger, max_error_rad: max }
}

/// Compare the operator's hand command with the robot's held hand command.
pub fn align(operator: &JointVector, robot: &JointVector, operator_live: bool, threshold_rad: f64) -> Alignment {
    let hands = [hand_alignment(operator, robot, Side::Left), hand_alignment(operator, robot, Side::Right)];
    let max = hands[0].max_error_rad.max(hands[1].max_error_rad);
    Alignment { hands, max_error_rad: max, threshold_rad, operator_live, aligned: operator_live && max < threshold_rad }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn per_finger_and_max() {
        let robot = JointVector::zeros();
        let mut op = JointVector::zeros();
        op[Block::HandRight.joint_range().start + 5] = -0.3; // index finger abduction
        let a = align(&op, &robot, true, 0.2);
        assert_eq!(a.hands[1].finger_error_rad[1], 0.3);
        assert_eq!(a.hands[1].finger_error_rad[0], 0.0);
        assert_eq!(a.max_error_rad, 0.3);
        assert!(!a.aligned);
        assert!(align(&robot, &robot, true, 0.2).aligned);
        assert!(!align(&robot, &robot, false, 0.2).aligned);
    }
}
