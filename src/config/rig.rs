//! The rig description: which devices feed the station, their kinematics and calibrations.
//! `devices/sim.toml` is the default rig; a real rig names its drivers the same way.

use super::{ConfigError, MountPose, Validate, ensure, up_to, within};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A whole rig. Relative paths inside are resolved against the rig file's folder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigConfig {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// Which station this is, recorded into every episode so merged datasets keep their source
    /// apart (default: the rig's name; give each physical station its own).
    #[serde(default)]
    pub station_id: String,
    pub kinematics: KinematicsConfig,
    pub calibration: CalibrationConfig,
    pub robot: RobotConfig,
    pub trackers: TrackersConfig,
    pub gloves: GlovesConfig,
    pub cameras: Vec<CameraConfig>,
    #[serde(default)]
    pub operator: SimOperatorConfig,
    #[serde(default)]
    pub policy: PolicyEndpointConfig,
}

/// Kinematic descriptions of the arms and hands.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KinematicsConfig {
    /// URDF of one 7-DoF arm, base link to wrist flange.
    pub arm_urdf: PathBuf,
    /// URDF of one 20-DoF hand (right hand; the left is its mirror image).
    pub hand_urdf: PathBuf,
    /// Pose of each arm's base in the robot world frame.
    pub arm_base_left: MountPose,
    pub arm_base_right: MountPose,
    /// Posture the arm's IK null-space pulls towards (radians, 7 values per arm).
    pub rest_posture_left: Vec<f64>,
    pub rest_posture_right: Vec<f64>,
    #[serde(default)]
    pub ik: IkConfig,
}

/// Damped least-squares IK tuning.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IkConfig {
    /// Damping lambda of the pseudo-inverse; larger is steadier near singularities, less exact.
    pub damping: f64,
    pub max_iterations: usize,
    /// Stop when position error (m) and rotation error (rad) are both under these.
    pub tolerance_m: f64,
    pub tolerance_rad: f64,
    /// Gain of the null-space pull towards the rest posture.
    pub null_space_gain: f64,
    /// How much a metre of position error weighs against a radian of rotation error.
    pub rotation_weight_m_per_rad: f64,
}

impl Default for IkConfig {
    fn default() -> Self {
        IkConfig {
            damping: 0.02,
            max_iterations: 12,
            tolerance_m: 2e-4,
            tolerance_rad: 2e-3,
            null_space_gain: 0.1,
            rotation_weight_m_per_rad: 0.15,
        }
    }
}

/// Where glove calibrations live.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationConfig {
    /// Per-joint glove maps for both hands, written by the calibration flow.
    pub gloves: PathBuf,
}

/// The robot driver.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum RobotConfig {
    Sim(SimRobotConfig),
    /// The simulated robot in MuJoCo, with the official Wuji hands, a table and a marker.
    Physics(Box<super::PhysicsRobotConfig>),
    /// A robot behind the UDP bridge protocol (devices/PROTOCOLS.md, "Robot bridge").
    Bridge {
        /// Endpoint address, `host:port`.
        addr: String,
        /// Longest time between two datagrams to the endpoint (s); a heartbeat fills the silence.
        #[serde(default = "default_heartbeat_s")]
        heartbeat_s: f64,
        /// No state for this long (s) and the client reports the link down and its state stale.
        #[serde(default = "default_watchdog_s")]
        watchdog_s: f64,
        /// Shared key of the link (devices/PROTOCOLS.md, "Authenticated datagrams"), relative to
        /// the rig file; needed for an endpoint off this machine.
        #[serde(default)]
        auth_key: Option<PathBuf>,
    },
}

fn default_heartbeat_s() -> f64 {
    0.1
}

fn default_watchdog_s() -> f64 {
    0.2
}

/// One serial port.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SerialPortConfig {
    /// Device path, e.g. `/dev/serial/by-id/usb-...` (a stable name survives re-plugging).
    pub path: PathBuf,
    pub baud: u32,
}

