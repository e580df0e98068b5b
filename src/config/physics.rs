//! The physics robot of a rig (`[robot] kind = "physics"`): the official Wuji hands on the rig's
//! arms in MuJoCo, over a table with a marker. Values a person would measure on the bench (marker
//! size, mass, friction; table height) are here with their defaults and sources.

use super::{ConfigError, MountPose, ensure, up_to, within};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The simulated robot in MuJoCo: position actuators track the command, the state comes from physics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhysicsRobotConfig {
    /// Official MuJoCo models of the two hands (relative to the rig file).
    pub hand_mjcf_left: PathBuf,
    pub hand_mjcf_right: PathBuf,
    /// Pose of each hand's palm frame on its arm's flange.
    pub hand_mount_left: MountPose,
    pub hand_mount_right: MountPose,
    /// Standard deviation of the joint encoders' noise (rad).
    #[serde(default = "default_noise_rad")]
    pub noise_rad: f64,
    /// Rate at which the robot reports its state (Hz).
    #[serde(default = "default_state_rate_hz")]
    pub state_rate_hz: f64,
    #[serde(default)]
    pub solver: SolverConfig,
    #[serde(default)]
    pub arm: ArmDynamicsConfig,
    #[serde(default)]
    pub table: TableConfig,
    #[serde(default)]
    pub marker: MarkerConfig,
    /// The rig's arm URDF (`kinematics.arm_urdf`), resolved when the rig file is loaded: the
    /// scene builds the arms' bodies from it.
    #[serde(skip)]
    pub arm_urdf: PathBuf,
}

fn default_noise_rad() -> f64 {
    0.0005
}

fn default_state_rate_hz() -> f64 {
    100.0
}

/// MuJoCo's integration settings. The official hand model asks for RK4 and 50 Newton iterations;
/// two hands, two arms and an object need the cheaper implicit-fast integrator at the same 2 ms step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SolverConfig {
    pub timestep_s: f64,
    pub iterations: u32,
    /// Ratio of frictional to normal constraint impedance (MuJoCo's `impratio`): above 1 it makes
    /// friction stiffer, so a held object creeps less in a grasp.
    pub impratio: f64,
    /// Iterations of MuJoCo's post-pass that removes the soft-contact model's slip (0 = off).
    /// Without it a pinched marker creeps out of a still grip, which a silicone fingertip does
    /// not do: most Transfer failures were the marker sliding out of the receiving pinch.
    pub noslip_iterations: u32,
}

impl Default for SolverConfig {
    fn default() -> Self {
        SolverConfig { timestep_s: 0.002, iterations: 20, impratio: 5.0, noslip_iterations: 5 }
    }
}

/// Masses and servo gains of the arms, which the kinematic URDF does not describe. The arms carry
/// gravity compensation, as a torque-controlled collaborative arm's controller does.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmDynamicsConfig {
    /// Mass of a link per metre of its length (kg/m), aluminium-tube arms of 1.5 to 2.5 kg a link.
    pub link_mass_kg_per_m: f64,
    /// Position gain of the shoulder and elbow joints and of the wrist joints (N m/rad).
    pub kp_shoulder_elbow: f64,
    pub kp_wrist: f64,
    /// Damping ratio of every arm servo (1 = critical).
    pub damping_ratio: f64,
}

impl Default for ArmDynamicsConfig {
    fn default() -> Self {
        ArmDynamicsConfig { link_mass_kg_per_m: 6.0, kp_shoulder_elbow: 400.0, kp_wrist: 60.0, damping_ratio: 1.0 }
    }
}

/// The table in front of the robot (robot world frame: +x forward, +z up, shoulders at z = 0).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TableConfig {
    pub top_z_m: f64,
    pub centre_xy_m: [f64; 2],
    pub half_size_xy_m: [f64; 2],
    /// Sliding friction of the table top (laminate on plastic, about 0.3 to 0.5).
    pub friction: f64,
}

impl Default for TableConfig {
    fn default() -> Self {
        TableConfig { top_z_m: -0.22, centre_xy_m: [0.55, 0.0], half_size_xy_m: [0.30, 0.60], friction: 0.4 }
    }
}

/// A whiteboard marker with its cap on: a capped cylinder of a real marker's size and mass.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MarkerConfig {
    /// Barrel length without the cap and barrel radius (m): 10 cm and 9.5 mm for a chisel-tip
    /// whiteboard marker.
    pub barrel_length_m: f64,
    pub barrel_radius_m: f64,
    /// The cap: 4.5 cm long, 10.5 mm radius, over the barrel's tip end.
    pub cap_length_m: f64,
    pub cap_radius_m: f64,
    /// Barrel and cap masses (kg): about 12 g and 4 g.
    pub barrel_mass_kg: f64,
    pub cap_mass_kg: f64,
    /// Sliding friction of the polypropylene barrel (against a silicone fingertip MuJoCo takes the
    /// larger of the two coefficients, the fingertip's 1.0).
    pub friction: f64,
    /// Torsional friction of the marker's contacts (m, MuJoCo's second friction coefficient):
    /// about the radius of a fingertip's contact patch times the sliding friction.
    pub torsional_friction_m: f64,
    /// Where the marker lies on the table (its centre, x and y in the world) before randomisation.
    pub rest_xy_m: [f64; 2],
    /// Seeded scene randomisation: the marker's centre moves up to this far in x and y (m), and
    /// its axis turns up to this far about the vertical (rad).
    pub spread_xy_m: f64,
    pub spread_yaw_rad: f64,
}

