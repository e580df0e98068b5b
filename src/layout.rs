//! The action space shared by every part of dexloop (paper eqs. action-layout and latent-layout).
//!
//! Joint vectors are 54-D, always `arm_left[7], hand_left[20], arm_right[7], hand_right[20]`, in radians.
//! Latent vectors are 32-D, `arm_left[7], zhand_left[9], arm_right[7], zhand_right[9]`.
//! These sizes are structural (they are the robot), so they are constants; the chunk horizon and the
//! executed-frame count are tunable and live in [`crate::config::ChunkConfig`].

use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::ops::{Index, IndexMut, Range};

/// Degrees of freedom of one arm.
pub(crate) const ARM_DOF: usize = 7;
/// Degrees of freedom of one hand.
pub const HAND_DOF: usize = 20;
/// Length of a full joint vector.
pub const JOINT_DIM: usize = 2 * (ARM_DOF + HAND_DOF);
/// Latent width of one hand in the codec.
pub(crate) const HAND_LATENT_DIM: usize = 9;
/// Length of a full latent vector.
pub const LATENT_DIM: usize = 2 * (ARM_DOF + HAND_LATENT_DIM);
/// Fingers per hand; finger 1 is the thumb.
pub(crate) const FINGERS: usize = 5;
/// Joints per finger.
pub(crate) const JOINTS_PER_FINGER: usize = 4;

/// Left or right side of the bimanual rig.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    Left,
    Right,
}

impl Side {
    pub const BOTH: [Side; 2] = [Side::Left, Side::Right];

    pub fn name(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }

    pub fn index(self) -> usize {
        match self {
            Side::Left => 0,
            Side::Right => 1,
        }
    }
}

/// One of the four blocks of a joint vector.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Block {
    ArmLeft,
    HandLeft,
    ArmRight,
    HandRight,
}

impl Block {
    pub const ALL: [Block; 4] = [Block::ArmLeft, Block::HandLeft, Block::ArmRight, Block::HandRight];

    pub fn arm(side: Side) -> Block {
        match side {
            Side::Left => Block::ArmLeft,
            Side::Right => Block::ArmRight,
        }
    }

    pub fn hand(side: Side) -> Block {
        match side {
            Side::Left => Block::HandLeft,
            Side::Right => Block::HandRight,
        }
    }

    pub fn side(self) -> Side {
        match self {
            Block::ArmLeft | Block::HandLeft => Side::Left,
            Block::ArmRight | Block::HandRight => Side::Right,
        }
    }

    pub(crate) fn is_hand(self) -> bool {
        matches!(self, Block::HandLeft | Block::HandRight)
    }

    pub fn name(self) -> &'static str {
        match self {
            Block::ArmLeft => "arm_left",
            Block::HandLeft => "hand_left",
            Block::ArmRight => "arm_right",
            Block::HandRight => "hand_right",
        }
    }

    /// Index range of this block inside a 54-D joint vector.
    pub fn joint_range(self) -> Range<usize> {
        let start = match self {
            Block::ArmLeft => 0,
            Block::HandLeft => ARM_DOF,
            Block::ArmRight => ARM_DOF + HAND_DOF,
            Block::HandRight => 2 * ARM_DOF + HAND_DOF,
        };
        start..start + self.joint_len()
    }

    /// Index range of this block inside a 32-D latent vector.
    pub fn latent_range(self) -> Range<usize> {
        let start = match self {
            Block::ArmLeft => 0,
            Block::HandLeft => ARM_DOF,
            Block::ArmRight => ARM_DOF + HAND_LATENT_DIM,
            Block::HandRight => 2 * ARM_DOF + HAND_LATENT_DIM,
        };
        let len = if self.is_hand() { HAND_LATENT_DIM } else { ARM_DOF };
        start..start + len
    }

    pub(crate) fn joint_len(self) -> usize {
        if self.is_hand() { HAND_DOF } else { ARM_DOF }
    }
}

