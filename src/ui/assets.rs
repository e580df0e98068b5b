//! What the console draws with, read from `ui-assets/`: the hand skeleton geometry and colours.

use crate::config::{ConfigError, load_toml};
use crate::layout::FINGERS;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// Bones per finger drawn from the carpus to the tip.
pub(crate) const BONES_PER_FINGER: usize = 4;

/// `ui-assets/hand_skeleton.toml`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct SkeletonStyle {
    pub view_yaw_deg: f64,
    pub view_pitch_deg: f64,
    pub bone_width_pt: [f32; BONES_PER_FINGER],
    pub joint_radius_pt: f32,
    pub operator_rgb: [u8; 3],
    pub robot_rgb: [u8; 3],
    pub aligned_rgb: [u8; 3],
    pub misaligned_rgb: [u8; 3],
    pub finger_names: [String; FINGERS],
}

impl SkeletonStyle {
    pub(crate) const FILE: &'static str = "hand_skeleton.toml";

    pub fn load(assets_dir: &Path) -> Result<SkeletonStyle, ConfigError> {
        load_toml(&assets_dir.join(Self::FILE))
    }
}

/// The `ui-assets/` folder of the checkout (or next to the working directory when installed).
pub(crate) fn assets_dir() -> PathBuf {
    crate::config::paths::project_root().join(crate::config::paths::UI_ASSETS_DIR)
}

impl crate::config::Validate for SkeletonStyle {
    fn validate(&self, file: &Path) -> Result<(), ConfigError> {
        for (field, ok) in [
            ("view_pitch_deg", self.view_pitch_deg.abs() <= 90.0),
            ("bone_width_pt", self.bone_width_pt.iter().all(|w| w.is_finite() && *w > 0.0)),
            ("joint_radius_pt", self.joint_radius_pt.is_finite() && self.joint_radius_pt >= 0.0),
        ] {
            if !ok {
                return Err(ConfigError::invalid(file, field, "out of range"));
            }
        }
        Ok(())
    }
}