/// Which tracker (by serial number) plays which role.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackerRoleConfig {
    pub serial: String,
    pub role: TrackerRole,
    /// Pose of the wrist in the tracker's frame (`tracker_from_wrist`).
    #[serde(default)]
    pub mounting_offset: MountPose,
    /// `devices check` fails when a required tracker is absent.
    #[serde(default = "yes")]
    pub required: bool,
}

fn yes() -> bool {
    true
}

/// The role a tracker is bound to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackerRole {
    LeftWrist,
    RightWrist,
    ChestReference,
}

/// One-Euro filter parameters (Casiez et al. 2012).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OneEuroConfig {
    /// Cutoff at rest (Hz): lower removes more jitter.
    pub min_cutoff: f64,
    /// How fast the cutoff rises with speed: higher removes more lag.
    pub beta: f64,
    /// Cutoff of the derivative estimate (Hz).
    pub d_cutoff: f64,
}

impl Default for OneEuroConfig {
    fn default() -> Self {
        OneEuroConfig { min_cutoff: 1.0, beta: 0.5, d_cutoff: 1.0 }
    }
}

/// The simulated robot: first-order tracking with lag, measurement noise and hard limits.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimRobotConfig {
    /// Time constant of the position servo (s).
    pub lag_s: f64,
    /// Standard deviation of measurement noise (rad).
    pub noise_rad: f64,
    /// Rate at which the robot reports its state (Hz).
    pub state_rate_hz: f64,
}

/// Wrist trackers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum TrackersConfig {
    Sim {
        rate_hz: f64,
    },
    /// Poses from a tracking bridge as UDP datagrams (devices/PROTOCOLS.md, "Tracker datagrams").
    Udp {
        /// Local address to listen on, `host:port`.
        bind: String,
        roles: Vec<TrackerRoleConfig>,
        #[serde(default)]
        one_euro: OneEuroConfig,
        /// Shared key of the link, relative to the rig file; needed to bind off loopback.
        #[serde(default)]
        auth_key: Option<PathBuf>,
    },
}

/// Data gloves.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum GlovesConfig {
    Sim {
        rate_hz: f64,
    },
    /// One serial port per hand carrying glove frames (devices/PROTOCOLS.md, "Glove frames").
    Serial {
        left: SerialPortConfig,
        right: SerialPortConfig,
    },
    /// Glove frames as UDP datagrams, both hands on one port; the frame says which hand.
    Udp {
        /// Local address to listen on, `host:port`.
        bind: String,
        /// Shared key of the link, relative to the rig file; needed to bind off loopback.
        #[serde(default)]
        auth_key: Option<PathBuf>,
    },
    /// Wuji Gloves through devices/bridges/wuji_glove_udp_bridge.py: the UDP link above, whose
    /// bridge also reports the gloves (serial, firmware, alerts) and runs the SDK's own glove
    /// calibration when `dexloop calibrate` or the console asks.
    Wuji {
        bind: String,
        #[serde(default)]
        auth_key: Option<PathBuf>,
    },
}

impl GlovesConfig {
    /// The UDP link's address and key, for the kinds that listen on one.
    pub fn udp_link(&self) -> Option<(&str, Option<&std::path::Path>)> {
        match self {
            GlovesConfig::Udp { bind, auth_key } | GlovesConfig::Wuji { bind, auth_key } => {
                Some((bind, auth_key.as_deref()))
            }
            GlovesConfig::Sim { .. } | GlovesConfig::Serial { .. } => None,
        }
    }
}

/// One camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Stream name; also the suffix of the policy observation key.
    pub name: String,
    pub source: CameraSource,
    pub width: u32,
    pub height: u32,
    pub rate_hz: f64,
}

/// Where a camera's frames come from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum CameraSource {
    /// Rendered from the simulated scene, looking from `view`.
    Sim { view: SimCameraView },
    /// A USB (UVC) camera through V4L2; the frames are cropped and resized to `width` x `height`.
    V4l2(V4l2CameraConfig),
}

