//! The physics scene as one MJCF document: the rig's two arms (bodies and servos built from the arm
//! URDF), the official Wuji hands on their flanges (bodies, joints, inertias and position actuators
//! taken verbatim from the vendored MJCF), a table and a capped marker on a free joint.
//!
//! Collision filtering is part of the scene's contract: hand geoms touch the marker and the table,
//! never each other or the arms; the marker touches everything but the arms. That keeps contact
//! where a task can fail (fingers on the marker, the marker on the table) and the step cheap.

use crate::config::{MountPose, PhysicsRobotConfig};
use crate::layout::{ARM_DOF, Side, arm_joint_name};
use crate::retarget::kinematics::ARM_FLANGE_LINK;
use crate::retarget::urdf::{JointKind, UrdfModel};
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use std::fmt::Write;

/// `writeln!` into a `String`, which cannot fail.
macro_rules! line {
    ($out:expr, $($arg:tt)*) => {{
        let _ = writeln!($out, $($arg)*);
    }};
}
use std::path::{Path, PathBuf};

/// Collision bits (contype / conaffinity), see the module comment.
pub(crate) const HAND_CONTYPE: i32 = 1;
pub(crate) const MARKER_CONTYPE: i32 = 2;
pub(crate) const SUPPORT_CONTYPE: i32 = 4;

/// Names the world code looks things up by.
pub(crate) const MARKER_BODY: &str = "marker";
pub(crate) const MARKER_JOINT: &str = "marker_free";
pub(crate) const TABLE_GEOM: &str = "table_top";

/// Why the scene could not be assembled.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("cannot read hand model {file}: {source}")]
    Read {
        file: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("hand model {file}: {reason}")]
    Hand { file: PathBuf, reason: String },
    #[error("arm URDF: {0}")]
    Arm(#[from] crate::retarget::urdf::UrdfError),
}

/// One official hand model, read from its MJCF.
struct HandModelText {
    /// `<mesh>` elements with absolute file paths.
    meshes: String,
    /// The palm `<body>` subtree, verbatim.
    body: String,
    /// The `<position>` actuators, verbatim.
    actuators: String,
}

impl HandModelText {
    fn load(side: Side, file: &Path) -> Result<HandModelText, SceneError> {
        let text =
            std::fs::read_to_string(file).map_err(|source| SceneError::Read { file: file.to_path_buf(), source })?;
        let bad = |reason: String| SceneError::Hand { file: file.to_path_buf(), reason };
        let doc = roxmltree::Document::parse(&text).map_err(|e| bad(format!("not valid XML: {e}")))?;
        let root = doc.root_element();
        let child = |name: &str| root.children().find(|n| n.has_tag_name(name));
        let meshdir = child("compiler").and_then(|c| c.attribute("meshdir")).unwrap_or("");
        let meshdir = file.parent().unwrap_or(Path::new(".")).join(meshdir);
        let mut meshes = String::new();
        for mesh in child("asset").into_iter().flat_map(|a| a.children()).filter(|n| n.has_tag_name("mesh")) {
            let (Some(name), Some(f)) = (mesh.attribute("name"), mesh.attribute("file")) else {
                return Err(bad("a <mesh> lacks name or file".into()));
            };
            let path = meshdir.join(f);
            if !path.is_file() {
                return Err(bad(format!("mesh {name}: {} is missing", path.display())));
            }
            line!(meshes, r#"    <mesh name="{name}" file="{}"/>"#, xml_escape(&path.to_string_lossy()));
        }
        let palm = format!("{}_palm_link", side.name());
        let body = child("worldbody")
            .and_then(|w| w.children().find(|n| n.has_tag_name("body")))
            .filter(|b| b.attribute("name") == Some(palm.as_str()))
            .ok_or_else(|| bad(format!("its <worldbody> does not start with body `{palm}`")))?;
        let actuators: Vec<_> = child("actuator")
            .into_iter()
            .flat_map(|a| a.children())
            .filter(|n| n.has_tag_name("position"))
            .map(|n| &text[n.range()])
            .collect();
        if actuators.len() != crate::layout::HAND_DOF {
            return Err(bad(format!("expected 20 <position> actuators, found {}", actuators.len())));
        }
        Ok(HandModelText {
            meshes,
            body: text[body.range()].to_string(),
            actuators: actuators.iter().map(|a| format!("    {a}\n")).collect(),
        })
    }
}

/// Everything the scene is built from.
pub(crate) struct SceneInputs<'a> {
    pub config: &'a PhysicsRobotConfig,
    pub arm: &'a UrdfModel,
    pub arm_base_left: MountPose,
    pub arm_base_right: MountPose,
}

