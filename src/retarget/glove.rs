//! Glove calibration: a per-joint line from raw glove sensor angles to hand joint angles, fitted
//! from three poses the operator holds (flat, fist, spread), and saved per glove as TOML.

use crate::config::{ConfigError, Validate, ensure};
use crate::devices::GloveSample;
use crate::layout::{FINGERS, HAND_DOF, JOINTS_PER_FINGER, Side, hand_joint_name, wuji_hand_limits};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};

/// A sensor must change by at least this much across the poses (rad) to be fitted; less means a
/// dead sensor or a glove that slipped, and a fit would amplify noise into the hand.
const MIN_SENSOR_RANGE_RAD: f64 = 0.02;

/// A calibration problem, naming the pose or joint at fault.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// A pose was recorded without any samples.
    #[error("no glove samples for the {pose} pose")]
    NoSamples { pose: CalibrationPose },
    /// A sample held a NaN or infinite reading.
    #[error("{joint}: non-finite glove reading in the {pose} pose")]
    NonFinite { pose: CalibrationPose, joint: String },
    /// A sensor did not follow the joint between the poses.
    #[error("{joint}: glove sensor moved only {range_rad:.4} rad across the calibration poses; check the glove fit")]
    SensorDidNotMove { joint: String, range_rad: f64 },
    /// The calibration file could not be read, parsed or validated.
    #[error(transparent)]
    File(#[from] ConfigError),
    /// The calibration file could not be written.
    #[error("cannot write {file}: {source}")]
    Write {
        file: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The calibration could not be turned into TOML.
    #[error("cannot serialise the glove calibration for {file}: {source}")]
    Serialize {
        file: PathBuf,
        #[source]
        source: toml::ser::Error,
    },
}

/// Per-joint linear map for one hand: `joint = offset_rad + gain * sensor`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandMap {
    #[serde(with = "hand_array")]
    pub gain: [f64; HAND_DOF],
    #[serde(with = "hand_array")]
    pub offset_rad: [f64; HAND_DOF],
}

impl HandMap {
    /// Sensor angles taken as joint angles unchanged.
    pub fn identity() -> HandMap {
        HandMap { gain: [1.0; HAND_DOF], offset_rad: [0.0; HAND_DOF] }
    }

    /// Joint angles (rad) for a glove sample, clamped into `limits`. A non-finite reading gives the
    /// open-hand angle (0 clamped into the limits) rather than a NaN command.
    pub(crate) fn apply(&self, sample: &GloveSample, limits: &[(f64, f64); HAND_DOF]) -> [f64; HAND_DOF] {
        let mut q = [0.0; HAND_DOF];
        for (j, out) in q.iter_mut().enumerate() {
            let joint = self.offset_rad[j] + self.gain[j] * sample.angles_rad[j];
            let (lo, hi) = limits[j];
            // max/min rather than clamp: never panics, whatever the limits hold.
            *out = if joint.is_finite() { joint } else { 0.0 }.max(lo).min(hi);
        }
        q
    }

    fn validate(&self, file: &Path, side: Side) -> Result<(), ConfigError> {
        for j in 0..HAND_DOF {
            let joint = hand_joint_name(side, j);
            let field = |name: &str| format!("{}.{name}[{j}]", side.name());
            let gain = self.gain[j];
            ensure(gain.is_finite(), file, &field("gain"), &format!("{joint}: must be finite"))?;
            ensure(gain != 0.0, file, &field("gain"), &format!("{joint}: must not be zero"))?;
            ensure(self.offset_rad[j].is_finite(), file, &field("offset_rad"), &format!("{joint}: must be finite"))?;
        }
        Ok(())
    }
}

/// A pose the operator holds while the glove is calibrated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CalibrationPose {
    /// Hand flat, fingers straight and together, thumb alongside the index finger.
    Flat,
    /// A tight fist with the thumb wrapped over the fingers.
    Fist,
    /// Fingers straight and spread wide, the middle finger tipped slightly towards the index, the
    /// thumb stretched away from the palm.
    Spread,
}

impl CalibrationPose {
    /// All poses, in the order the operator is asked for them.
    pub const ALL: [CalibrationPose; 3] = [CalibrationPose::Flat, CalibrationPose::Fist, CalibrationPose::Spread];

    /// Lower-case name for prompts and logs.
    pub fn name(self) -> &'static str {
        match self {
            CalibrationPose::Flat => "flat",
            CalibrationPose::Fist => "fist",
            CalibrationPose::Spread => "spread",
        }
    }
}