/// A V4L2 capture device.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct V4l2CameraConfig {
    /// Stable id: a `/dev/v4l/by-id/...` (or `by-path`) link, or just the name inside
    /// `/dev/v4l/by-id/`. `/dev/videoN` numbers change across reboots and re-plugs.
    pub device: String,
    /// Capture size asked of the camera before cropping and resizing.
    pub capture_width: u32,
    pub capture_height: u32,
    #[serde(default = "default_v4l2_format")]
    pub format: V4l2PixelFormat,
    /// No frame for this long: the stream is reported stalled and re-opened.
    #[serde(default = "default_stall_timeout_s")]
    pub stall_timeout_s: f64,
    /// `devices check` fails when a required camera is missing.
    #[serde(default = "yes")]
    pub required: bool,
}

/// The pixel format asked of a V4L2 camera.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum V4l2PixelFormat {
    /// Motion JPEG: what UVC cameras send at full rate at 640x480 and above.
    Mjpeg,
    /// Uncompressed YUYV 4:2:2.
    Yuyv,
}

fn default_v4l2_format() -> V4l2PixelFormat {
    V4l2PixelFormat::Mjpeg
}

fn default_stall_timeout_s() -> f64 {
    0.5
}

/// Viewpoint of a simulated camera.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SimCameraView {
    Head,
    WristLeft,
    WristRight,
}

/// The simulated operator: seeded, human-like motion.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimOperatorConfig {
    /// Amplitude of physiological tremor on finger joints (rad) and wrist position (m).
    pub tremor_rad: f64,
    pub tremor_m: f64,
    /// Tremor frequency (Hz); physiological tremor sits around 8-12 Hz.
    pub tremor_hz: f64,
    /// Mean number of spontaneous tracker dropouts per minute (0 disables them).
    pub dropouts_per_min: f64,
    /// Mean length of a spontaneous dropout (s).
    pub dropout_mean_s: f64,
    /// Peak speed at which the operator moves the wrist (m/s).
    pub wrist_speed_m_per_s: f64,
    /// Hidden per-sensor glove gain and offset spread that calibration must recover.
    pub glove_gain_spread: f64,
    pub glove_offset_spread_rad: f64,
    /// Glove sensor noise (rad).
    pub glove_noise_rad: f64,
    /// Serial number of the simulated glove pair; seeds its hidden sensor model.
    pub glove_serial: u64,
    /// How the operator picks up the marker on the physics rig.
    pub grasp: GraspSkillConfig,
}

/// The simulated operator's pinch of a marker lying on the table (physics rig): where they aim
/// the marker in their hand, how they shape the hand, and how far a demonstration strays.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GraspSkillConfig {
    /// Where the marker's centre sits in the robot's flange frame at the pinch (m): ahead of the
    /// palm, under it, between the thumb and the finger pads (found on the official hand model).
    pub grasp_point_in_flange_m: [f64; 3],
    /// Hand shape as blends from the flat hand to the fist: the thumb on approach and at the
    /// pinch, the index and middle fingers on approach and at the pinch, and the ring and little
    /// fingers throughout (curled out of the way, as a person pinching a pen holds them).
    pub thumb_closure: f64,
    pub thumb_pinch_closure: f64,
    pub approach_closure: f64,
    pub pinch_closure: f64,
    pub outer_closure: f64,
    /// The index and middle fingers when taking the marker from the other hand in the air.
    pub receive_closure: f64,
    /// Nose-down pitch of the robot's flange at the pinch (rad; 0 = level).
    pub pitch_rad: f64,
    /// 1 = the operator's usual steadiness; errors scale with (1.5 - skill). At skill 1 the
    /// defaults below come to a teleoperator's usual misses through a headset's view: 1 cm of aim,
    /// 4 degrees of heading, 0.05 of closing.
    pub skill: f64,
    /// Aim error at skill 1 (m, standard deviation per axis in the table plane; half that in height).
    pub aim_error_m: f64,
    /// Heading error at skill 1 (rad, standard deviation).
    pub heading_error_rad: f64,
    /// Spread of the closing level at skill 1 (blend units, standard deviation).
    pub closure_error: f64,
    /// Where the operator carries a held marker for the other hand to take it (m, robot world:
    /// between the arms, 14 cm above the table).
    pub handover_point_m: [f64; 3],
    /// Tries at most: after a lift that left the marker on the table the operator tries again
    /// from where it now lies (1 = a single try).
    pub attempts: u32,
}

