//! Retargeting: glove angles to hand joints, tracker poses to arm joints.
//!
//! [`Retargeter`] is what the control core calls every tick. Underneath: [`urdf`] reads the rig's
//! kinematic descriptions, [`kinematics`] turns them into an arm chain and a hand model, [`ik`]
//! solves arm joints for an end-effector pose, [`clutch`] maps tracker motion to end-effector
//! targets, and [`glove`] maps glove sensors to hand joints.

mod chain;
pub mod clutch;
pub mod glove;
pub(crate) mod ik;
pub mod kinematics;
pub(crate) mod urdf;

pub use clutch::ArmClutch;
pub use glove::{CalibrationError, CalibrationPose, GloveCalibration, HandMap, fit_hand_map, pose_targets};
pub(crate) use ik::{DlsIk, IkSolution};
pub use kinematics::{ArmChain, HandModel, Matrix6x7};
pub(crate) use urdf::UrdfError;

use crate::config::RigConfig;
use crate::devices::{GloveSample, TrackerPose};
use crate::layout::{ARM_DOF, Block, HAND_DOF, JointLimits, JointVector, Side};
use nalgebra::{Isometry3, UnitQuaternion};
use std::path::{Path, PathBuf};

/// A problem building the retargeter from a rig, naming the file or rig field at fault.
#[derive(Debug, thiserror::Error)]
pub enum RetargetError {
    /// The arm URDF could not be read or does not describe a 7-DoF arm.
    #[error("arm kinematics {file}: {source}")]
    ArmUrdf {
        file: PathBuf,
        #[source]
        source: UrdfError,
    },
    /// The hand URDF could not be read or does not describe a 20-DoF hand.
    #[error("hand kinematics {file}: {source}")]
    HandUrdf {
        file: PathBuf,
        #[source]
        source: UrdfError,
    },
    /// The glove calibration could not be read or is invalid.
    #[error("glove calibration {file}: {source}")]
    Calibration {
        file: PathBuf,
        #[source]
        source: CalibrationError,
    },
    /// A rig value does not fit the kinematics (e.g. a rest posture outside the joint limits).
    #[error("rig `{rig}`: field `{field}`: {reason}")]
    Rig { rig: String, field: String, reason: String },
}

/// One arm: its solver, where it is mounted, and its clutch.
#[derive(Clone, Debug)]
struct ArmRetarget {
    ik: DlsIk,
    world_from_base: Isometry3<f64>,
    clutch: ArmClutch,
}

/// Glove samples to hand commands, tracker poses to arm commands, for both sides.
#[derive(Clone, Debug)]
pub struct Retargeter {
    /// Indexed by [`Side::index`].
    arms: [ArmRetarget; 2],
    hand: HandModel,
    hand_limits: [(f64, f64); HAND_DOF],
    calibration: GloveCalibration,
}