impl fmt::Display for CalibrationPose {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The joint angles (rad, layout index order) that `pose` means for the hand. Every joint differs
/// between at least two poses, so every sensor can be fitted: that is why the spread pose tips the
/// middle finger (its abduction would otherwise be zero in all three).
pub fn pose_targets(pose: CalibrationPose) -> [f64; HAND_DOF] {
    // Per finger joint (joint1..joint4), thumb first, then index, middle, ring, little.
    let per_finger: [[f64; JOINTS_PER_FINGER]; FINGERS] = match pose {
        CalibrationPose::Flat => [[0.0; JOINTS_PER_FINGER]; FINGERS],
        CalibrationPose::Fist => [
            [0.90, 0.70, 0.90, 0.80],
            [1.40, 0.0, 1.45, 1.20],
            [1.40, 0.0, 1.45, 1.20],
            [1.40, 0.0, 1.45, 1.20],
            [1.40, 0.0, 1.45, 1.20],
        ],
        // Positive abduction tilts a finger towards the thumb.
        CalibrationPose::Spread => [
            [0.60, -0.10, 0.0, 0.0],
            [0.0, 0.30, 0.0, 0.0],
            [0.0, 0.12, 0.0, 0.0],
            [0.0, -0.20, 0.0, 0.0],
            [0.0, -0.32, 0.0, 0.0],
        ],
    };
    let limits = wuji_hand_limits();
    let mut out = [0.0; HAND_DOF];
    for (j, slot) in out.iter_mut().enumerate() {
        let (lo, hi) = limits[j];
        // Where 0 is outside the range (thumb CMC) the flat pose means the nearest limit.
        *slot = per_finger[j / JOINTS_PER_FINGER][j % JOINTS_PER_FINGER].max(lo).min(hi);
    }
    out
}

/// Mean sensor angles of the samples of one pose.
fn mean_angles(
    side: Side,
    pose: CalibrationPose,
    samples: &[GloveSample],
) -> Result<[f64; HAND_DOF], CalibrationError> {
    if samples.is_empty() {
        return Err(CalibrationError::NoSamples { pose });
    }
    let mut sum = [0.0; HAND_DOF];
    for sample in samples {
        for (j, (acc, &v)) in sum.iter_mut().zip(&sample.angles_rad).enumerate() {
            if !v.is_finite() {
                return Err(CalibrationError::NonFinite { pose, joint: hand_joint_name(side, j) });
            }
            *acc += v;
        }
    }
    Ok(sum.map(|s| s / samples.len() as f64))
}

/// Fit the glove map of the `side` hand from samples held in each calibration pose: per joint, the
/// least-squares line from the mean sensor angle of each pose to [`pose_targets`].
pub fn fit_hand_map(
    side: Side,
    flat: &[GloveSample],
    fist: &[GloveSample],
    spread: &[GloveSample],
) -> Result<HandMap, CalibrationError> {
    let sensors = [
        mean_angles(side, CalibrationPose::Flat, flat)?,
        mean_angles(side, CalibrationPose::Fist, fist)?,
        mean_angles(side, CalibrationPose::Spread, spread)?,
    ];
    let targets = CalibrationPose::ALL.map(pose_targets);
    let mut map = HandMap::identity();
    for j in 0..HAND_DOF {
        let s = sensors.map(|p| p[j]);
        let t = targets.map(|p| p[j]);
        let range_rad =
            s.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b)) - s.iter().fold(f64::INFINITY, |a, &b| a.min(b));
        if range_rad < MIN_SENSOR_RANGE_RAD {
            return Err(CalibrationError::SensorDidNotMove { joint: hand_joint_name(side, j), range_rad });
        }
        let s_mean = s.iter().sum::<f64>() / 3.0;
        let t_mean = t.iter().sum::<f64>() / 3.0;
        let covariance: f64 = s.iter().zip(&t).map(|(si, ti)| (si - s_mean) * (ti - t_mean)).sum();
        let variance: f64 = s.iter().map(|si| (si - s_mean).powi(2)).sum();
        let gain = covariance / variance;
        // A sensor that moved, but not with the joint, fits a flat line: as useless as a dead one.
        if !gain.is_finite() || gain.abs() < 1e-6 {
            return Err(CalibrationError::SensorDidNotMove { joint: hand_joint_name(side, j), range_rad });
        }
        map.gain[j] = gain;
        map.offset_rad[j] = t_mean - gain * s_mean;
    }
    Ok(map)
}

/// The calibration of one pair of gloves, as stored in `devices/calibration/*.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GloveCalibration {
    /// File format version; only [`GloveCalibration::VERSION`] is understood.
    pub version: u32,
    /// Which gloves this calibration belongs to.
    pub glove: String,
    pub left: HandMap,
    pub right: HandMap,
}

impl GloveCalibration {
    /// The file format version this code reads and writes.
    pub(crate) const VERSION: u32 = 1;

