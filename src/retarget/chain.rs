//! A serial chain of `N` revolute joints with the fixed transforms between them, ready for fast
//! forward kinematics. Everything is fixed-size so FK and Jacobians never allocate.

use super::urdf::{JointKind, UrdfError, UrdfJoint};
use nalgebra::{Isometry3, SMatrix, Unit, UnitQuaternion, Vector3};
use std::path::Path;

/// One revolute joint: where its frame sits in the previous joint's (rotated) frame, and its axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct RevoluteStep {
    /// Joint frame at zero position in the previous joint's rotated frame, fixed joints folded in.
    pub prev_from_joint: Isometry3<f64>,
    pub axis: Unit<Vector3<f64>>,
}

impl RevoluteStep {
    fn rotation(&self, q_rad: f64) -> UnitQuaternion<f64> {
        UnitQuaternion::from_axis_angle(&self.axis, q_rad)
    }
}

/// `N` revolute joints in tree order from a root link to a tip link.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct SerialChain<const N: usize> {
    /// Fixed joints between the root link and the parent link of the first revolute joint.
    pub root_from_first_parent: Isometry3<f64>,
    pub steps: [RevoluteStep; N],
    /// Fixed joints after the last revolute joint, up to the tip link.
    pub last_from_tip: Isometry3<f64>,
    pub limits_rad: [(f64, f64); N],
}

impl<const N: usize> SerialChain<N> {
    /// Build from the joints of a root-to-tip chain (as [`super::urdf::UrdfModel::chain`] gives them).
    pub(crate) fn from_joints(joints: &[&UrdfJoint], file: &Path, what: &str) -> Result<Self, UrdfError> {
        let found = joints.iter().filter(|j| j.kind == JointKind::Revolute).count();
        if found != N {
            return Err(UrdfError::WrongJointCount {
                file: file.to_path_buf(),
                what: what.to_string(),
                expected: N,
                found,
            });
        }
        let mut root_from_first_parent = Isometry3::identity();
        let mut steps = [RevoluteStep { prev_from_joint: Isometry3::identity(), axis: Vector3::x_axis() }; N];
        let mut limits_rad = [(0.0, 0.0); N];
        // Fixed transforms seen since the last revolute joint, folded into the next one.
        let mut pending = Isometry3::identity();
        let mut k = 0;
        for joint in joints {
            match (joint.kind, joint.limits_rad) {
                (JointKind::Fixed, _) => {
                    if k == 0 {
                        root_from_first_parent *= joint.parent_from_joint();
                    } else {
                        pending *= joint.parent_from_joint();
                    }
                }
                (JointKind::Revolute, limits) => {
                    steps[k] = RevoluteStep { prev_from_joint: pending * joint.parent_from_joint(), axis: joint.axis };
                    // The parser guarantees revolute joints have limits; keep a zero range otherwise.
                    limits_rad[k] = limits.unwrap_or((0.0, 0.0));
                    pending = Isometry3::identity();
                    k += 1;
                }
            }
        }
        Ok(SerialChain { root_from_first_parent, steps, last_from_tip: pending, limits_rad })
    }

    /// `root_from_tip` at joint positions `q_rad`.
    pub(crate) fn fk(&self, q_rad: &[f64; N]) -> Isometry3<f64> {
        let mut t = self.root_from_first_parent;
        for (step, &q) in self.steps.iter().zip(q_rad) {
            t = t * step.prev_from_joint * step.rotation(q);
        }
        t * self.last_from_tip
    }

    /// `root_from_joint_i` for every joint, at zero rotation of joint `i` itself (so the frame's
    /// origin is the joint's position and its axis is the joint axis in that frame).
    pub(crate) fn joint_frames(&self, q_rad: &[f64; N]) -> [Isometry3<f64>; N] {
        let mut frames = [Isometry3::identity(); N];
        let mut t = self.root_from_first_parent;
        for ((frame, step), &q) in frames.iter_mut().zip(&self.steps).zip(q_rad) {
            t *= step.prev_from_joint;
            *frame = t;
            t *= step.rotation(q);
        }
        frames
    }

    /// `root_from_tip` and the geometric Jacobian of the tip in the root frame
    /// (rows 0-2 linear velocity, rows 3-5 angular velocity).
    pub(crate) fn fk_and_jacobian(&self, q_rad: &[f64; N]) -> (Isometry3<f64>, SMatrix<f64, 6, N>) {
        let mut origins = [Vector3::zeros(); N];
        let mut axes = [Vector3::zeros(); N];
        let mut t = self.root_from_first_parent;
        for (i, (step, &q)) in self.steps.iter().zip(q_rad).enumerate() {
            t *= step.prev_from_joint;
            origins[i] = t.translation.vector;
            axes[i] = t.rotation * step.axis.into_inner();
            t *= step.rotation(q);
        }
        let root_from_tip = t * self.last_from_tip;
        let tip = root_from_tip.translation.vector;
        let mut jacobian = SMatrix::<f64, 6, N>::zeros();
        for i in 0..N {
            let linear = axes[i].cross(&(tip - origins[i]));
            jacobian.fixed_view_mut::<3, 1>(0, i).copy_from(&linear);
            jacobian.fixed_view_mut::<3, 1>(3, i).copy_from(&axes[i]);
        }
        (root_from_tip, jacobian)
    }
}
