//! Building the device set a rig file describes. Today every device kind has a simulated driver;
//! real drivers plug in here by `kind`.

use crate::config::{CameraSource, GlovesConfig, RigConfig, RobotConfig, TrackersConfig};
use crate::devices::slot::LatestSlot;
use crate::devices::{Camera, Gloves, Robot, WristTrackers};
use crate::layout::{Block, JointLimits, JointVector, Side};
use crate::sim::camera::{SceneState, SimCamera};
use crate::sim::operator::{SharedOperator, SimOperator};
use crate::sim::robot::{SharedRobot, SimRobot};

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
    /// Present when any device is simulated.
    pub sim: Option<SimHandles>,
}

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

/// Build the devices of `rig`, seeding every simulated one from `seed`.
pub fn build_devices(rig: &RigConfig, limits: &JointLimits, seed: u64, start_ns: u64) -> DeviceSet {
    let TrackersConfig::Sim { rate_hz: tracker_hz } = rig.trackers;
    let GlovesConfig::Sim { rate_hz: glove_hz } = rig.gloves;
    let operator = SharedOperator::new(SimOperator::new(rig.operator.clone(), seed, tracker_hz, glove_hz));
    let RobotConfig::Sim(robot_cfg) = &rig.robot;
    let start = start_posture(rig, limits);
    let robot = SharedRobot::new(SimRobot::new(robot_cfg.clone(), seed ^ 0x5EED, limits.clone(), start, start_ns));
    let scene = LatestSlot::default();
    scene.put(SceneState { robot_q: start, ..Default::default() });
    let cameras = rig
        .cameras
        .iter()
        .map(|c| {
            let CameraSource::Sim { view } = c.source;
            Box::new(SimCamera::new(&c.name, view, c.width, c.height, c.rate_hz, scene.clone())) as Box<dyn Camera>
        })
        .collect();
    DeviceSet {
        trackers: Box::new(operator.clone()),
        gloves: Box::new(operator.clone()),
        robot: Box::new(robot.clone()),
        cameras,
        sim: Some(SimHandles { operator, robot, scene }),
    }
}