    /// Identity maps for both hands.
    pub fn identity(glove: &str) -> GloveCalibration {
        GloveCalibration {
            version: GloveCalibration::VERSION,
            glove: glove.to_string(),
            left: HandMap::identity(),
            right: HandMap::identity(),
        }
    }

    /// The map of the `side` hand.
    pub fn hand(&self, side: Side) -> &HandMap {
        match side {
            Side::Left => &self.left,
            Side::Right => &self.right,
        }
    }

    /// Read, parse and validate a calibration file.
    pub fn load(file: &Path) -> Result<GloveCalibration, CalibrationError> {
        Ok(crate::config::load_toml(file)?)
    }

    /// Validate and write to `file`, replacing it.
    pub fn save(&self, file: &Path) -> Result<(), CalibrationError> {
        self.validate(file)?;
        let body = crate::config::to_toml(self)
            .map_err(|source| CalibrationError::Serialize { file: file.to_path_buf(), source })?;
        let text = format!("# Glove calibration written by dexloop: joint = offset_rad + gain * sensor.\n\n{body}");
        std::fs::write(file, text).map_err(|source| CalibrationError::Write { file: file.to_path_buf(), source })
    }
}

impl Validate for GloveCalibration {
    fn validate(&self, file: &Path) -> Result<(), ConfigError> {
        ensure(
            self.version == GloveCalibration::VERSION,
            file,
            "version",
            &format!("must be {}, found {}", GloveCalibration::VERSION, self.version),
        )?;
        ensure(!self.glove.trim().is_empty(), file, "glove", "must not be empty")?;
        self.left.validate(file, Side::Left)?;
        self.right.validate(file, Side::Right)
    }
}

/// Serde for `[f64; 20]` as a TOML array, refusing any other length.
mod hand_array {
    use super::HAND_DOF;
    use serde::{Deserialize, Deserializer, Serialize, Serializer, de::Error};

