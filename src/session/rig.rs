//! Building the device set a rig file describes: simulated devices, or the real drivers of
//! [`crate::drivers`], chosen by each device's `kind`.

use crate::clock::Clock;
use crate::config::{CameraSource, GlovesConfig, RigConfig, RobotConfig, SimRobotConfig, TrackersConfig};
use crate::devices::slot::LatestSlot;
use crate::devices::{Camera, Gloves, Robot, WristTrackers};
use crate::drivers::glove_link::GloveLink;
use crate::drivers::glove_sink::SlotGloves;
use crate::drivers::link_auth::LinkKey;
use crate::drivers::robot_bridge::{BridgeClientConfig, BridgeRobot};
use crate::drivers::stats::StatsHandle;
use crate::drivers::v4l2_camera::{CaptureSpec, spawn_v4l2_camera};
use crate::layout::{Block, JointLimits, JointVector, Side};
use crate::sim::camera::{SceneState, SimCamera};
use crate::sim::operator::{SharedOperator, SimOperator};
use crate::sim::robot::{SharedRobot, SimRobot};
use anyhow::Context;
use std::sync::Arc;

/// Handles into the simulated devices, for fault injection and for drawing the scene.
#[derive(Clone)]
pub struct SimHandles {
    pub operator: SharedOperator,
    pub robot: SharedRobot,
    pub scene: LatestSlot<SceneState>,
}

/// Every device the control loop reads or drives.
pub struct DeviceSet {
    pub trackers: Box<dyn WristTrackers>,
    pub gloves: Box<dyn Gloves>,
    pub robot: Box<dyn Robot>,
    pub cameras: Vec<Box<dyn Camera>>,
    /// Present when the robot is simulated.
    pub sim: Option<SimHandles>,
    /// Health of every real driver, for `devices check` and the UI.
    pub status: Vec<DeviceStatus>,
    /// The way back to a UDP glove bridge (its calibration flow), when the gloves have one.
    pub glove_link: Option<GloveLink>,
}

/// One real device's name (as in the rig, e.g. `gloves.left`), whether the rig needs it, and its
/// driver's counters.
#[derive(Clone)]
pub struct DeviceStatus {
    pub name: String,
    pub required: bool,
    pub stats: StatsHandle,
}

/// Default rates of the simulated operator's streams when the other device of the pair is real.
const SIM_TRACKER_HZ: f64 = 90.0;
const SIM_GLOVE_HZ: f64 = 120.0;

/// The posture the simulated robot starts in: the rig's rest posture with open hands.
pub fn start_posture(rig: &RigConfig, limits: &JointLimits) -> JointVector {
    let mut q = JointVector::zeros();
    for side in Side::BOTH {
        let rest = match side {
            Side::Left => &rig.kinematics.rest_posture_left,
            Side::Right => &rig.kinematics.rest_posture_right,
        };
        q.set_block(Block::arm(side), rest);
        let flat = crate::retarget::glove::pose_targets(crate::retarget::glove::CalibrationPose::Flat);
        q.set_block(Block::hand(side), &flat);
    }
    limits.clamp(&mut q);
    q
}

/// The simulated robot of `rig` in posture `start` (`None` for a real one): the lag model, or the
/// robot in MuJoCo on the physics rig.
pub fn sim_robot(
    rig: &RigConfig,
    seed: u64,
    limits: &JointLimits,
    start: JointVector,
    now_ns: u64,
) -> anyhow::Result<Option<SimRobot>> {
    Ok(match &rig.robot {
        RobotConfig::Sim(c) => Some(SimRobot::new(c.clone(), seed, limits.clone(), start, now_ns)),
        RobotConfig::Physics(p) => {
            let mut world = crate::physics::PhysicsWorld::new(rig, p, &start, now_ns)
                .with_context(|| format!("building the physics scene of rig {}", rig.name))?;
            world.randomise_marker(seed);
            let servo = SimRobotConfig { lag_s: 0.05, noise_rad: p.noise_rad, state_rate_hz: p.state_rate_hz };
            Some(SimRobot::new(servo, seed, limits.clone(), start, now_ns).with_physics(world))
        }
        RobotConfig::Bridge { .. } => None,
    })
}

