//! Incremental (clutched) arm mapping: while engaged, the end effector follows how far the wrist
//! tracker has moved since engaging, not where it is. Releasing, repositioning the hand and
//! engaging again lets the operator work beyond their own reach without the robot jumping.

use nalgebra::{Isometry3, Translation3, UnitQuaternion};

/// Rotations smaller than this (rad) are rounding noise: treating them as none makes the target
/// at the anchor pose equal the anchored end-effector pose bit for bit.
const NEGLIGIBLE_ROTATION_RAD: f64 = 1e-12;

/// Poses captured when the clutch engaged.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Anchor {
    space_from_tracker: Isometry3<f64>,
    world_from_ee: Isometry3<f64>,
}

/// The clutch of one arm.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmClutch {
    /// Fixed rotation from the tracking space into the robot world frame.
    world_from_space: UnitQuaternion<f64>,
    anchor: Option<Anchor>,
}

impl ArmClutch {
    /// A released clutch; `world_from_space` turns tracker motion into robot-world motion.
    pub fn new(world_from_space: UnitQuaternion<f64>) -> ArmClutch {
        ArmClutch { world_from_space, anchor: None }
    }

    /// Anchor the mapping: the tracker at `space_from_tracker` now means the end effector at
    /// `world_from_ee`. Returns false (and stays released) if either pose is not finite.
    pub fn engage(&mut self, space_from_tracker: &Isometry3<f64>, world_from_ee: &Isometry3<f64>) -> bool {
        let ok = is_finite(space_from_tracker) && is_finite(world_from_ee);
        self.anchor = ok.then_some(Anchor { space_from_tracker: *space_from_tracker, world_from_ee: *world_from_ee });
        ok
    }

    /// Stop following the tracker.
    pub fn release(&mut self) {
        self.anchor = None;
    }

    /// Whether the clutch is engaged.
    pub(crate) fn is_engaged(&self) -> bool {
        self.anchor.is_some()
    }

    /// `world_from_ee_target` for the tracker at `space_from_tracker`: the anchored end-effector pose
    /// moved by the tracker's motion since engaging, expressed in the world frame. `None` while
    /// released or for a non-finite tracker pose.
    pub fn target(&self, space_from_tracker: &Isometry3<f64>) -> Option<Isometry3<f64>> {
        let anchor = self.anchor.as_ref()?;
        if !is_finite(space_from_tracker) {
            return None;
        }
        let r_ws = self.world_from_space;
        let moved_space_m = space_from_tracker.translation.vector - anchor.space_from_tracker.translation.vector;
        let position_m = anchor.world_from_ee.translation.vector + r_ws * moved_space_m;
        // R_ws R R0^-1 R_ws^-1 is the tracker's rotation since engaging with its axis turned into the
        // world frame; building it from the rotated axis keeps "no rotation" exactly the identity.
        let turned_space = space_from_tracker.rotation * anchor.space_from_tracker.rotation.inverse();
        let turned_world =
            UnitQuaternion::from_scaled_axis_eps(r_ws * turned_space.scaled_axis(), NEGLIGIBLE_ROTATION_RAD);
        Some(Isometry3::from_parts(Translation3::from(position_m), turned_world * anchor.world_from_ee.rotation))
    }
}