impl Retargeter {
    /// Load the arm URDF, hand URDF and glove calibration named by `rig` (paths relative to
    /// `rig_dir`) and build one IK solver per arm. Tracking space and robot world share axes.
    pub fn from_rig(rig: &RigConfig, rig_dir: &Path) -> Result<Retargeter, RetargetError> {
        let k = &rig.kinematics;
        let arm_file = rig_dir.join(&k.arm_urdf);
        let chain = ArmChain::from_urdf_file(&arm_file)
            .map_err(|source| RetargetError::ArmUrdf { file: arm_file.clone(), source })?;
        let hand_file = rig_dir.join(&k.hand_urdf);
        let hand = HandModel::from_urdf_file(&hand_file)
            .map_err(|source| RetargetError::HandUrdf { file: hand_file.clone(), source })?;
        let calibration_file = rig_dir.join(&rig.calibration.gloves);
        let calibration = GloveCalibration::load(&calibration_file)
            .map_err(|source| RetargetError::Calibration { file: calibration_file.clone(), source })?;

        let rig_error = |field: &str, reason: String| RetargetError::Rig {
            rig: rig.name.clone(),
            field: field.to_string(),
            reason,
        };
        let world_from_space = UnitQuaternion::identity();
        let arm = |side: Side| -> Result<ArmRetarget, RetargetError> {
            let (rest, mount, rest_field, mount_field) = match side {
                Side::Left => {
                    (&k.rest_posture_left, &k.arm_base_left, "kinematics.rest_posture_left", "kinematics.arm_base_left")
                }
                Side::Right => (
                    &k.rest_posture_right,
                    &k.arm_base_right,
                    "kinematics.rest_posture_right",
                    "kinematics.arm_base_right",
                ),
            };
            let rest: [f64; ARM_DOF] = rest
                .as_slice()
                .try_into()
                .map_err(|_| rig_error(rest_field, format!("needs {ARM_DOF} values, found {}", rest.len())))?;
            for (j, (&q, &(lo, hi))) in rest.iter().zip(&chain.limits()).enumerate() {
                if !(lo..=hi).contains(&q) {
                    let name = chain.joint_names().get(j).map_or("?", String::as_str);
                    return Err(rig_error(rest_field, format!("{name} = {q} is outside its limits [{lo}, {hi}]")));
                }
            }
            let finite = mount.xyz_m.iter().chain(&mount.rpy_rad).all(|v| v.is_finite());
            if !finite {
                return Err(rig_error(mount_field, "must be finite".to_string()));
            }
            Ok(ArmRetarget {
                ik: DlsIk::new(chain.clone(), k.ik.clone(), rest),
                world_from_base: mount.isometry(),
                clutch: ArmClutch::new(world_from_space),
            })
        };
        let arms = [arm(Side::Left)?, arm(Side::Right)?];
        let hand_limits = hand.limits();
        Ok(Retargeter { arms, hand, hand_limits, calibration })
    }

    fn arm(&self, side: Side) -> &ArmRetarget {
        &self.arms[side.index()]
    }

    /// Limits of the full 54-D joint vector: arms from the arm URDF, hands from the hand URDF.
    pub fn joint_limits(&self) -> JointLimits {
        let mut lower = JointVector::zeros();
        let mut upper = JointVector::zeros();
        for side in Side::BOTH {
            let arm_limits = self.arm(side).ik.chain().limits();
            let blocks = [(Block::arm(side), &arm_limits[..]), (Block::hand(side), &self.hand_limits[..])];
            for (block, limits) in blocks {
                for (i, &(lo, hi)) in block.joint_range().zip(limits) {
                    lower[i] = lo;
                    upper[i] = hi;
                }
            }
        }
        JointLimits { lower, upper }
    }

    /// Hand joint command (rad) for a glove sample of the `side` hand, within the hand limits.
    pub fn hand_command(&self, side: Side, sample: &GloveSample) -> [f64; HAND_DOF] {
        self.calibration.hand(side).apply(sample, &self.hand_limits)
    }

    /// Engage the `side` clutch: the tracker's current pose now means the end effector where it is
    /// at `arm_q`. An invalid tracker or a non-finite `arm_q` leaves the clutch released instead
    /// (check [`Retargeter::is_engaged`]).
    pub(crate) fn engage_arm(&mut self, side: Side, tracker: &TrackerPose, arm_q: &[f64; ARM_DOF]) {
        let world_from_ee = self.world_from_ee(side, arm_q);
        let arm = &mut self.arms[side.index()];
        let engaged = tracker.valid
            && arm_q.iter().all(|v| v.is_finite())
            && arm.clutch.engage(&tracker.space_from_tracker(), &world_from_ee);
        if !engaged {
            arm.clutch.release();
        }
    }

    /// Release the `side` clutch; the arm holds until it is engaged again.
    pub(crate) fn release_arm(&mut self, side: Side) {
        self.arms[side.index()].clutch.release();
    }

    /// Whether the `side` clutch is engaged.
    pub(crate) fn is_engaged(&self, side: Side) -> bool {
        self.arm(side).clutch.is_engaged()
    }

    /// Arm joint command for the tracker pose, IK warm-started from `seed_q` (normally the last
    /// command). `None` while released or while the tracker is invalid: the caller holds the arm.
    pub(crate) fn arm_command(
        &self,
        side: Side,
        tracker: &TrackerPose,
        seed_q: &[f64; ARM_DOF],
    ) -> Option<[f64; ARM_DOF]> {
        self.arm_solution(side, tracker, seed_q).map(|s| s.q)
    }

