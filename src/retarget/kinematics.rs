//! Kinematic models built from the rig's URDFs: the 7-DoF arm ([`ArmChain`]) for IK, and the
//! 20-DoF hand ([`HandModel`]) for its limits and for drawing finger skeletons.

use super::chain::SerialChain;
use super::urdf::{JointKind, UrdfError, UrdfModel};
use crate::layout::{ARM_DOF, FINGERS, HAND_DOF, JOINTS_PER_FINGER, Side};
use nalgebra::{Isometry3, Point3, SMatrix};
use std::path::Path;

/// A 6x7 matrix: the arm's geometric Jacobian.
pub type Matrix6x7<T> = SMatrix<T, 6, 7>;

/// Root link of the arm URDF.
pub(crate) const ARM_BASE_LINK: &str = "base_link";
/// Tip link of the arm URDF, where the hand is mounted.
pub(crate) const ARM_FLANGE_LINK: &str = "flange";
/// Root link of the hand URDF.
pub(crate) const HAND_ROOT_LINK: &str = "palm";

/// Label for URDF text that did not come from a file.
#[cfg(test)]
const INLINE: &str = "<inline URDF>";

/// One 7-DoF arm from `base_link` to `flange`. FK and Jacobian are allocation-free.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmChain {
    chain: SerialChain<ARM_DOF>,
    joint_names: Vec<String>,
}

impl ArmChain {
    /// Parse URDF text.
    #[cfg(test)]
    pub(crate) fn from_urdf_str(text: &str) -> Result<ArmChain, UrdfError> {
        ArmChain::from_model(&UrdfModel::parse(text, Path::new(INLINE))?)
    }

    /// Read and parse a URDF file.
    pub(crate) fn from_urdf_file(file: &Path) -> Result<ArmChain, UrdfError> {
        ArmChain::from_model(&UrdfModel::load(file)?)
    }

    /// Extract the `base_link` to `flange` chain; it must hold exactly 7 revolute joints.
    pub(crate) fn from_model(model: &UrdfModel) -> Result<ArmChain, UrdfError> {
        let joints = model.chain(ARM_BASE_LINK, ARM_FLANGE_LINK)?;
        let what = format!("chain {ARM_BASE_LINK} -> {ARM_FLANGE_LINK}");
        let chain = SerialChain::from_joints(&joints, &model.file, &what)?;
        let joint_names = joints.iter().filter(|j| j.kind == JointKind::Revolute).map(|j| j.name.clone()).collect();
        Ok(ArmChain { chain, joint_names })
    }

    /// `base_from_flange` at joint positions `q_rad`.
    pub(crate) fn fk(&self, q_rad: &[f64; ARM_DOF]) -> Isometry3<f64> {
        self.chain.fk(q_rad)
    }

    /// `base_from_joint` of each of the 7 joints at `q_rad` (for drawing the arm).
    pub(crate) fn joint_frames(&self, q_rad: &[f64; ARM_DOF]) -> [Isometry3<f64>; ARM_DOF] {
        self.chain.joint_frames(q_rad)
    }

    /// Geometric Jacobian of the flange in the base frame: rows 0-2 linear, 3-5 angular velocity.
    #[cfg(test)]
    pub(crate) fn jacobian(&self, q_rad: &[f64; ARM_DOF]) -> Matrix6x7<f64> {
        self.chain.fk_and_jacobian(q_rad).1
    }

    /// `base_from_flange` and the Jacobian together, sharing one pass over the chain.
    pub(crate) fn fk_and_jacobian(&self, q_rad: &[f64; ARM_DOF]) -> (Isometry3<f64>, Matrix6x7<f64>) {
        self.chain.fk_and_jacobian(q_rad)
    }

    /// `(lower, upper)` position limits per joint (rad), base to flange.
    pub fn limits(&self) -> [(f64, f64); ARM_DOF] {
        self.chain.limits_rad
    }

    /// URDF joint names, base to flange.
    pub(crate) fn joint_names(&self) -> &[String] {
        &self.joint_names
    }
}

/// One finger: its chain in tree order and where each tree joint sits in the hand index order.
#[derive(Clone, Debug, PartialEq)]
struct Finger {
    chain: SerialChain<JOINTS_PER_FINGER>,
    /// Hand index (0..20) of each joint, in tree order.
    hand_index: [usize; JOINTS_PER_FINGER],
    /// Tree-order joint that marks each of the 3 knuckles (joints sharing an origin share a knuckle).
    knuckle_joint: [usize; 3],
}