/// Name of hand joint `j` (0-based) of `side`, in the Wuji naming `{side}_finger{1..5}_joint{1..4}`.
pub(crate) fn hand_joint_name(side: Side, j: usize) -> String {
    format!("{}_finger{}_joint{}", side.name(), j / JOINTS_PER_FINGER + 1, j % JOINTS_PER_FINGER + 1)
}

/// Name of arm joint `j` (0-based) of `side`.
pub(crate) fn arm_joint_name(side: Side, j: usize) -> String {
    format!("{}_arm_joint{}", side.name(), j + 1)
}

/// All 54 joint names in layout order.
pub(crate) fn joint_names() -> Vec<String> {
    let mut names = Vec::with_capacity(JOINT_DIM);
    for block in Block::ALL {
        for j in 0..block.joint_len() {
            names.push(if block.is_hand() {
                hand_joint_name(block.side(), j)
            } else {
                arm_joint_name(block.side(), j)
            });
        }
    }
    names
}

/// All 32 latent names in layout order.
pub(crate) fn latent_names() -> Vec<String> {
    let mut names = Vec::with_capacity(LATENT_DIM);
    for block in Block::ALL {
        let side = block.side();
        if block.is_hand() {
            names.extend((0..HAND_LATENT_DIM).map(|k| format!("{}_zhand{}", side.name(), k + 1)));
        } else {
            names.extend((0..ARM_DOF).map(|j| arm_joint_name(side, j)));
        }
    }
    names
}

/// Finger index (0 = thumb) of hand joint `j`.
pub(crate) fn finger_of(j: usize) -> usize {
    j / JOINTS_PER_FINGER
}

/// A 54-D joint vector (radians), in layout order.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointVector(pub [f64; JOINT_DIM]);

impl Default for JointVector {
    fn default() -> Self {
        JointVector([0.0; JOINT_DIM])
    }
}

impl JointVector {
    pub fn zeros() -> Self {
        Self::default()
    }

    pub fn from_slice(values: &[f64]) -> Option<Self> {
        let arr: [f64; JOINT_DIM] = values.try_into().ok()?;
        Some(JointVector(arr))
    }

    pub(crate) fn as_slice(&self) -> &[f64] {
        &self.0
    }

    pub fn block(&self, block: Block) -> &[f64] {
        &self.0[block.joint_range()]
    }

    pub(crate) fn block_mut(&mut self, block: Block) -> &mut [f64] {
        &mut self.0[block.joint_range()]
    }

    pub(crate) fn set_block(&mut self, block: Block, values: &[f64]) {
        self.block_mut(block).copy_from_slice(values);
    }

    pub fn is_finite(&self) -> bool {
        self.0.iter().all(|v| v.is_finite())
    }

    /// Largest absolute per-joint difference to `other`.
    pub fn max_abs_diff(&self, other: &JointVector) -> f64 {
        self.0.iter().zip(other.0.iter()).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max)
    }

    /// Largest absolute per-joint difference to `other` within one block.
    pub fn block_max_abs_diff(&self, other: &JointVector, block: Block) -> f64 {
        self.block(block).iter().zip(other.block(block)).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max)
    }

    /// `self - other`, joint by joint.
    pub(crate) fn minus(&self, other: &JointVector) -> JointVector {
        JointVector(std::array::from_fn(|i| self.0[i] - other.0[i]))
    }

    /// `self + w * other`, joint by joint.
    pub(crate) fn plus_scaled(&self, other: &JointVector, w: f64) -> JointVector {
        JointVector(std::array::from_fn(|i| self.0[i] + w * other.0[i]))
    }

    /// Little-endian bytes, for byte-exact determinism checks and binary logs.
    pub(crate) fn to_le_bytes(&self) -> Vec<u8> {
        self.0.iter().flat_map(|v| v.to_le_bytes()).collect()
    }
}