impl Default for GraspSkillConfig {
    fn default() -> Self {
        GraspSkillConfig {
            grasp_point_in_flange_m: [0.14, 0.01, -0.03],
            thumb_closure: 0.6,
            thumb_pinch_closure: 0.7,
            approach_closure: 0.2,
            pinch_closure: 0.66,
            outer_closure: 0.66,
            receive_closure: 0.6,
            pitch_rad: 0.2,
            skill: 1.0,
            aim_error_m: 0.02,
            heading_error_rad: 0.15,
            closure_error: 0.1,
            handover_point_m: [0.45, -0.02, -0.07],
            attempts: 1,
        }
    }
}

impl Default for SimOperatorConfig {
    fn default() -> Self {
        SimOperatorConfig {
            tremor_rad: 0.004,
            tremor_m: 0.0005,
            tremor_hz: 9.0,
            dropouts_per_min: 0.0,
            dropout_mean_s: 0.4,
            wrist_speed_m_per_s: 0.15,
            glove_gain_spread: 0.15,
            glove_offset_spread_rad: 0.1,
            glove_noise_rad: 0.002,
            glove_serial: 1,
            grasp: GraspSkillConfig::default(),
        }
    }
}

/// The policy server the station talks to, and how observations are keyed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyEndpointConfig {
    pub url: String,
    /// Sent as `Authorization: Api-Key <key>` when set.
    pub api_key: Option<String>,
    /// Observation key of each camera, by camera name.
    pub image_keys: Vec<(String, String)>,
    pub state_key: String,
    pub prompt_key: String,
    /// Largest websocket frame and message accepted from the server (bytes). A header announcing
    /// more ends the connection with a fault before anything is allocated for it.
    pub max_message_bytes: usize,
}

/// Default websocket frame and message bound: three 224x224 RGB images are 0.45 MB, a chunk with
/// its RL token a few KB; 16 MiB leaves room for larger cameras and stays far from exhausting memory.
pub(crate) const DEFAULT_MAX_MESSAGE_BYTES: usize = 16 << 20;

impl Default for PolicyEndpointConfig {
    fn default() -> Self {
        PolicyEndpointConfig {
            url: "ws://127.0.0.1:8000/".into(),
            api_key: None,
            image_keys: vec![
                ("head".into(), "observation/images/head".into()),
                ("wrist_left".into(), "observation/images/wrist_left".into()),
                ("wrist_right".into(), "observation/images/wrist_right".into()),
            ],
            state_key: "observation/state".into(),
            prompt_key: "prompt".into(),
            max_message_bytes: DEFAULT_MAX_MESSAGE_BYTES,
        }
    }
}

impl RigConfig {
    /// The robot is simulated in MuJoCo.
    pub fn is_physics(&self) -> bool {
        matches!(self.robot, RobotConfig::Physics(_))
    }

    /// Load a rig file; relative paths inside it are made relative to its folder.
    pub fn load(file: &Path) -> Result<(RigConfig, PathBuf), ConfigError> {
        let mut rig: RigConfig = super::load_toml(file)?;
        let dir = file.parent().map(Path::to_path_buf).unwrap_or_default();
        for key in rig.auth_keys_mut() {
            *key = dir.join(&*key);
        }
        if let RobotConfig::Physics(p) = &mut rig.robot {
            for path in p.paths_mut() {
                *path = dir.join(&*path);
            }
            p.arm_urdf = dir.join(&rig.kinematics.arm_urdf);
        }
        Ok((rig, dir))
    }

