//! One MuJoCo world of the physics rig: the compiled scene, its state, the map from the station's
//! 54-D joint vector to actuators and joints, and what a judge reads (the marker's pose, contacts).
//!
//! Time is the caller's: [`PhysicsWorld::step_to`] integrates whole physics steps up to a session
//! clock reading, so a headless run replays exactly.

use super::marker_task::{BodyPose, MarkerContacts, MarkerObservation};
use super::scene::{self, HAND_CONTYPE, MARKER_BODY, MARKER_JOINT, SceneError, SceneInputs, TABLE_GEOM};
use crate::config::{PhysicsRobotConfig, RigConfig};
use crate::layout::{Block, JOINT_DIM, JointVector, Side, arm_joint_name, hand_joint_name};
use mujoco_rs::prelude::*;
use nalgebra::{Point3, UnitQuaternion, Vector3};
use std::sync::Arc;

/// Why a physics world could not be made.
#[derive(Debug, thiserror::Error)]
pub enum PhysicsError {
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error("MuJoCo refused the scene: {0}")]
    Compile(String),
    #[error("the scene has no {0}")]
    Missing(String),
}

/// Keeps the marker's draw apart from other users of a run's seed.
const MARKER_SEED_STREAM: u64 = 0x4D41_524B_4552;

/// How long a new or re-placed scene settles (s of physics, before the clock starts).
const SETTLE_S: f64 = 1.5;

/// One cylinder of the marker in its body frame.
#[derive(Clone, Copy, Debug)]
struct MarkerPart {
    centre_z_m: f64,
    half_length_m: f64,
    radius_m: f64,
}

/// What a camera drawing the scene needs of it (world frame, m): the marker's barrel and cap as
/// segments with their radii, and the table top's corners.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneGeometry {
    pub marker_barrel: (Point3<f64>, Point3<f64>, f64),
    pub marker_cap: (Point3<f64>, Point3<f64>, f64),
    pub table_corners: [Point3<f64>; 4],
}

/// The compiled scene and its state.
pub struct PhysicsWorld {
    model: Arc<MjModel>,
    data: MjData<Arc<MjModel>>,
    /// `qpos` address and actuator id of each of the 54 joints, in layout order.
    qpos_addr: [usize; JOINT_DIM],
    actuator: [usize; JOINT_DIM],
    marker_body: usize,
    marker_qpos: usize,
    /// Body id -> which hand it belongs to, for contacts.
    body_hand: Vec<Option<Side>>,
    support_geoms: Vec<usize>,
    timestep_ns: u64,
    /// Randomisation spread of the marker: (xy in m, yaw in rad).
    marker_spread: (f64, f64),
    /// The marker's barrel and cap, along its body z.
    marker_parts: [MarkerPart; 2],
    /// The table top: height, centre and half size (m).
    table_top: (f64, [f64; 2], [f64; 2]),
    /// Whole steps taken since the world was made.
    steps: u64,
    start_ns: u64,
}