impl Index<usize> for JointVector {
    type Output = f64;
    fn index(&self, i: usize) -> &f64 {
        &self.0[i]
    }
}

impl IndexMut<usize> for JointVector {
    fn index_mut(&mut self, i: usize) -> &mut f64 {
        &mut self.0[i]
    }
}

impl Serialize for JointVector {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.0.as_slice().serialize(s)
    }
}

impl<'de> Deserialize<'de> for JointVector {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let v: Vec<f64> = Vec::deserialize(d)?;
        let len = v.len();
        JointVector::from_slice(&v)
            .ok_or_else(|| serde::de::Error::custom(format!("expected {JOINT_DIM} joint values, got {len}")))
    }
}

/// Per-joint position limits (radians), loaded from the rig's kinematic descriptions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointLimits {
    pub lower: JointVector,
    pub upper: JointVector,
}

impl JointLimits {
    /// Clamp every joint of `q` into its limits.
    pub fn clamp(&self, q: &mut JointVector) {
        for i in 0..JOINT_DIM {
            q.0[i] = q.0[i].clamp(self.lower.0[i], self.upper.0[i]);
        }
    }

    pub fn contains(&self, q: &JointVector) -> bool {
        (0..JOINT_DIM).all(|i| q.0[i] >= self.lower.0[i] && q.0[i] <= self.upper.0[i])
    }

    /// Midpoint of the limits, a safe neutral posture.
    pub(crate) fn center(&self) -> JointVector {
        let mut q = JointVector::zeros();
        for i in 0..JOINT_DIM {
            q.0[i] = 0.5 * (self.lower.0[i] + self.upper.0[i]);
        }
        q
    }
}

/// Published Wuji hand joint limits (radians), per finger joint, thumb first.
/// Fingers 2-5 share one set; the thumb has its own.
pub fn wuji_hand_limits() -> [(f64, f64); HAND_DOF] {
    const THUMB: [(f64, f64); 4] = [(0.0475, 1.6033), (-0.1387, 0.9324), (-0.4642, 1.5623), (-0.4699, 1.5568)];
    const FINGER: [(f64, f64); 4] = [(-0.16, 1.56), (-0.37, 0.37), (-0.48, 1.55), (-0.47, 1.57)];
    let mut out = [(0.0, 0.0); HAND_DOF];
    for (j, slot) in out.iter_mut().enumerate() {
        let k = j % JOINTS_PER_FINGER;
        *slot = if finger_of(j) == 0 { THUMB[k] } else { FINGER[k] };
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_tile_the_joint_vector() {
        let mut covered = vec![false; JOINT_DIM];
        for b in Block::ALL {
            for i in b.joint_range() {
                assert!(!covered[i]);
                covered[i] = true;
            }
        }
        assert!(covered.iter().all(|c| *c));
        assert_eq!(Block::HandRight.joint_range(), 34..54);
        assert_eq!(Block::HandRight.latent_range(), 23..32);
        assert_eq!(Block::ArmRight.latent_range(), 16..23);
    }

    #[test]
    fn names_follow_wuji_convention() {
        let names = joint_names();
        assert_eq!(names.len(), JOINT_DIM);
        assert_eq!(names[7], "left_finger1_joint1");
        assert_eq!(names[26], "left_finger5_joint4");
        assert_eq!(names[27], "right_arm_joint1");
        assert_eq!(names[53], "right_finger5_joint4");
        assert_eq!(latent_names().len(), LATENT_DIM);
    }

    #[test]
    fn joint_vector_serde_checks_length() {
        let q = JointVector::zeros();
        let s = serde_json::to_string(&q).unwrap();
        let back: JointVector = serde_json::from_str(&s).unwrap();
        assert_eq!(back, q);
        let err = serde_json::from_str::<JointVector>("[1.0, 2.0]").unwrap_err();
        assert!(err.to_string().contains("expected 54"));
    }
}