    /// Like [`Retargeter::arm_command`], with the IK residuals for diagnostics.
    pub(crate) fn arm_solution(
        &self,
        side: Side,
        tracker: &TrackerPose,
        seed_q: &[f64; ARM_DOF],
    ) -> Option<IkSolution> {
        if !tracker.valid {
            return None;
        }
        let arm = self.arm(side);
        let world_from_target = arm.clutch.target(&tracker.space_from_tracker())?;
        let base_from_target = arm.world_from_base.inverse() * world_from_target;
        Some(arm.ik.solve(&base_from_target, seed_q))
    }

    /// Pose of the `side` flange in the robot world frame at joint positions `arm_q`.
    pub(crate) fn world_from_ee(&self, side: Side, arm_q: &[f64; ARM_DOF]) -> Isometry3<f64> {
        let arm = self.arm(side);
        arm.world_from_base * arm.ik.chain().fk(arm_q)
    }

    /// Pose of the `side` arm base in the robot world frame.
    pub(crate) fn world_from_base(&self, side: Side) -> Isometry3<f64> {
        self.arm(side).world_from_base
    }

    /// The IK solver of the `side` arm.
    pub(crate) fn ik(&self, side: Side) -> &DlsIk {
        &self.arm(side).ik
    }

    /// The hand model as described by the URDF (a right hand); use [`HandModel::for_side`] for the left.
    pub(crate) fn hand_model(&self) -> &HandModel {
        &self.hand
    }

    /// The glove calibration in use.
    pub fn calibration(&self) -> &GloveCalibration {
        &self.calibration
    }