impl PhysicsWorld {
    /// Build the scene of `config` (paths resolved, as [`RigConfig::load`] leaves them) on the
    /// arm mounts of `rig`, in the posture `q`, its clock starting at `now_ns`.
    pub fn new(
        rig: &RigConfig,
        config: &PhysicsRobotConfig,
        q: &JointVector,
        now_ns: u64,
    ) -> Result<PhysicsWorld, PhysicsError> {
        let arm = crate::retarget::urdf::UrdfModel::load(&config.arm_urdf).map_err(SceneError::Arm)?;
        let inputs = SceneInputs {
            config,
            arm: &arm,
            arm_base_left: rig.kinematics.arm_base_left,
            arm_base_right: rig.kinematics.arm_base_right,
        };
        let xml = scene::scene_mjcf(&inputs)?;
        let mut model = MjModel::from_xml_string(&xml).map_err(|e| PhysicsError::Compile(e.to_string()))?;
        let name_id = |model: &MjModel, kind: MjtObjBase, name: &str| {
            model.name_to_id(kind, name).ok_or_else(|| PhysicsError::Missing(name.to_string()))
        };
        let mut qpos_addr = [0; JOINT_DIM];
        let mut actuator = [0; JOINT_DIM];
        for block in Block::ALL {
            for (k, i) in block.joint_range().enumerate() {
                let name =
                    if block.is_hand() { hand_joint_name(block.side(), k) } else { arm_joint_name(block.side(), k) };
                let joint = name_id(&model, MjtObjBase::mjOBJ_JOINT, &name)?;
                qpos_addr[i] = model.jnt_qposadr()[joint] as usize;
                actuator[i] = name_id(&model, MjtObjBase::mjOBJ_ACTUATOR, &format!("{name}_actuator"))?;
            }
        }
        let marker_body = name_id(&model, MjtObjBase::mjOBJ_BODY, MARKER_BODY)?;
        let marker_joint = name_id(&model, MjtObjBase::mjOBJ_JOINT, MARKER_JOINT)?;
        let marker_qpos = model.jnt_qposadr()[marker_joint] as usize;
        // A body belongs to a hand when its chain up to the world passes that hand's mount.
        let mounts = Side::BOTH.map(|s| model.name_to_id(MjtObjBase::mjOBJ_BODY, &format!("{}_hand_mount", s.name())));
        let parents = model.body_parentid().to_vec();
        let body_hand: Vec<Option<Side>> = (0..parents.len())
            .map(|mut b| {
                while b != 0 {
                    if let Some(side) = Side::BOTH.into_iter().find(|s| mounts[s.index()] == Some(b)) {
                        return Some(side);
                    }
                    b = parents[b] as usize;
                }
                None
            })
            .collect();
        // The official models' collision geoms collide among themselves; here a hand touches only
        // the marker and the table (scene.rs, collision bits).
        let geom_body = model.geom_bodyid().to_vec();
        for g in 0..geom_body.len() {
            if body_hand[geom_body[g] as usize].is_some() && model.geom_contype()[g] != 0 {
                model.geom_contype_mut()[g] = HAND_CONTYPE;
                model.geom_conaffinity_mut()[g] = 0;
            }
        }
        let table = name_id(&model, MjtObjBase::mjOBJ_GEOM, TABLE_GEOM)?;
        let marker_parts = ["marker_barrel", "marker_cap"].map(|name| {
            name_id(&model, MjtObjBase::mjOBJ_GEOM, name).map(|g| {
                let (pos, size) = (model.geom_pos()[g], model.geom_size()[g]);
                MarkerPart { centre_z_m: pos[2], half_length_m: size[1], radius_m: size[0] }
            })
        });
        let [barrel, cap] = marker_parts;
        let marker_parts = [barrel?, cap?];
        let floor = name_id(&model, MjtObjBase::mjOBJ_GEOM, "floor")?;
        let timestep_ns = (model.opt().timestep * 1e9).round() as u64;
        let model = Arc::new(model);
        let data = MjData::new(model.clone());
        let mut world = PhysicsWorld {
            model,
            data,
            qpos_addr,
            actuator,
            marker_body,
            marker_qpos,
            body_hand,
            support_geoms: vec![table, floor],
            timestep_ns,
            marker_spread: (config.marker.spread_xy_m, config.marker.spread_yaw_rad),
            marker_parts,
            table_top: (config.table.top_z_m, config.table.centre_xy_m, config.table.half_size_xy_m),
            steps: 0,
            start_ns: now_ns,
        };
        world.set_posture(q);
        world.settle();
        Ok(world)
    }

    /// Put every joint at `q` at rest, with the servos holding it.
    pub fn set_posture(&mut self, q: &JointVector) {
        let qpos = self.data.qpos_mut();
        for i in 0..JOINT_DIM {
            qpos[self.qpos_addr[i]] = q[i];
        }
        self.data.qvel_mut().fill(0.0);
        self.set_command(q);
        self.data.forward();
    }

    /// Let the scene come to rest before the clock starts (the marker onto its clip, the fingers
    /// into their servos' sag), so that an episode begins from a still scene.
    pub fn settle(&mut self) {
        for _ in 0..(SETTLE_S * 1e9) as u64 / self.timestep_ns.max(1) {
            self.data.step();
        }
    }

    /// The servo targets (the actuators clamp them to their control ranges).
    pub fn set_command(&mut self, q: &JointVector) {
        let ctrl = self.data.ctrl_mut();
        for i in 0..JOINT_DIM {
            ctrl[self.actuator[i]] = q[i];
        }
    }

    /// Integrate whole steps until the world's time reaches `t_ns` (never backwards).
    pub fn step_to(&mut self, t_ns: u64) {
        let target = t_ns.saturating_sub(self.start_ns) / self.timestep_ns.max(1);
        while self.steps < target {
            self.data.step();
            self.steps += 1;
        }
    }

    /// The world's own time (ns on the session clock).
    pub fn now_ns(&self) -> u64 {
        self.start_ns + self.steps * self.timestep_ns
    }

    /// The measured joint positions, in layout order.
    pub fn joint_positions(&self) -> JointVector {
        let qpos = self.data.qpos();
        let mut q = JointVector::zeros();
        for i in 0..JOINT_DIM {
            q[i] = qpos[self.qpos_addr[i]];
        }
        q
    }

    /// The marker's pose (its body frame: origin at the middle, z along the axis towards the cap).
    pub fn marker_pose(&self) -> BodyPose {
        self.pose_of(self.marker_body)
    }

    /// The pose of the body called `name` (a palm: `right_palm_link`), if the scene has one.
    pub fn body_pose(&self, name: &str) -> Option<BodyPose> {
        Some(self.pose_of(self.model.name_to_id(MjtObjBase::mjOBJ_BODY, name)?))
    }