    pub fn serialize<S: Serializer>(values: &[f64; HAND_DOF], s: S) -> Result<S::Ok, S::Error> {
        values.as_slice().serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; HAND_DOF], D::Error> {
        let values = Vec::<f64>::deserialize(d)?;
        let len = values.len();
        values.try_into().map_err(|_| D::Error::custom(format!("expected {HAND_DOF} values, got {len}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A glove whose sensor `j` reads `(joint - offset_j) / gain_j` plus noise.
    struct HiddenGlove {
        gain: [f64; HAND_DOF],
        offset_rad: [f64; HAND_DOF],
        noise_rad: f64,
    }

    impl HiddenGlove {
        fn random(rng: &mut ChaCha8Rng) -> HiddenGlove {
            HiddenGlove {
                gain: std::array::from_fn(|_| rng.random_range(0.85..1.15)),
                offset_rad: std::array::from_fn(|_| rng.random_range(-0.1..0.1)),
                noise_rad: 0.002,
            }
        }

        fn sample(&self, rng: &mut ChaCha8Rng, joints: &[f64; HAND_DOF]) -> GloveSample {
            GloveSample {
                angles_rad: std::array::from_fn(|j| {
                    (joints[j] - self.offset_rad[j]) / self.gain[j] + rng.random_range(-self.noise_rad..self.noise_rad)
                }),
                confidence: [1.0; HAND_DOF],
                device_time_us: None,
            }
        }

        fn hold(&self, rng: &mut ChaCha8Rng, pose: CalibrationPose, n: usize) -> Vec<GloveSample> {
            (0..n).map(|_| self.sample(rng, &pose_targets(pose))).collect()
        }
    }

    #[test]
    fn pose_targets_are_within_limits_and_move_every_joint() {
        let limits = wuji_hand_limits();
        let poses = CalibrationPose::ALL.map(pose_targets);
        for j in 0..HAND_DOF {
            for p in &poses {
                assert!(limits[j].0 <= p[j] && p[j] <= limits[j].1, "joint {j}");
            }
            let values = poses.map(|p| p[j]);
            let range =
                values.iter().cloned().fold(f64::MIN, f64::max) - values.iter().cloned().fold(f64::MAX, f64::min);
            assert!(range >= 0.1, "joint {j} barely differs between poses");
        }
        assert_eq!(poses[0][0], limits[0].0, "flat thumb CMC sits on its lower limit");
        assert_eq!(poses[0][4], 0.0);
    }

    #[test]
    fn fit_recovers_a_hidden_linear_glove() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let glove = HiddenGlove::random(&mut rng);
        let map = fit_hand_map(
            Side::Right,
            &glove.hold(&mut rng, CalibrationPose::Flat, 60),
            &glove.hold(&mut rng, CalibrationPose::Fist, 60),
            &glove.hold(&mut rng, CalibrationPose::Spread, 60),
        )
        .unwrap();
        let limits = wuji_hand_limits();
        for _ in 0..50 {
            let q: [f64; HAND_DOF] = limits.map(|(lo, hi)| rng.random_range(lo..=hi));
            let got = map.apply(&glove.sample(&mut rng, &q), &limits);
            for j in 0..HAND_DOF {
                assert!((got[j] - q[j]).abs() < 0.02, "joint {j}: {} vs {}", got[j], q[j]);
            }
        }
    }

    #[test]
    fn dead_sensor_is_named() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let glove = HiddenGlove::random(&mut rng);
        let mut poses = CalibrationPose::ALL.map(|p| glove.hold(&mut rng, p, 10));
        for pose in &mut poses {
            for s in pose.iter_mut() {
                s.angles_rad[10] = 0.3; // middle finger PIP stuck
            }
        }
        let err = fit_hand_map(Side::Left, &poses[0], &poses[1], &poses[2]).unwrap_err();
        assert!(matches!(err, CalibrationError::SensorDidNotMove { .. }));
        assert!(err.to_string().contains("left_finger3_joint3"), "{err}");
    }

    #[test]
    fn missing_or_bad_samples_are_refused() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let glove = HiddenGlove::random(&mut rng);
        let flat = glove.hold(&mut rng, CalibrationPose::Flat, 5);
        let fist = glove.hold(&mut rng, CalibrationPose::Fist, 5);
        let err = fit_hand_map(Side::Right, &flat, &fist, &[]).unwrap_err();
        assert!(matches!(err, CalibrationError::NoSamples { pose: CalibrationPose::Spread }), "{err}");
        let mut bad = fist.clone();
        bad[2].angles_rad[0] = f64::NAN;
        let err = fit_hand_map(Side::Right, &flat, &bad, &flat).unwrap_err();
        assert!(err.to_string().contains("right_finger1_joint1") && err.to_string().contains("fist"), "{err}");
    }

    #[test]
    fn apply_clamps_and_never_returns_nan() {
        let limits = wuji_hand_limits();
        let map = HandMap::identity();
        let mut sample = GloveSample { angles_rad: [5.0; HAND_DOF], confidence: [1.0; HAND_DOF], device_time_us: None };
        sample.angles_rad[1] = -5.0;
        sample.angles_rad[2] = f64::NAN;
        sample.angles_rad[0] = f64::INFINITY;
        let q = map.apply(&sample, &limits);
        assert_eq!(q[3], limits[3].1);
        assert_eq!(q[1], limits[1].0);
        assert_eq!(q[2], 0.0);
        assert_eq!(q[0], limits[0].0, "open hand: thumb CMC at its lower limit");
    }

    fn calibration() -> GloveCalibration {
        let mut cal = GloveCalibration::identity("test");
        cal.left.gain[3] = 1.1;
        cal.right.offset_rad[19] = -0.05;
        cal
    }

    #[test]
    fn toml_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("gloves.toml");
        let cal = calibration();
        cal.save(&file).unwrap();
        assert_eq!(GloveCalibration::load(&file).unwrap(), cal);
    }

    fn parse(text: &str) -> Result<GloveCalibration, ConfigError> {
        crate::config::parse_toml(text, Path::new("gloves.toml"))
    }

    #[test]
    fn validation_names_the_field() {
        let good = crate::config::to_toml(&calibration()).unwrap();
        assert!(parse(&good).is_ok());

        let err = parse(&good.replace("version = 1", "version = 2")).unwrap_err().to_string();
        assert!(err.contains("`version`") && err.contains("must be 1"), "{err}");

        let mut zero = calibration();
        zero.right.gain[5] = 0.0;
        let err = parse(&crate::config::to_toml(&zero).unwrap()).unwrap_err().to_string();
        assert!(err.contains("right.gain[5]") && err.contains("right_finger2_joint2"), "{err}");

        let short = "version = 1\nglove = \"g\"\n[left]\ngain = [1.0]\noffset_rad = [0.0]\n";
        let err = parse(short).unwrap_err().to_string();
        assert!(err.contains("left.gain") && err.contains("expected 20 values, got 1"), "{err}");

        let unknown = format!("{good}\nextra = 3\n");
        assert!(parse(&unknown).unwrap_err().to_string().contains("extra"));
    }

    #[test]
    fn saving_an_invalid_calibration_fails_before_writing() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("gloves.toml");
        let mut cal = calibration();
        cal.left.offset_rad[0] = f64::NAN;
        assert!(matches!(cal.save(&file), Err(CalibrationError::File(_))));
        assert!(!file.exists());
    }

    #[test]
    fn shipped_sim_calibration_loads() {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("devices/calibration/sim_gloves.toml");
        let cal = GloveCalibration::load(&file).unwrap();
        assert_eq!(cal.version, GloveCalibration::VERSION);
    }
}