impl Default for MarkerConfig {
    fn default() -> Self {
        MarkerConfig {
            barrel_length_m: 0.10,
            barrel_radius_m: 0.0095,
            cap_length_m: 0.045,
            cap_radius_m: 0.0105,
            barrel_mass_kg: 0.012,
            cap_mass_kg: 0.004,
            friction: 0.5,
            torsional_friction_m: 0.005,
            rest_xy_m: [0.45, -0.25],
            spread_xy_m: 0.03,
            spread_yaw_rad: 0.35,
        }
    }
}

impl PhysicsRobotConfig {
    /// Resolve the model paths against the rig file's folder.
    pub(crate) fn paths_mut(&mut self) -> [&mut PathBuf; 2] {
        [&mut self.hand_mjcf_left, &mut self.hand_mjcf_right]
    }

    pub(crate) fn validate(&self, file: &Path) -> Result<(), ConfigError> {
        ensure(within(self.noise_rad, 0.0, 1.0), file, "robot.noise_rad", "must be in [0, 1]")?;
        let rate_ok = up_to(self.state_rate_hz, 10_000.0);
        ensure(rate_ok, file, "robot.state_rate_hz", "must be > 0 and at most 10000")?;
        let s = &self.solver;
        ensure(within(s.timestep_s, 1e-4, 0.01), file, "robot.solver.timestep_s", "must be in [0.0001, 0.01]")?;
        ensure((1..=200).contains(&s.iterations), file, "robot.solver.iterations", "must be in 1..=200")?;
        ensure(within(s.impratio, 1.0, 1000.0), file, "robot.solver.impratio", "must be in [1, 1000]")?;
        ensure(s.noslip_iterations <= 100, file, "robot.solver.noslip_iterations", "must be at most 100")?;
        let a = &self.arm;
        ensure(
            up_to(a.link_mass_kg_per_m, 100.0),
            file,
            "robot.arm.link_mass_kg_per_m",
            "must be > 0 and at most 100",
        )?;
        ensure(up_to(a.kp_shoulder_elbow, 1e5), file, "robot.arm.kp_shoulder_elbow", "must be > 0 and at most 1e5")?;
        ensure(up_to(a.kp_wrist, 1e5), file, "robot.arm.kp_wrist", "must be > 0 and at most 1e5")?;
        ensure(within(a.damping_ratio, 0.0, 10.0), file, "robot.arm.damping_ratio", "must be in [0, 10]")?;
        let t = &self.table;
        ensure(within(t.top_z_m, -2.0, 1.0), file, "robot.table.top_z_m", "must be in [-2, 1]")?;
        let half_ok = t.half_size_xy_m.iter().all(|h| up_to(*h, 5.0));
        ensure(half_ok, file, "robot.table.half_size_xy_m", "must be > 0 and at most 5")?;
        ensure(within(t.friction, 0.0, 5.0), file, "robot.table.friction", "must be in [0, 5]")?;
        let m = &self.marker;
        for (field, v, max) in [
            ("robot.marker.barrel_length_m", m.barrel_length_m, 1.0),
            ("robot.marker.barrel_radius_m", m.barrel_radius_m, 0.1),
            ("robot.marker.cap_length_m", m.cap_length_m, 1.0),
            ("robot.marker.cap_radius_m", m.cap_radius_m, 0.1),
            ("robot.marker.barrel_mass_kg", m.barrel_mass_kg, 10.0),
            ("robot.marker.cap_mass_kg", m.cap_mass_kg, 10.0),
        ] {
            ensure(up_to(v, max), file, field, &format!("must be > 0 and at most {max}"))?;
        }
        ensure(m.cap_radius_m > m.barrel_radius_m, file, "robot.marker.cap_radius_m", "must exceed the barrel radius")?;
        ensure(within(m.friction, 0.0, 5.0), file, "robot.marker.friction", "must be in [0, 5]")?;
        let torsion_ok = within(m.torsional_friction_m, 0.0, 0.05);
        ensure(torsion_ok, file, "robot.marker.torsional_friction_m", "must be in [0, 0.05]")?;
        ensure(within(m.spread_xy_m, 0.0, 0.2), file, "robot.marker.spread_xy_m", "must be in [0, 0.2]")?;
        ensure(within(m.spread_yaw_rad, 0.0, 3.2), file, "robot.marker.spread_yaw_rad", "must be in [0, 3.2]")?;
        let on_table = (0..2).all(|i| (m.rest_xy_m[i] - t.centre_xy_m[i]).abs() < t.half_size_xy_m[i]);
        ensure(on_table, file, "robot.marker.rest_xy_m", "must lie on the table")?;
        let finite = self.hand_mount_left.xyz_m.iter().chain(&self.hand_mount_left.rpy_rad).all(|v| v.is_finite())
            && self.hand_mount_right.xyz_m.iter().chain(&self.hand_mount_right.rpy_rad).all(|v| v.is_finite());
        ensure(finite, file, "robot.hand_mount_left/right", "must be finite")
    }
}