/// The 20-DoF hand: a right hand as described by its URDF, optionally mirrored into a left hand.
/// Joint arrays are in the layout index order `finger{1..5}_joint{1..4}` (thumb first).
#[derive(Clone, Debug, PartialEq)]
pub struct HandModel {
    fingers: [Finger; FINGERS],
    limits_rad: [(f64, f64); HAND_DOF],
    mirrored: bool,
}

impl HandModel {
    /// Parse URDF text of a right hand.
    #[cfg(test)]
    pub(crate) fn from_urdf_str(text: &str) -> Result<HandModel, UrdfError> {
        HandModel::from_model(&UrdfModel::parse(text, Path::new(INLINE))?)
    }

    /// Read and parse the URDF file of a right hand.
    pub(crate) fn from_urdf_file(file: &Path) -> Result<HandModel, UrdfError> {
        HandModel::from_model(&UrdfModel::load(file)?)
    }

    /// Build from a parsed URDF with 20 revolute joints named `finger{n}_joint{k}`, and chains from
    /// `palm` to `finger{n}_tip`.
    pub(crate) fn from_model(model: &UrdfModel) -> Result<HandModel, UrdfError> {
        let revolute = model.joints.iter().filter(|j| j.kind == JointKind::Revolute).count();
        if revolute != HAND_DOF {
            return Err(UrdfError::WrongJointCount {
                file: model.file.clone(),
                what: "hand".to_string(),
                expected: HAND_DOF,
                found: revolute,
            });
        }
        let mut fingers = Vec::with_capacity(FINGERS);
        let mut limits_rad = [(0.0, 0.0); HAND_DOF];
        let mut seen = [false; HAND_DOF];
        for f in 0..FINGERS {
            let tip = format!("finger{}_tip", f + 1);
            let joints = model.chain(HAND_ROOT_LINK, &tip)?;
            let what = format!("chain {HAND_ROOT_LINK} -> {tip}");
            let chain = SerialChain::<JOINTS_PER_FINGER>::from_joints(&joints, &model.file, &what)?;
            let mut hand_index = [0; JOINTS_PER_FINGER];
            for (k, joint) in joints.iter().filter(|j| j.kind == JointKind::Revolute).enumerate() {
                let invalid = |reason: String| UrdfError::Invalid {
                    file: model.file.clone(),
                    element: format!("joint `{}`", joint.name),
                    reason,
                };
                let index = hand_index_of(&joint.name).filter(|i| i / JOINTS_PER_FINGER == f).ok_or_else(|| {
                    invalid(format!("in the chain to `{tip}`, expected a name finger{}_joint{{1..4}}", f + 1))
                })?;
                if std::mem::replace(&mut seen[index], true) {
                    return Err(invalid("joint name used twice".to_string()));
                }
                hand_index[k] = index;
                limits_rad[index] = chain.limits_rad[k];
            }
            let knuckle_joint = knuckles(&chain).ok_or_else(|| UrdfError::Invalid {
                file: model.file.clone(),
                element: format!("chain {HAND_ROOT_LINK} -> {tip}"),
                reason: "expected 3 knuckles (two joints share the first, the others are apart)".to_string(),
            })?;
            fingers.push(Finger { chain, hand_index, knuckle_joint });
        }
        let fingers: [Finger; FINGERS] = fingers.try_into().map_err(|v: Vec<Finger>| UrdfError::WrongJointCount {
            file: model.file.clone(),
            what: "hand fingers".to_string(),
            expected: FINGERS,
            found: v.len(),
        })?;
        Ok(HandModel { fingers, limits_rad, mirrored: false })
    }

    /// `(lower, upper)` per joint (rad), in the layout index order.
    pub fn limits(&self) -> [(f64, f64); HAND_DOF] {
        self.limits_rad
    }

    /// True for a left hand made by mirroring the right-hand URDF.
    #[cfg(test)]
    pub(crate) fn is_mirrored(&self) -> bool {
        self.mirrored
    }

    /// This hand as seen on `side`: the left hand is the right one mirrored across its x-z plane.
    /// Joint angles and limits mean the same on both sides.
    pub(crate) fn for_side(&self, side: Side) -> HandModel {
        HandModel { mirrored: side == Side::Left, ..self.clone() }
    }

