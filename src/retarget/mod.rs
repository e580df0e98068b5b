//! TEMPORARY placeholder with the agreed API; replaced by the retarget branch.
use crate::config::RigConfig;
use crate::devices::{GloveSample, TrackerPose};
use crate::layout::{Block, JOINT_DIM, JointLimits, JointVector, Side, wuji_hand_limits};
use std::path::Path;

#[derive(Debug, thiserror::Error)]
#[error("retarget: {0}")]
pub struct RetargetError(String);

pub struct Retargeter {
    engaged: [bool; 2],
}

impl Retargeter {
    pub fn from_rig(_rig: &RigConfig, _rig_dir: &Path) -> Result<Self, RetargetError> {
        Ok(Retargeter {
            engaged: [false; 2],
        })
    }
    pub fn joint_limits(&self) -> JointLimits {
        let mut lower = JointVector([-2.5; JOINT_DIM]);
        let mut upper = JointVector([2.5; JOINT_DIM]);
        for side in Side::BOTH {
            let r = Block::hand(side).joint_range();
            for (k, (lo, hi)) in wuji_hand_limits().iter().enumerate() {
                lower[r.start + k] = *lo;
                upper[r.start + k] = *hi;
            }
        }
        JointLimits { lower, upper }
    }
    pub fn hand_command(&self, _side: Side, sample: &GloveSample) -> [f64; 20] {
        sample.angles_rad
    }
    pub fn engage_arm(&mut self, side: Side, _tracker: &TrackerPose, _arm_q: &[f64; 7]) {
        self.engaged[side.index()] = true;
    }
    pub fn release_arm(&mut self, side: Side) {
        self.engaged[side.index()] = false;
    }
    pub fn is_engaged(&self, side: Side) -> bool {
        self.engaged[side.index()]
    }
    pub fn arm_command(
        &self,
        side: Side,
        _tracker: &TrackerPose,
        seed_q: &[f64; 7],
    ) -> Option<[f64; 7]> {
        if self.engaged[side.index()] {
            Some(*seed_q)
        } else {
            None
        }
    }
}