/// Build the devices of `rig`, seeding every simulated one from `seed` and stamping real samples
/// with `clock`. Real drivers start their threads here; a driver that cannot start (a port in use,
/// an address that does not resolve) is an error naming the device.
pub fn build_devices(
    rig: &RigConfig,
    limits: &JointLimits,
    seed: u64,
    clock: Arc<dyn Clock>,
) -> anyhow::Result<DeviceSet> {
    let start_ns = clock.now_ns();
    let tracker_hz = match rig.trackers {
        TrackersConfig::Sim { rate_hz } => rate_hz,
        _ => SIM_TRACKER_HZ,
    };
    let glove_hz = match rig.gloves {
        GlovesConfig::Sim { rate_hz } => rate_hz,
        _ => SIM_GLOVE_HZ,
    };
    let operator = SharedOperator::new(SimOperator::new(rig.operator.clone(), seed, tracker_hz, glove_hz));
    let mut status = Vec::new();
    let mut glove_link = None;
    let trackers: Box<dyn WristTrackers> = match &rig.trackers {
        TrackersConfig::Sim { .. } => Box::new(operator.clone()),
        TrackersConfig::Udp { bind, roles, one_euro, auth_key } => {
            let key = link_key(auth_key.as_deref(), "trackers.auth_key")?;
            let t = crate::drivers::udp_trackers::udp_trackers(bind, key, roles, *one_euro, clock.clone())
                .context("starting the UDP tracker receiver (trackers.bind)")?;
            status.push(DeviceStatus { name: "trackers.udp".into(), required: false, stats: t.socket.stats.clone() });
            for (name, required, stats) in &t.roles {
                status.push(DeviceStatus { name: name.clone(), required: *required, stats: stats.clone() });
            }
            Box::new(t)
        }
    };
    let gloves: Box<dyn Gloves> = match &rig.gloves {
        GlovesConfig::Sim { .. } => Box::new(operator.clone()),
        GlovesConfig::Serial { left, right } => {
            let g = crate::drivers::serial_glove::serial_gloves(left.clone(), right.clone(), clock.clone())
                .context("starting the serial glove readers (gloves.left/right)")?;
            for (name, d) in &g.drivers {
                status.push(DeviceStatus { name: name.clone(), required: true, stats: d.stats.clone() });
            }
            Box::new(g)
        }
        GlovesConfig::Udp { .. } | GlovesConfig::Wuji { .. } => {
            let mut g = udp_gloves_of(rig, clock.clone())?;
            for (name, d) in &g.drivers {
                status.push(DeviceStatus { name: name.clone(), required: true, stats: d.stats.clone() });
            }
            glove_link = g.link.take();
            Box::new(g)
        }
    };
    let start = start_posture(rig, limits);
    let scene = LatestSlot::default();
    scene.put(SceneState { robot_q: start, ..Default::default() });
    let (robot, sim): (Box<dyn Robot>, Option<SimHandles>) = match &rig.robot {
        RobotConfig::Sim(_) | RobotConfig::Physics(_) => {
            let robot = sim_robot(rig, seed ^ 0x5EED, limits, start, start_ns)?
                .ok_or_else(|| anyhow::anyhow!("rig {} has no simulated robot", rig.name))?;
            let robot = SharedRobot::new(robot);
            (Box::new(robot.clone()), Some(SimHandles { operator: operator.clone(), robot, scene: scene.clone() }))
        }
        RobotConfig::Bridge { addr, heartbeat_s, watchdog_s, auth_key } => {
            let key = link_key(auth_key.as_deref(), "robot.auth_key")?;
            let cfg =
                BridgeClientConfig { addr: addr.clone(), heartbeat_s: *heartbeat_s, watchdog_s: *watchdog_s, key };
            let r =
                BridgeRobot::connect(cfg, clock.clone()).context("starting the robot bridge client (robot.addr)")?;
            status.push(DeviceStatus {
                name: format!("robot.bridge ({addr})"),
                required: true,
                stats: r.thread.stats.clone(),
            });
            (Box::new(r), None)
        }
    };
    let mut cameras: Vec<Box<dyn Camera>> = Vec::new();
    for c in &rig.cameras {
        match &c.source {
            CameraSource::Sim { view } => {
                cameras.push(Box::new(SimCamera::new(&c.name, *view, c.width, c.height, c.rate_hz, scene.clone())));
            }
            CameraSource::V4l2(v) => {
                let spec = CaptureSpec {
                    name: c.name.clone(),
                    config: v.clone(),
                    out_width: c.width,
                    out_height: c.height,
                    rate_hz: c.rate_hz,
                };
                let cam = spawn_v4l2_camera(spec, clock.clone())
                    .with_context(|| format!("starting the V4L2 capture of camera {}", c.name))?;
                let name = format!("camera.{} ({})", c.name, v.device);
                status.push(DeviceStatus { name, required: v.required, stats: cam.driver.stats.clone() });
                cameras.push(Box::new(cam));
            }
        }
    }
    Ok(DeviceSet { trackers, gloves, robot, cameras, sim, status, glove_link })
}

/// The UDP glove receiver of a rig whose gloves arrive over UDP (`udp`, `wuji`).
pub(crate) fn udp_gloves_of(rig: &RigConfig, clock: Arc<dyn Clock>) -> anyhow::Result<SlotGloves> {
    let (bind, key) = rig.gloves.udp_link().ok_or_else(|| anyhow::anyhow!("gloves.kind is not udp or wuji"))?;
    let key = link_key(key, "gloves.auth_key")?;
    crate::drivers::udp_glove::udp_gloves(bind, key, clock).context("starting the UDP glove receiver (gloves.bind)")
}

/// The link key at `path` (a rig field named `field`), if the rig keys that link.
fn link_key(path: Option<&std::path::Path>, field: &str) -> anyhow::Result<Option<LinkKey>> {
    path.map(|p| LinkKey::load(p).with_context(|| format!("loading {field}"))).transpose()
}