    /// Use a new glove calibration, e.g. right after the operator calibrated.
    #[cfg(test)]
    pub(crate) fn set_calibration(&mut self, calibration: GloveCalibration) {
        self.calibration = calibration;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::wuji_hand_limits;
    use nalgebra::Vector3;

    fn sim_rig() -> (RigConfig, PathBuf) {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("devices/sim.toml");
        RigConfig::load(&file).unwrap()
    }

    fn retargeter() -> Retargeter {
        let (rig, dir) = sim_rig();
        Retargeter::from_rig(&rig, &dir).unwrap()
    }

    fn tracker(x: f64, y: f64, z: f64) -> TrackerPose {
        TrackerPose { position_m: Vector3::new(x, y, z), orientation: UnitQuaternion::identity(), valid: true }
    }

    fn rest(r: &Retargeter, side: Side) -> [f64; 7] {
        *r.ik(side).rest_posture()
    }

    #[test]
    fn sim_rig_loads() {
        let (rig, dir) = sim_rig();
        let r = Retargeter::from_rig(&rig, &dir).unwrap();
        let limits = r.joint_limits();
        let arm = r.ik(Side::Left).chain().limits();
        for side in Side::BOTH {
            for (k, i) in Block::arm(side).joint_range().enumerate() {
                assert_eq!((limits.lower[i], limits.upper[i]), arm[k]);
            }
            for (k, i) in Block::hand(side).joint_range().enumerate() {
                assert_eq!((limits.lower[i], limits.upper[i]), wuji_hand_limits()[k]);
            }
        }
        assert_eq!(&rest(&r, Side::Right)[..], &rig.kinematics.rest_posture_right[..]);
        // The arms are mounted 0.25 m either side of the world origin.
        assert!((r.world_from_ee(Side::Left, &rest(&r, Side::Left)).translation.y - 0.25).abs() < 1e-9);
        assert!((r.world_from_ee(Side::Right, &rest(&r, Side::Right)).translation.y + 0.25).abs() < 1e-9);
    }

    #[test]
    fn clutch_maps_tracker_motion_to_the_end_effector() {
        let mut r = retargeter();
        let side = Side::Left;
        let q0 = rest(&r, side);
        assert_eq!(r.arm_command(side, &tracker(0.0, 0.0, 1.0), &q0), None, "released");
        r.engage_arm(side, &tracker(0.3, -0.1, 1.2), &q0);
        assert!(r.is_engaged(side) && !r.is_engaged(Side::Right));
        // No motion since engaging: the arm stays exactly where it is.
        assert_eq!(r.arm_command(side, &tracker(0.3, -0.1, 1.2), &q0), Some(q0));
        // Move the tracker 5 cm forward: the end effector follows, orientation unchanged.
        let q1 = r.arm_command(side, &tracker(0.35, -0.1, 1.2), &q0).unwrap();
        let (ee0, ee1) = (r.world_from_ee(side, &q0), r.world_from_ee(side, &q1));
        let moved = ee1.translation.vector - ee0.translation.vector;
        assert!((moved - Vector3::new(0.05, 0.0, 0.0)).norm() < 1e-3, "{moved}");
        assert!(ee1.rotation.angle_to(&ee0.rotation) < 0.01);
        // A lost tracker gives no command; releasing stops following.
        let lost = TrackerPose { valid: false, ..tracker(0.35, -0.1, 1.2) };
        assert_eq!(r.arm_command(side, &lost, &q1), None);
        r.release_arm(side);
        assert!(!r.is_engaged(side));
        assert_eq!(r.arm_command(side, &tracker(0.35, -0.1, 1.2), &q1), None);
    }

    #[test]
    fn engaging_needs_a_valid_tracker_and_posture() {
        let mut r = retargeter();
        let q0 = rest(&r, Side::Right);
        r.engage_arm(Side::Right, &TrackerPose { valid: false, ..tracker(0.0, 0.0, 0.0) }, &q0);
        assert!(!r.is_engaged(Side::Right));
        let mut bad = q0;
        bad[1] = f64::NAN;
        r.engage_arm(Side::Right, &tracker(0.0, 0.0, 0.0), &bad);
        assert!(!r.is_engaged(Side::Right));
    }

    #[test]
    fn hand_command_uses_the_side_calibration_and_limits() {
        let mut r = retargeter();
        let mut cal = GloveCalibration::identity("test");
        cal.left.gain = [2.0; HAND_DOF];
        r.set_calibration(cal);
        let sample = GloveSample { angles_rad: [0.1; HAND_DOF], confidence: [1.0; HAND_DOF], device_time_us: None };
        let (left, right) = (r.hand_command(Side::Left, &sample), r.hand_command(Side::Right, &sample));
        assert!((left[4] - 0.2).abs() < 1e-12 && (right[4] - 0.1).abs() < 1e-12);
        let wide = GloveSample { angles_rad: [3.0; HAND_DOF], confidence: [1.0; HAND_DOF], device_time_us: None };
        let q = r.hand_command(Side::Right, &wide);
        assert!(q.iter().zip(wuji_hand_limits()).all(|(v, (_, hi))| *v == hi));
    }

    #[test]
    fn errors_name_the_file_or_field() {
        let (rig, dir) = sim_rig();
        let mut missing = rig.clone();
        missing.kinematics.arm_urdf = "kinematics/missing.urdf".into();
        let err = Retargeter::from_rig(&missing, &dir).unwrap_err();
        assert!(matches!(err, RetargetError::ArmUrdf { .. }));
        assert!(err.to_string().contains("missing.urdf"), "{err}");

        let mut swapped = rig.clone();
        swapped.kinematics.hand_urdf = rig.kinematics.arm_urdf.clone();
        let err = Retargeter::from_rig(&swapped, &dir).unwrap_err();
        assert!(matches!(err, RetargetError::HandUrdf { .. }), "{err}");

        let mut no_cal = rig.clone();
        no_cal.calibration.gloves = "calibration/none.toml".into();
        let err = Retargeter::from_rig(&no_cal, &dir).unwrap_err();
        assert!(matches!(err, RetargetError::Calibration { .. }) && err.to_string().contains("none.toml"));

        let mut short = rig.clone();
        short.kinematics.rest_posture_left.pop();
        let err = Retargeter::from_rig(&short, &dir).unwrap_err().to_string();
        assert!(err.contains("kinematics.rest_posture_left") && err.contains("needs 7"), "{err}");

        let mut outside = rig.clone();
        outside.kinematics.rest_posture_right[3] = -1.0;
        let err = Retargeter::from_rig(&outside, &dir).unwrap_err().to_string();
        assert!(err.contains("elbow_pitch") && err.contains("outside"), "{err}");
    }
}