    fn pose_of(&self, body: usize) -> BodyPose {
        let p = self.data.xpos()[body];
        let q = self.data.xquat()[body];
        BodyPose {
            position_m: Point3::new(p[0], p[1], p[2]),
            rotation: UnitQuaternion::new_normalize(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3])),
        }
    }

    /// The marker and the table where they are now, for the cameras.
    pub fn scene_geometry(&self) -> SceneGeometry {
        let pose = self.marker_pose();
        let segment = |p: &MarkerPart| {
            let at = |z: f64| pose.position_m + pose.rotation * Vector3::z() * z;
            (at(p.centre_z_m - p.half_length_m), at(p.centre_z_m + p.half_length_m), p.radius_m)
        };
        let (z, c, h) = self.table_top;
        let corner = |sx: f64, sy: f64| Point3::new(c[0] + sx * h[0], c[1] + sy * h[1], z);
        SceneGeometry {
            marker_barrel: segment(&self.marker_parts[0]),
            marker_cap: segment(&self.marker_parts[1]),
            table_corners: [corner(-1.0, -1.0), corner(1.0, -1.0), corner(1.0, 1.0), corner(-1.0, 1.0)],
        }
    }

    /// The marker's axis in the world (unit, towards the cap).
    pub fn marker_axis(&self) -> Vector3<f64> {
        self.marker_pose().rotation * Vector3::z()
    }

    /// Which hands and supports touch the marker.
    pub fn marker_contacts(&self) -> MarkerContacts {
        let geom_body = self.model.geom_bodyid();
        let mut out = MarkerContacts::default();
        for c in self.data.contact() {
            let bodies = [c.geom1, c.geom2].map(|g| geom_body[g as usize] as usize);
            let other = match bodies {
                [a, b] if a == self.marker_body => (b, c.geom2 as usize),
                [a, b] if b == self.marker_body => (a, c.geom1 as usize),
                _ => continue,
            };
            if let Some(side) = self.body_hand[other.0] {
                out.hand[side.index()] = true;
            } else if self.support_geoms.contains(&other.1) {
                out.support = true;
            }
        }
        out
    }

    /// Seeded scene randomisation: the marker's place and heading on the table, drawn uniformly
    /// within the configured spread around its rest place, then the scene settles.
    pub fn randomise_marker(&mut self, seed: u64) {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ MARKER_SEED_STREAM);
        let rest = self.marker_pose();
        let (dx, dy, yaw) = (
            self.marker_spread.0 * rng.random_range(-1.0..=1.0),
            self.marker_spread.0 * rng.random_range(-1.0..=1.0),
            self.marker_spread.1 * rng.random_range(-1.0..=1.0),
        );
        let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
        let pose = BodyPose {
            position_m: Point3::new(rest.position_m.x + dx, rest.position_m.y + dy, rest.position_m.z + 0.002),
            rotation: turn * rest.rotation,
        };
        self.place_marker(&pose);
    }

    /// What a marker judge sees now.
    pub fn marker_observation(&self) -> MarkerObservation {
        let pose = self.marker_pose();
        MarkerObservation {
            t_ns: self.now_ns(),
            axis: pose.rotation * Vector3::z(),
            pose,
            contacts: self.marker_contacts(),
        }
    }

    /// Move the marker to `position_m` with `rotation`, at rest (scene randomisation, resets).
    pub fn place_marker(&mut self, pose: &BodyPose) {
        let a = self.marker_qpos;
        let q = pose.rotation.quaternion();
        let qpos = self.data.qpos_mut();
        qpos[a..a + 3].copy_from_slice(&[pose.position_m.x, pose.position_m.y, pose.position_m.z]);
        qpos[a + 3..a + 7].copy_from_slice(&[q.w, q.i, q.j, q.k]);
        self.data.qvel_mut().fill(0.0);
        self.data.forward();
        self.settle();
    }

    /// Position of the body called `name`, if the scene has one.
    pub fn body_position(&self, name: &str) -> Option<Point3<f64>> {
        self.point_on_body(name, &Vector3::zeros())
    }

    /// A point fixed on the body called `name` (`local`: in the body's frame), in the world.
    pub fn point_on_body(&self, name: &str, local: &Vector3<f64>) -> Option<Point3<f64>> {
        let id = self.model.name_to_id(MjtObjBase::mjOBJ_BODY, name)?;
        let p = self.data.xpos()[id];
        let m = self.data.xmat()[id];
        let r = nalgebra::Matrix3::new(m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8]);
        Some(Point3::from(Vector3::new(p[0], p[1], p[2]) + r * local))
    }

    /// Contacts now, as (body name, body name) pairs, for diagnostics.
    pub fn contact_pairs(&self) -> Vec<(String, String)> {
        let geom_body = self.model.geom_bodyid();
        let name = |b: usize| self.model.id_to_name(MjtObjBase::mjOBJ_BODY, b).unwrap_or("?").to_string();
        self.data
            .contact()
            .iter()
            .map(|c| (name(geom_body[c.geom1 as usize] as usize), name(geom_body[c.geom2 as usize] as usize)))
            .collect()
    }

    /// Physics steps taken so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }
}