/// The scene's MJCF text.
pub(crate) fn scene_mjcf(inputs: &SceneInputs<'_>) -> Result<String, SceneError> {
    let c = inputs.config;
    let hands =
        [HandModelText::load(Side::Left, &c.hand_mjcf_left)?, HandModelText::load(Side::Right, &c.hand_mjcf_right)?];
    let chain = inputs.arm.chain("base_link", ARM_FLANGE_LINK)?;
    let mut x = String::new();
    let s = &c.solver;
    line!(x, r#"<mujoco model="dexloop-bimanual">"#);
    line!(x, r#"  <compiler angle="radian" autolimits="true"/>"#);
    line!(
        x,
        r#"  <option timestep="{}" integrator="implicitfast" solver="Newton" iterations="{}" ls_iterations="10" cone="elliptic" impratio="{}" noslip_iterations="{}"/>"#,
        s.timestep_s,
        s.iterations,
        s.impratio,
        s.noslip_iterations
    );
    // The official models' joint defaults.
    line!(x, r#"  <default><joint armature="0.0002" damping="0.0"/></default>"#);
    line!(x, "  <asset>");
    for h in &hands {
        x.push_str(&h.meshes);
    }
    line!(x, "  </asset>");
    line!(x, "  <worldbody>");
    line!(x, r#"    <light pos="0.4 0 1.2" dir="0 0 -1" directional="true"/>"#);
    let support = format!(r#"contype="{SUPPORT_CONTYPE}" conaffinity="{}""#, HAND_CONTYPE | MARKER_CONTYPE);
    line!(x, r#"    <geom name="floor" type="plane" size="3 3 0.1" pos="0 0 -1" {support}/>"#);
    let t = &c.table;
    let table_half_z = 0.02;
    line!(
        x,
        r#"    <geom name="{TABLE_GEOM}" type="box" size="{} {} {table_half_z}" pos="{} {} {}" friction="{} 0.005 0.0001" rgba="0.55 0.45 0.35 1" {support}/>"#,
        t.half_size_xy_m[0],
        t.half_size_xy_m[1],
        t.centre_xy_m[0],
        t.centre_xy_m[1],
        t.top_z_m - table_half_z,
        t.friction
    );
    marker_body(&mut x, c);
    for (side, base) in [(Side::Left, inputs.arm_base_left), (Side::Right, inputs.arm_base_right)] {
        let hand = &hands[side.index()];
        let mount = match side {
            Side::Left => c.hand_mount_left,
            Side::Right => c.hand_mount_right,
        };
        arm_bodies(&mut x, side, &base.isometry(), &chain, c, &mount.isometry(), &hand.body);
    }
    line!(x, "  </worldbody>");
    line!(x, "  <actuator>");
    let masses = chain_masses(&chain, c);
    for side in Side::BOTH {
        for (j, joint) in chain.iter().filter(|j| j.kind == JointKind::Revolute).enumerate() {
            let (lo, hi) = joint.limits_rad.unwrap_or((-3.14, 3.14));
            let (kp, kv) = arm_gains(c, j, &masses);
            let name = arm_joint_name(side, j);
            let effort = arm_effort(j);
            line!(
                x,
                r#"    <position name="{name}_actuator" joint="{name}" kp="{kp:.3}" kv="{kv:.3}" ctrlrange="{lo} {hi}" forcerange="-{effort} {effort}"/>"#
            );
        }
    }
    for h in &hands {
        x.push_str(&h.actuators);
    }
    line!(x, "  </actuator>");
    line!(x, "</mujoco>");
    Ok(x)
}

/// The marker lying on the table, its axis along y, the cap at +y.
fn marker_body(x: &mut String, c: &PhysicsRobotConfig) {
    let m = &c.marker;
    let z = c.table.top_z_m + m.cap_radius_m;
    let contact = format!(
        r#"contype="{MARKER_CONTYPE}" conaffinity="{}" condim="6" friction="{} {} 0.001""#,
        HAND_CONTYPE | SUPPORT_CONTYPE,
        m.friction,
        m.torsional_friction_m
    );
    // Body frame: the cylinder axis is the body's z, turned onto the world's y.
    line!(
        x,
        r#"    <body name="{MARKER_BODY}" pos="{} {} {z}" euler="-1.5707963 0 0">"#,
        m.rest_xy_m[0],
        m.rest_xy_m[1]
    );
    line!(x, r#"      <freejoint name="{MARKER_JOINT}"/>"#);
    let total = m.barrel_length_m + m.cap_length_m;
    let barrel_centre = -total / 2.0 + m.barrel_length_m / 2.0;
    let cap_centre = total / 2.0 - m.cap_length_m / 2.0;
    line!(
        x,
        r#"      <geom name="marker_barrel" type="cylinder" size="{} {}" pos="0 0 {barrel_centre}" mass="{}" rgba="0.95 0.95 0.95 1" {contact}/>"#,
        m.barrel_radius_m,
        m.barrel_length_m / 2.0,
        m.barrel_mass_kg
    );
    line!(
        x,
        r#"      <geom name="marker_cap" type="cylinder" size="{} {}" pos="0 0 {cap_centre}" mass="{}" rgba="0.1 0.3 0.9 1" {contact}/>"#,
        m.cap_radius_m,
        m.cap_length_m / 2.0,
        m.cap_mass_kg
    );
    // The cap's pocket clip, pointing up: as on a real marker, it stops the marker rolling away.
    line!(
        x,
        r#"      <geom name="marker_clip" type="box" size="0.003 0.002 0.015" pos="0 {} {cap_centre}" mass="0.0005" rgba="0.1 0.3 0.9 1" {contact}/>"#,
        -(m.cap_radius_m + 0.002)
    );
    line!(x, "    </body>");
}

/// Each URDF segment's length: from a joint's origin to the next joint's origin.
fn segment_lengths(chain: &[&crate::retarget::urdf::UrdfJoint]) -> Vec<f64> {
    (0..chain.len()).map(|i| chain.get(i + 1).map_or(0.0, |next| Vector3::from(next.origin_xyz_m).norm())).collect()
}

/// Mass carried by each joint's child link (kg): proportional to its length, 0.3 kg at least.
fn chain_masses(chain: &[&crate::retarget::urdf::UrdfJoint], c: &PhysicsRobotConfig) -> Vec<f64> {
    segment_lengths(chain).iter().map(|l| (l * c.arm.link_mass_kg_per_m).max(0.3)).collect()
}

/// Gains of revolute arm joint `j`: kp from the config, kv for the asked damping ratio against the
/// inertia the joint moves (everything outboard, as point masses at the segment ends, plus a hand).
fn arm_gains(c: &PhysicsRobotConfig, j: usize, masses: &[f64]) -> (f64, f64) {
    let kp = if j < 4 { c.arm.kp_shoulder_elbow } else { c.arm.kp_wrist };
    // A rough reach of everything outboard of joint j (upper arm 0.3, forearm 0.28, wrist 0.1).
    let reach = [0.6, 0.6, 0.15, 0.35, 0.12, 0.12, 0.05][j.min(ARM_DOF - 1)];
    let outboard: f64 = masses.iter().skip(j).sum::<f64>() + 0.6;
    let inertia = outboard * reach * reach / 3.0 + 0.01;
    (kp, 2.0 * c.arm.damping_ratio * (kp * inertia).sqrt())
}

/// Torque limit of revolute arm joint `j` (N m), as in the arm URDF's efforts.
fn arm_effort(j: usize) -> f64 {
    [60.0, 60.0, 40.0, 40.0, 15.0, 15.0, 10.0][j.min(ARM_DOF - 1)]
}

/// One arm: nested bodies per URDF joint (revolute ones with a joint), capsule links without
/// collisions, and the hand on the flange.
fn arm_bodies(
    x: &mut String,
    side: Side,
    world_from_base: &Isometry3<f64>,
    chain: &[&crate::retarget::urdf::UrdfJoint],
    c: &PhysicsRobotConfig,
    flange_from_palm: &Isometry3<f64>,
    hand_body: &str,
) {
    let masses = chain_masses(chain, c);
    let lengths = segment_lengths(chain);
    line!(x, r#"    <body name="{}_arm_base" {}>"#, side.name(), pose_attrs(world_from_base));
    let mut revolute = 0;
    for (i, joint) in chain.iter().enumerate() {
        let name = if joint.kind == JointKind::Revolute {
            arm_joint_name(side, revolute)
        } else {
            format!("{}_{}", side.name(), joint.name)
        };
        // Gravity compensation: the arm's own controller holds its weight, as a real one does.
        line!(x, r#"    <body name="{name}_link" {} gravcomp="1">"#, pose_attrs(&joint.parent_from_joint()));
        if joint.kind == JointKind::Revolute {
            let a = joint.axis;
            let (lo, hi) = joint.limits_rad.unwrap_or((-3.14, 3.14));
            line!(
                x,
                r#"      <joint name="{name}" axis="{} {} {}" range="{lo} {hi}" damping="0.5" armature="0.05"/>"#,
                a.x,
                a.y,
                a.z
            );
            revolute += 1;
        }
        let next = chain.get(i + 1).map_or(Vector3::zeros(), |n| Vector3::from(n.origin_xyz_m));
        let mass = masses[i];
        if lengths[i] > 1e-6 {
            let mid = next / 2.0;
            let l = lengths[i];
            let r = 0.04;
            let axial = mass * r * r / 2.0;
            let transverse = mass * (3.0 * r * r + l * l) / 12.0;
            // The segment runs along the next joint's offset; inertia about that line.
            let along = UnitQuaternion::rotation_between(&Vector3::z(), &next).unwrap_or_else(UnitQuaternion::identity);
            let q = along.quaternion();
            line!(
                x,
                r#"      <inertial pos="{} {} {}" quat="{} {} {} {}" mass="{mass}" diaginertia="{transverse} {transverse} {axial}"/>"#,
                mid.x,
                mid.y,
                mid.z,
                q.w,
                q.i,
                q.j,
                q.k
            );
            line!(
                x,
                r#"      <geom type="capsule" fromto="0 0 0 {} {} {}" size="{r}" contype="0" conaffinity="0" rgba="0.35 0.35 0.4 1"/>"#,
                next.x,
                next.y,
                next.z
            );
        } else {
            let m = mass.max(0.3);
            line!(x, r#"      <inertial pos="0 0 0" mass="{m}" diaginertia="{0} {0} {0}"/>"#, m * 0.001);
        }
    }
    // The flange: the hand's palm frame at its mount.
    line!(x, r#"    <body name="{}_hand_mount" {}>"#, side.name(), pose_attrs(flange_from_palm));
    x.push_str(hand_body);
    x.push('\n');
    line!(x, "    </body>");
    for _ in 0..chain.len() {
        line!(x, "    </body>");
    }
    line!(x, "    </body>");
}

/// `pos` and `quat` attributes of a pose (MuJoCo quaternions are w x y z).
fn pose_attrs(pose: &Isometry3<f64>) -> String {
    let p = pose.translation.vector;
    let q = pose.rotation.quaternion();
    format!(r#"pos="{} {} {}" quat="{} {} {} {}""#, p.x, p.y, p.z, q.w, q.i, q.j, q.k)
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('"', "&quot;").replace('<', "&lt;")
}
