//! Session settings. The defaults here are the paper's constants (seed appendix tables); this is the
//! only place they are written down. A session file may override any of them.

use super::{ConfigError, Validate, ensure};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Everything a session needs beyond the rig.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct SessionConfig {
    pub control: ControlConfig,
    pub chunk: ChunkConfig,
    pub safety: SafetyConfig,
    pub policy: PolicyTimingConfig,
    pub dagger: DaggerConfig,
}

/// The control loop.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    pub rate_hz: f64,
    /// A tracker sample older than this is stale (s).
    pub tracker_stale_s: f64,
    /// A glove sample older than this is stale (s).
    pub glove_stale_s: f64,
    /// A robot state older than this is stale (s).
    pub robot_stale_s: f64,
    /// Gloves below this mean confidence are treated as lost.
    pub glove_min_confidence: f64,
    /// After a dropout, the hand command blends back to the live glove over this time (s).
    pub resume_blend_s: f64,
}

impl Default for ControlConfig {
    fn default() -> Self {
        ControlConfig {
            rate_hz: 30.0,
            tracker_stale_s: 0.1,
            glove_stale_s: 0.1,
            robot_stale_s: 0.2,
            glove_min_confidence: 0.3,
            resume_blend_s: 0.5,
        }
    }
}

impl ControlConfig {
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }
}

/// Action chunking (paper Step 2).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ChunkConfig {
    /// Horizon H of every chunk.
    pub horizon: usize,
    /// Frames C executed from each chunk before the next query.
    pub executed: usize,
}

impl Default for ChunkConfig {
    fn default() -> Self {
        ChunkConfig { horizon: 32, executed: 25 }
    }
}

/// The last stage before the robot.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Largest change of any joint command in one control frame (rad); pi/18 in the paper.
    pub max_step_rad: f64,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        SafetyConfig { max_step_rad: std::f64::consts::PI / 18.0 }
    }
}

/// Waiting for the policy.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyTimingConfig {
    /// A chunk not received within this time of its query is a fault (s).
    pub chunk_timeout_s: f64,
}

impl Default for PolicyTimingConfig {
    fn default() -> Self {
        PolicyTimingConfig { chunk_timeout_s: 2.0 }
    }
}

/// How the robot is brought back to the chosen rollback point.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RollbackMethod {
    /// Replay the buffered commands backwards, within the rate limit.
    Reverse,
    /// Interpolate straight to the buffered command.
    Interpolate,
}

/// Human-gated DAgger (paper Step 3).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DaggerConfig {
    /// Length of the rolling rollback window (s).
    pub rollback_window_s: f64,
    pub rollback_method: RollbackMethod,
    /// Blend duration tau_b of the hand command at takeover (s).
    pub blend_s: f64,
    /// The operator's hand counts as aligned while the largest joint error is below this (rad).
    pub align_threshold_rad: f64,
    /// Share of each training batch drawn from the newest round's corrections.
    pub alpha_new: f64,
}

impl Default for DaggerConfig {
    fn default() -> Self {
        DaggerConfig {
            rollback_window_s: 5.0,
            rollback_method: RollbackMethod::Reverse,
            blend_s: 2.0,
            align_threshold_rad: 0.15,
            alpha_new: 0.5,
        }
    }
}

fn positive(v: f64) -> bool {
    v.is_finite() && v > 0.0
}

impl Validate for SessionConfig {
    fn validate(&self, file: &Path) -> Result<(), ConfigError> {
        let c = &self.control;
        ensure(positive(c.rate_hz) && c.rate_hz <= 1000.0, file, "control.rate_hz", "must be in (0, 1000]")?;
        ensure(positive(c.tracker_stale_s), file, "control.tracker_stale_s", "must be > 0")?;
        ensure(positive(c.glove_stale_s), file, "control.glove_stale_s", "must be > 0")?;
        ensure(positive(c.robot_stale_s), file, "control.robot_stale_s", "must be > 0")?;
        ensure(
            (0.0..=1.0).contains(&c.glove_min_confidence),
            file,
            "control.glove_min_confidence",
            "must be in [0, 1]",
        )?;
        ensure(c.resume_blend_s >= 0.0, file, "control.resume_blend_s", "must be >= 0")?;
        let k = &self.chunk;
        ensure(k.horizon >= 3, file, "chunk.horizon", "must be >= 3")?;
        ensure(
            k.executed >= 1 && k.executed <= k.horizon,
            file,
            "chunk.executed",
            "must be between 1 and chunk.horizon",
        )?;
        ensure(positive(self.safety.max_step_rad), file, "safety.max_step_rad", "must be > 0")?;
        ensure(positive(self.policy.chunk_timeout_s), file, "policy.chunk_timeout_s", "must be > 0")?;
        let d = &self.dagger;
        ensure(positive(d.rollback_window_s), file, "dagger.rollback_window_s", "must be > 0")?;
        ensure(positive(d.blend_s), file, "dagger.blend_s", "must be > 0")?;
        ensure(positive(d.align_threshold_rad), file, "dagger.align_threshold_rad", "must be > 0")?;
        ensure((0.0..=1.0).contains(&d.alpha_new), file, "dagger.alpha_new", "must be in [0, 1]")?;
        Ok(())
    }
}