    /// The link key paths, to resolve against the rig file's folder.
    fn auth_keys_mut(&mut self) -> impl Iterator<Item = &mut PathBuf> {
        let robot = match &mut self.robot {
            RobotConfig::Bridge { auth_key, .. } => auth_key.as_mut(),
            RobotConfig::Sim(_) | RobotConfig::Physics(_) => None,
        };
        let trackers = match &mut self.trackers {
            TrackersConfig::Udp { auth_key, .. } => auth_key.as_mut(),
            TrackersConfig::Sim { .. } => None,
        };
        let gloves = match &mut self.gloves {
            GlovesConfig::Udp { auth_key, .. } | GlovesConfig::Wuji { auth_key, .. } => auth_key.as_mut(),
            _ => None,
        };
        [robot, trackers, gloves].into_iter().flatten()
    }
}

/// `host:port` with a numeric port (the host is resolved when the driver starts).
fn socket_addr(s: &str) -> bool {
    match s.rsplit_once(':') {
        Some((host, port)) => !host.is_empty() && port.parse::<u16>().is_ok(),
        None => false,
    }
}

/// A link that leaves this machine must be keyed: `addr` is loopback, or `key` is set.
fn keyed_off_loopback(addr: &str, key: &Option<PathBuf>) -> bool {
    key.is_some() || loopback(addr)
}

