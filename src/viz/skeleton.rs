//! 3D skeletons of a 54-D joint vector: each arm as a polyline from its base through its joints
//! to the flange (robot world frame), each hand as five finger polylines in the flange frame.

use crate::layout::{ARM_DOF, Block, FINGERS, HAND_DOF, JointVector, Side};
use crate::retarget::Retargeter;
use nalgebra::Isometry3;

/// One side's skeleton.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct SideSkeleton {
    /// Base, the 7 joints, flange: world frame (m).
    pub arm_points: Vec<[f32; 3]>,
    pub world_from_flange: Isometry3<f64>,
    /// Five fingers, five points each: flange (hand) frame (m).
    pub fingers: Vec<Vec<[f32; 3]>>,
}

fn point(p: &nalgebra::Vector3<f64>) -> [f32; 3] {
    [p.x as f32, p.y as f32, p.z as f32]
}

/// The skeleton of both sides at `q`, indexed by [`Side::index`].
pub(crate) fn skeletons(retarget: &Retargeter, q: &JointVector) -> [SideSkeleton; 2] {
    Side::BOTH.map(|side| {
        let arm_q: [f64; ARM_DOF] = crate::control::teleop::block_array(q, Block::arm(side));
        let hand_q: [f64; HAND_DOF] = crate::control::teleop::block_array(q, Block::hand(side));
        let world_from_base = retarget.world_from_base(side);
        let chain = retarget.ik(side).chain();
        let mut arm_points = vec![point(&world_from_base.translation.vector)];
        for frame in chain.joint_frames(&arm_q) {
            arm_points.push(point(&(world_from_base * frame).translation.vector));
        }
        let world_from_flange = world_from_base * chain.fk(&arm_q);
        arm_points.push(point(&world_from_flange.translation.vector));
        let hand = retarget.hand_model().for_side(side);
        let fingers: Vec<Vec<[f32; 3]>> =
            hand.finger_points(&hand_q).iter().map(|f| f.iter().map(|p| point(&p.coords)).collect()).collect();
        debug_assert_eq!(fingers.len(), FINGERS);
        SideSkeleton { arm_points, world_from_flange, fingers }
    })
}