    /// Skeleton points of every finger in the hand frame, thumb first: the finger's base at the
    /// carpus, its 3 knuckles from the palm outwards, and the fingertip.
    pub(crate) fn finger_points(&self, q_rad: &[f64; HAND_DOF]) -> [[Point3<f64>; 5]; FINGERS] {
        let mut out = [[Point3::origin(); 5]; FINGERS];
        for (points, finger) in out.iter_mut().zip(&self.fingers) {
            let q_tree = finger.hand_index.map(|i| q_rad[i]);
            let frames = finger.chain.joint_frames(&q_tree);
            points[0] = finger.chain.root_from_first_parent.translation.vector.into();
            for (point, &k) in points[1..4].iter_mut().zip(&finger.knuckle_joint) {
                *point = frames[k].translation.vector.into();
            }
            points[4] = finger.chain.fk(&q_tree).translation.vector.into();
            if self.mirrored {
                for p in points.iter_mut() {
                    p.y = -p.y;
                }
            }
        }
        out
    }
}

/// Index 0..20 of a joint named `finger{n}_joint{k}` (n in 1..=5, k in 1..=4).
fn hand_index_of(name: &str) -> Option<usize> {
    let (finger, joint) = name.strip_prefix("finger")?.split_once("_joint")?;
    let n: usize = finger.parse().ok()?;
    let k: usize = joint.parse().ok()?;
    ((1..=FINGERS).contains(&n) && (1..=JOINTS_PER_FINGER).contains(&k)).then(|| (n - 1) * JOINTS_PER_FINGER + k - 1)
}