/// `addr`'s host is a loopback address or `localhost`.
pub(crate) fn loopback(addr: &str) -> bool {
    let host = addr.rsplit_once(':').map_or(addr, |(h, _)| h).trim_start_matches('[').trim_end_matches(']');
    host == "localhost" || host.parse::<std::net::IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

const UNKEYED: &str = "is off this machine, so the link needs an auth_key (devices/PROTOCOLS.md, \
    \"Authenticated datagrams\"); bind 127.0.0.1 to keep it local";

/// The fastest device stream the station reads (Hz).
const MAX_DEVICE_RATE_HZ: f64 = 10_000.0;
/// The largest image side a camera may produce for the policy, and capture (pixels).
const MAX_IMAGE_SIDE: u32 = 4096;
const MAX_CAPTURE_SIDE: u32 = 8192;

impl Validate for RigConfig {
    fn validate(&self, file: &Path) -> Result<(), ConfigError> {
        ensure(!self.name.trim().is_empty(), file, "name", "must not be empty")?;
        let k = &self.kinematics;
        ensure(k.rest_posture_left.len() == 7, file, "kinematics.rest_posture_left", "needs 7 values")?;
        ensure(k.rest_posture_right.len() == 7, file, "kinematics.rest_posture_right", "needs 7 values")?;
        ensure(up_to(k.ik.damping, 10.0), file, "kinematics.ik.damping", "must be > 0 and at most 10")?;
        // The solver runs inside the 30 Hz tick: its work must stay bounded.
        ensure((1..=1000).contains(&k.ik.max_iterations), file, "kinematics.ik.max_iterations", "must be in 1..=1000")?;
        ensure(up_to(k.ik.tolerance_m, 0.1), file, "kinematics.ik.tolerance_m", "must be > 0 and at most 0.1")?;
        ensure(up_to(k.ik.tolerance_rad, 0.5), file, "kinematics.ik.tolerance_rad", "must be > 0 and at most 0.5")?;
        ensure(within(k.ik.null_space_gain, 0.0, 10.0), file, "kinematics.ik.null_space_gain", "must be in [0, 10]")?;
        let w = k.ik.rotation_weight_m_per_rad;
        ensure(up_to(w, 10.0), file, "kinematics.ik.rotation_weight_m_per_rad", "must be > 0 and at most 10")?;
        match &self.robot {
            RobotConfig::Sim(r) => {
                ensure(up_to(r.lag_s, 10.0), file, "robot.lag_s", "must be > 0 and at most 10")?;
                ensure(within(r.noise_rad, 0.0, 1.0), file, "robot.noise_rad", "must be in [0, 1]")?;
                let rate_ok = up_to(r.state_rate_hz, MAX_DEVICE_RATE_HZ);
                ensure(rate_ok, file, "robot.state_rate_hz", "must be > 0 and at most 10000")?;
            }
            RobotConfig::Physics(p) => p.validate(file)?,
            RobotConfig::Bridge { addr, heartbeat_s, watchdog_s, auth_key } => {
                ensure(socket_addr(addr), file, "robot.addr", "must be host:port")?;
                ensure(keyed_off_loopback(addr, auth_key), file, "robot.addr", UNKEYED)?;
                ensure(up_to(*heartbeat_s, 60.0), file, "robot.heartbeat_s", "must be > 0 and at most 60")?;
                ensure(up_to(*watchdog_s, 60.0), file, "robot.watchdog_s", "must be > 0 and at most 60")?;
                ensure(watchdog_s > heartbeat_s, file, "robot.watchdog_s", "must be longer than robot.heartbeat_s")?;
            }
        }
        match &self.trackers {
            TrackersConfig::Sim { rate_hz } => {
                ensure(up_to(*rate_hz, MAX_DEVICE_RATE_HZ), file, "trackers.rate_hz", "must be > 0 and at most 10000")?
            }
            TrackersConfig::Udp { bind, roles, one_euro, auth_key } => {
                ensure(socket_addr(bind), file, "trackers.bind", "must be host:port")?;
                ensure(keyed_off_loopback(bind, auth_key), file, "trackers.bind", UNKEYED)?;
                let mut serials = std::collections::BTreeSet::new();
                let mut seen = std::collections::BTreeSet::new();
                for (i, r) in roles.iter().enumerate() {
                    let field = format!("trackers.roles[{i}]");
                    ensure(!r.serial.trim().is_empty(), file, &format!("{field}.serial"), "must not be empty")?;
                    ensure(serials.insert(r.serial.clone()), file, &format!("{field}.serial"), "duplicate serial")?;
                    ensure(seen.insert(format!("{:?}", r.role)), file, &format!("{field}.role"), "duplicate role")?;
                }
                for side in [TrackerRole::LeftWrist, TrackerRole::RightWrist] {
                    ensure(
                        roles.iter().any(|r| r.role == side),
                        file,
                        "trackers.roles",
                        "needs a left_wrist and a right_wrist tracker",
                    )?;
                }
                let e = one_euro;
                ensure(
                    up_to(e.min_cutoff, 1000.0),
                    file,
                    "trackers.one_euro.min_cutoff",
                    "must be > 0 and at most 1000 Hz",
                )?;
                ensure(within(e.beta, 0.0, 1000.0), file, "trackers.one_euro.beta", "must be in [0, 1000]")?;
                ensure(
                    up_to(e.d_cutoff, 1000.0),
                    file,
                    "trackers.one_euro.d_cutoff",
                    "must be > 0 and at most 1000 Hz",
                )?;
            }
        }
        match &self.gloves {
            GlovesConfig::Sim { rate_hz } => {
                ensure(up_to(*rate_hz, MAX_DEVICE_RATE_HZ), file, "gloves.rate_hz", "must be > 0 and at most 10000")?
            }
            GlovesConfig::Serial { left, right } => {
                for (name, p) in [("left", left), ("right", right)] {
                    let path = p.path.to_string_lossy();
                    ensure(!path.trim().is_empty(), file, &format!("gloves.{name}.path"), "must not be empty")?;
                    let baud_ok = (1..=12_000_000).contains(&p.baud);
                    ensure(baud_ok, file, &format!("gloves.{name}.baud"), "must be in 1..=12000000")?;
                }
                ensure(left.path != right.path, file, "gloves.right.path", "must differ from gloves.left.path")?;
            }
            GlovesConfig::Udp { bind, auth_key } | GlovesConfig::Wuji { bind, auth_key } => {
                ensure(socket_addr(bind), file, "gloves.bind", "must be host:port")?;
                ensure(keyed_off_loopback(bind, auth_key), file, "gloves.bind", UNKEYED)?;
            }
        }
        let mut names = std::collections::BTreeSet::new();
        for (i, c) in self.cameras.iter().enumerate() {
            let field = format!("cameras[{i}]");
            ensure(names.insert(c.name.clone()), file, &format!("{field}.name"), "duplicate camera name")?;
            let side_ok = |v: u32| (1..=MAX_IMAGE_SIDE).contains(&v);
            ensure(side_ok(c.width), file, &format!("{field}.width"), "must be in 1..=4096")?;
            ensure(side_ok(c.height), file, &format!("{field}.height"), "must be in 1..=4096")?;
            ensure(up_to(c.rate_hz, 1000.0), file, &format!("{field}.rate_hz"), "must be > 0 and at most 1000")?;
            if let CameraSource::V4l2(v) = &c.source {
                ensure(!v.device.trim().is_empty(), file, &format!("{field}.source.device"), "must not be empty")?;
                let capture_ok = |v: u32| (1..=MAX_CAPTURE_SIDE).contains(&v);
                let (cw, ch) = (v.capture_width, v.capture_height);
                ensure(capture_ok(cw), file, &format!("{field}.source.capture_width"), "must be in 1..=8192")?;
                ensure(capture_ok(ch), file, &format!("{field}.source.capture_height"), "must be in 1..=8192")?;
                let stall_ok = up_to(v.stall_timeout_s, 60.0);
                ensure(stall_ok, file, &format!("{field}.source.stall_timeout_s"), "must be > 0 and at most 60")?;
            }
        }
        let o = &self.operator;
        ensure(within(o.dropouts_per_min, 0.0, 600.0), file, "operator.dropouts_per_min", "must be in [0, 600]")?;
        ensure(up_to(o.tremor_hz, 100.0), file, "operator.tremor_hz", "must be > 0 and at most 100")?;
        ensure(within(o.tremor_rad, 0.0, 0.5), file, "operator.tremor_rad", "must be in [0, 0.5]")?;
        ensure(within(o.tremor_m, 0.0, 0.1), file, "operator.tremor_m", "must be in [0, 0.1]")?;
        ensure(up_to(o.dropout_mean_s, 60.0), file, "operator.dropout_mean_s", "must be > 0 and at most 60")?;
        ensure(up_to(o.wrist_speed_m_per_s, 10.0), file, "operator.wrist_speed_m_per_s", "must be > 0 and at most 10")?;
        ensure(within(o.glove_gain_spread, 0.0, 1.0), file, "operator.glove_gain_spread", "must be in [0, 1]")?;
        let spread = o.glove_offset_spread_rad;
        ensure(within(spread, 0.0, 1.0), file, "operator.glove_offset_spread_rad", "must be in [0, 1]")?;
        ensure(within(o.glove_noise_rad, 0.0, 0.5), file, "operator.glove_noise_rad", "must be in [0, 0.5]")?;
        ensure(within(o.grasp.skill, 0.0, 1.5), file, "operator.grasp.skill", "must be in [0, 1.5]")?;
        ensure((1..=10).contains(&o.grasp.attempts), file, "operator.grasp.attempts", "must be in 1..=10")?;
        ensure(
            self.policy.url.starts_with("ws://") || self.policy.url.starts_with("wss://"),
            file,
            "policy.url",
            "must start with ws:// or wss://",
        )?;
        ensure(
            (64 << 10..=1 << 30).contains(&self.policy.max_message_bytes),
            file,
            "policy.max_message_bytes",
            "must be between 65536 and 1073741824",
        )?;
        Ok(())
    }
}