fn is_finite(pose: &Isometry3<f64>) -> bool {
    pose.translation.vector.iter().chain(pose.rotation.coords.iter()).all(|v| v.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use proptest::prelude::*;

    fn pose(xyz: [f64; 3], axis_angle: [f64; 3]) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(xyz[0], xyz[1], xyz[2]),
            UnitQuaternion::from_scaled_axis(Vector3::from(axis_angle)),
        )
    }

    fn close(a: &Isometry3<f64>, b: &Isometry3<f64>) -> bool {
        (a.translation.vector - b.translation.vector).norm() < 1e-12 && a.rotation.angle_to(&b.rotation) < 1e-9
    }

    #[test]
    fn released_clutch_gives_no_target() {
        let mut clutch = ArmClutch::new(UnitQuaternion::identity());
        let tracker = pose([0.1, 0.2, 0.3], [0.0, 0.0, 0.5]);
        assert_eq!(clutch.target(&tracker), None);
        assert!(clutch.engage(&tracker, &pose([0.5, 0.0, 0.2], [0.0, 1.0, 0.0])));
        assert!(clutch.is_engaged() && clutch.target(&tracker).is_some());
        clutch.release();
        assert!(!clutch.is_engaged() && clutch.target(&tracker).is_none());
    }

    #[test]
    fn non_finite_poses_do_not_engage_or_move() {
        let mut clutch = ArmClutch::new(UnitQuaternion::identity());
        let good = pose([0.0; 3], [0.0; 3]);
        let nan = pose([f64::NAN, 0.0, 0.0], [0.0; 3]);
        assert!(!clutch.engage(&nan, &good));
        assert!(!clutch.is_engaged());
        assert!(clutch.engage(&good, &good));
        assert_eq!(clutch.target(&nan), None);
    }

    #[test]
    fn translation_is_rotated_into_the_world() {
        // Tracking space is the world turned 90 degrees about z: space +x is world +y.
        let r_ws = UnitQuaternion::from_scaled_axis(Vector3::z() * std::f64::consts::FRAC_PI_2);
        let mut clutch = ArmClutch::new(r_ws);
        let tracker0 = pose([1.0, 2.0, 0.5], [0.3, 0.0, 0.0]);
        let ee0 = pose([0.4, -0.2, 0.1], [0.0, 0.0, 1.0]);
        clutch.engage(&tracker0, &ee0);
        let moved = Isometry3::from_parts(Translation3::new(1.1, 2.0, 0.5), tracker0.rotation);
        let target = clutch.target(&moved).unwrap();
        assert!((target.translation.vector - Vector3::new(0.4, -0.1, 0.1)).norm() < 1e-12);
        assert!(target.rotation.angle_to(&ee0.rotation) < 1e-12, "no rotation, no turn");
    }

    #[test]
    fn rotation_delta_is_applied_about_the_world_axis() {
        let r_ws = UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2));
        let mut clutch = ArmClutch::new(r_ws);
        let tracker0 = pose([0.0; 3], [0.2, -0.4, 0.1]);
        let ee0 = pose([0.3, 0.0, 0.0], [0.0, 0.5, 0.0]);
        clutch.engage(&tracker0, &ee0);
        // Turn the tracker 0.3 rad about space +x, which is world +y.
        let delta = UnitQuaternion::from_scaled_axis(Vector3::x() * 0.3);
        let tracker = Isometry3::from_parts(tracker0.translation, delta * tracker0.rotation);
        let target = clutch.target(&tracker).unwrap();
        let expected = UnitQuaternion::from_scaled_axis(Vector3::y() * 0.3) * ee0.rotation;
        assert!(target.rotation.angle_to(&expected) < 1e-12);
        assert!((target.translation.vector - ee0.translation.vector).norm() == 0.0);
    }

    #[test]
    fn re_engaging_continues_from_the_new_anchor() {
        let mut clutch = ArmClutch::new(UnitQuaternion::identity());
        clutch.engage(&pose([0.0; 3], [0.0; 3]), &pose([0.5, 0.0, 0.0], [0.0; 3]));
        let ee_after = clutch.target(&pose([0.1, 0.0, 0.0], [0.0; 3])).unwrap();
        clutch.release();
        // The operator brings their hand back, then engages again: the arm must not move.
        clutch.engage(&pose([0.0; 3], [0.0; 3]), &ee_after);
        assert!(close(&clutch.target(&pose([0.0; 3], [0.0; 3])).unwrap(), &ee_after));
        let further = clutch.target(&pose([0.1, 0.0, 0.0], [0.0; 3])).unwrap();
        assert!((further.translation.vector - Vector3::new(0.7, 0.0, 0.0)).norm() < 1e-12);
    }

    fn any_pose() -> impl Strategy<Value = Isometry3<f64>> {
        (prop::array::uniform3(-2.0..2.0f64), prop::array::uniform3(-3.0..3.0f64)).prop_map(|(p, r)| pose(p, r))
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]
        #[test]
        fn target_at_anchor_equals_anchored_ee_exactly(
            tracker in any_pose(),
            ee in any_pose(),
            r_ws in prop::array::uniform3(-3.0..3.0f64),
        ) {
            let mut clutch = ArmClutch::new(UnitQuaternion::from_scaled_axis(Vector3::from(r_ws)));
            clutch.engage(&tracker, &ee);
            prop_assert_eq!(clutch.target(&tracker), Some(ee));
        }

        #[test]
        fn target_composes_tracker_motion(
            tracker0 in any_pose(),
            tracker1 in any_pose(),
            ee in any_pose(),
            r_ws in prop::array::uniform3(-3.0..3.0f64),
        ) {
            let r_ws = UnitQuaternion::from_scaled_axis(Vector3::from(r_ws));
            let mut clutch = ArmClutch::new(r_ws);
            clutch.engage(&tracker0, &ee);
            let target = clutch.target(&tracker1).unwrap();
            let p = ee.translation.vector + r_ws * (tracker1.translation.vector - tracker0.translation.vector);
            let r = r_ws * tracker1.rotation * tracker0.rotation.inverse() * r_ws.inverse() * ee.rotation;
            prop_assert!(close(&target, &Isometry3::from_parts(Translation3::from(p), r)));
        }
    }
}