/// Group joints into knuckles: a joint whose origin coincides with the previous joint's (no
/// translation between them) shares its knuckle. `None` unless there are exactly 3 groups.
fn knuckles(chain: &SerialChain<JOINTS_PER_FINGER>) -> Option<[usize; 3]> {
    let mut out = [0; 3];
    let mut count = 0;
    for (k, step) in chain.steps.iter().enumerate() {
        let coincident = k > 0 && step.prev_from_joint.translation.vector.norm() < 1e-9;
        if !coincident {
            *out.get_mut(count)? = k;
            count += 1;
        }
    }
    (count == 3).then_some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::wuji_hand_limits;
    use nalgebra::{Vector3, Vector6};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::path::PathBuf;

    fn kinematics_dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("devices/kinematics")
    }

    fn arm() -> ArmChain {
        ArmChain::from_urdf_file(&kinematics_dir().join("arm7.urdf")).unwrap()
    }

    fn hand() -> HandModel {
        HandModel::from_urdf_file(&kinematics_dir().join("hand20.urdf")).unwrap()
    }

    fn random_q(rng: &mut ChaCha8Rng, limits: &[(f64, f64); 7]) -> [f64; 7] {
        limits.map(|(lo, hi)| rng.random_range(lo..=hi))
    }

    #[test]
    fn arm_zero_pose_points_forward() {
        let arm = arm();
        let flange = arm.fk(&[0.0; 7]);
        assert!((flange.translation.vector - Vector3::new(0.68, 0.0, 0.0)).norm() < 1e-12);
        assert!(flange.rotation.angle() < 1e-12);
        assert_eq!(arm.joint_names()[3], "elbow_pitch");
        assert_eq!(arm.limits()[3], (0.0, 2.5));
    }

    #[test]
    fn arm_elbow_bends_upwards() {
        let mut q = [0.0; 7];
        q[3] = std::f64::consts::FRAC_PI_2;
        let p = arm().fk(&q).translation.vector;
        assert!((p - Vector3::new(0.30, 0.0, 0.38)).norm() < 1e-12, "{p}");
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let arm = arm();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..20 {
            let q = random_q(&mut rng, &arm.limits());
            let jac = arm.jacobian(&q);
            let base = arm.fk(&q);
            let h = 1e-6;
            for i in 0..7 {
                let mut qh = q;
                qh[i] += h;
                let moved = arm.fk(&qh);
                let linear = (moved.translation.vector - base.translation.vector) / h;
                let angular = (moved.rotation * base.rotation.inverse()).scaled_axis() / h;
                let numeric = Vector6::new(linear.x, linear.y, linear.z, angular.x, angular.y, angular.z);
                let err = (jac.column(i) - numeric).norm();
                assert!(err < 1e-5, "column {i}: {err}");
            }
        }
    }

    #[test]
    fn arm_chain_requires_seven_joints() {
        let text = std::fs::read_to_string(kinematics_dir().join("arm7.urdf")).unwrap();
        let six = text.replace(r#"name="wrist_roll" type="revolute""#, r#"name="wrist_roll" type="fixed""#);
        let err = ArmChain::from_urdf_str(&six).unwrap_err();
        assert!(matches!(err, UrdfError::WrongJointCount { expected: 7, found: 6, .. }), "{err}");
        let no_flange = text.replace(r#"<child link="flange"/>"#, r#"<child link="wrist_roll_link"/>"#);
        assert!(ArmChain::from_urdf_str(&no_flange).is_err());
    }

    #[test]
    fn hand_limits_match_published() {
        let published = wuji_hand_limits();
        let limits = hand().limits();
        for (j, (got, want)) in limits.iter().zip(published.iter()).enumerate() {
            assert_eq!(got, want, "joint {}", crate::layout::hand_joint_name(Side::Right, j));
        }
    }

    #[test]
    fn flat_hand_points_are_plausible() {
        let hand = hand();
        let points = hand.finger_points(&[0.0; HAND_DOF]);
        for (f, finger) in points.iter().enumerate() {
            for pair in finger.windows(2) {
                let len = (pair[1] - pair[0]).norm();
                assert!((0.015..0.1).contains(&len), "finger {f}: segment {len} m");
            }
        }
        // Flat fingers 2-5 point along +z with the middle finger the longest.
        let tip_z: Vec<f64> = points.iter().map(|f| f[4].z).collect();
        assert!(tip_z[2] > tip_z[1] && tip_z[2] > tip_z[3] && tip_z[3] > tip_z[4], "{tip_z:?}");
        assert!((0.17..0.22).contains(&tip_z[2]));
        // The thumb lies on the +y side of the right hand.
        assert!(points[0][4].y > points[1][4].y);
    }

    #[test]
    fn flexion_curls_towards_the_palm_and_abduction_tilts_to_the_thumb() {
        let hand = hand();
        let flat = hand.finger_points(&[0.0; HAND_DOF]);
        let mut q = [0.0; HAND_DOF];
        q[4] = 1.0; // index MCP flexion
        let bent = hand.finger_points(&q);
        assert!(bent[1][4].x > flat[1][4].x + 0.03, "index tip moves out of the palm side");
        assert_eq!(bent[1][1], flat[1][1], "the knuckle itself does not move");
        let mut q = [0.0; HAND_DOF];
        q[5] = 0.3; // index MCP abduction
        assert!(hand.finger_points(&q)[1][4].y > flat[1][4].y + 0.01);
    }

    #[test]
    fn left_hand_is_the_mirror_image() {
        let right = hand();
        let left = right.for_side(Side::Left);
        assert!(left.is_mirrored() && !right.is_mirrored());
        assert_eq!(left.limits(), right.limits());
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let q: [f64; HAND_DOF] = right.limits().map(|(lo, hi)| rng.random_range(lo..=hi));
        let (r, l) = (right.finger_points(&q), left.finger_points(&q));
        for (fr, fl) in r.iter().zip(&l) {
            for (pr, pl) in fr.iter().zip(fl) {
                assert_eq!((pl.x, -pl.y, pl.z), (pr.x, pr.y, pr.z));
            }
        }
    }

    #[test]
    fn hand_rejects_misnamed_joints() {
        let text = std::fs::read_to_string(kinematics_dir().join("hand20.urdf")).unwrap();
        let renamed = text.replace(r#"name="finger3_joint2""#, r#"name="finger2_joint2""#);
        let err = HandModel::from_urdf_str(&renamed).unwrap_err();
        assert!(err.to_string().contains("finger2_joint2"), "{err}");
        let fewer = text.replace(r#"name="finger5_joint4" type="revolute""#, r#"name="finger5_joint4" type="fixed""#);
        assert!(matches!(
            HandModel::from_urdf_str(&fewer),
            Err(UrdfError::WrongJointCount { expected: 20, found: 19, .. })
        ));
    }

    #[test]
    fn hand_index_parsing() {
        assert_eq!(hand_index_of("finger1_joint1"), Some(0));
        assert_eq!(hand_index_of("finger5_joint4"), Some(19));
        assert_eq!(hand_index_of("finger6_joint1"), None);
        assert_eq!(hand_index_of("finger2_joint0"), None);
        assert_eq!(hand_index_of("thumb_joint1"), None);
    }
}
