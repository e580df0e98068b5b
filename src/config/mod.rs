//! Configuration: the rig description ([`RigConfig`], `devices/*.toml`) and the session settings
//! ([`SessionConfig`]), both TOML with unknown fields refused. The paper's constants live here, once,
//! as the defaults of [`SessionConfig`].

mod device;
mod fleet;
pub mod paths;
mod physics;
mod rig;
mod session;
mod sft;

pub use device::{ComputeConfig, ComputeDevice};
pub use fleet::{FleetConfig, FleetConfigError, valid_name};
pub use physics::*;
pub use rig::*;
pub use session::*;
pub use sft::SftConfig;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A configuration problem, naming the file, the field and the reason.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read {file}: {source}")]
    Read {
        file: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: field `{field}`: {reason}")]
    Invalid { file: PathBuf, field: String, reason: String },
}

impl ConfigError {
    pub fn invalid(file: &Path, field: &str, reason: impl Into<String>) -> Self {
        ConfigError::Invalid { file: file.to_path_buf(), field: field.to_string(), reason: reason.into() }
    }
}

/// Something loaded from a TOML file that can check its own values.
pub trait Validate {
    /// Check semantic constraints; `file` is only used to build the error.
    fn validate(&self, file: &Path) -> Result<(), ConfigError>;
}

/// Parse TOML text into `T`, reporting the dotted path of the offending field.
pub fn parse_toml<T: DeserializeOwned + Validate>(text: &str, file: &Path) -> Result<T, ConfigError> {
    let de = toml::Deserializer::parse(text).map_err(|e| ConfigError::invalid(file, "(document)", e.message()))?;
    let value: T = serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let field = if path.is_empty() || path == "." { "(document)".to_string() } else { path };
        ConfigError::invalid(file, &field, e.into_inner().message().to_string())
    })?;
    value.validate(file)?;
    Ok(value)
}

/// Read and parse a TOML file.
pub(crate) fn load_toml<T: DeserializeOwned + Validate>(file: &Path) -> Result<T, ConfigError> {
    let text =
        std::fs::read_to_string(file).map_err(|source| ConfigError::Read { file: file.to_path_buf(), source })?;
    parse_toml(&text, file)
}

/// Serialize to TOML text (for round-trip tests and for writing calibrations).
pub fn to_toml<T: Serialize>(value: &T) -> Result<String, toml::ser::Error> {
    toml::to_string_pretty(value)
}

/// Fail with a named field unless `ok`.
pub(crate) fn ensure(ok: bool, file: &Path, field: &str, reason: &str) -> Result<(), ConfigError> {
    if ok { Ok(()) } else { Err(ConfigError::invalid(file, field, reason)) }
}

/// Finite and above zero.
pub(crate) fn positive(v: f64) -> bool {
    v.is_finite() && v > 0.0
}

/// Positive and at most `hi`.
pub(crate) fn up_to(v: f64, hi: f64) -> bool {
    positive(v) && v <= hi
}

/// Finite and in `lo..=hi`.
pub(crate) fn within(v: f64, lo: f64, hi: f64) -> bool {
    v.is_finite() && (lo..=hi).contains(&v)
}

/// A rigid mounting transform: translation (m) and roll-pitch-yaw (rad).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct MountPose {
    pub xyz_m: [f64; 3],
    pub rpy_rad: [f64; 3],
}

impl MountPose {
    pub(crate) fn isometry(&self) -> nalgebra::Isometry3<f64> {
        let [x, y, z] = self.xyz_m;
        let [r, p, yaw] = self.rpy_rad;
        nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(x, y, z),
            nalgebra::UnitQuaternion::from_euler_angles(r, p, yaw),
        )
    }
}
