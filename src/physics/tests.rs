use super::*;
use crate::config::{RigConfig, RobotConfig};
use crate::layout::{Block, Side};
use std::path::PathBuf;

/// The physics rig file and its folder.
pub(crate) fn physics_rig() -> (RigConfig, PathBuf, crate::config::PhysicsRobotConfig) {
    let file = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("devices/sim_physics.toml");
    let (rig, dir) = RigConfig::load(&file).expect("devices/sim_physics.toml loads");
    let RobotConfig::Physics(p) = &rig.robot else { panic!("sim_physics.toml has a physics robot") };
    let p = (**p).clone();
    (rig, dir, p)
}

fn start_world() -> PhysicsWorld {
    let (rig, dir, p) = physics_rig();
    let _ = dir;
    // The rig's rest posture with open hands, as the station starts the robot.
    let mut q = crate::layout::JointVector::zeros();
    let flat = crate::retarget::glove::pose_targets(crate::retarget::glove::CalibrationPose::Flat);
    for side in Side::BOTH {
        let rest =
            if side == Side::Left { &rig.kinematics.rest_posture_left } else { &rig.kinematics.rest_posture_right };
        q.set_block(Block::arm(side), rest);
        q.set_block(Block::hand(side), &flat);
    }
    PhysicsWorld::new(&rig, &p, &q, 0).expect("the scene compiles")
}

#[test]
fn the_marker_rests_on_the_table_and_the_robot_holds_its_posture() {
    let mut w = start_world();
    let q0 = w.joint_positions();
    for b in ["right_palm_link", "right_finger2_link4", "right_finger1_link4", "left_palm_link"] {
        eprintln!("{b}: {:?}", w.body_position(b));
    }
    let m0 = w.marker_pose();
    for k in 1..=10 {
        w.step_to(k * 200_000_000);
        let m = w.marker_pose();
        eprintln!(
            "t {k}: {:?} angle {:.3} axis {:?}",
            m.position_m,
            m.rotation.angle_to(&m0.rotation),
            w.marker_axis()
        );
    }
    let m = w.marker_pose();
    eprintln!("contacts {:?}", w.contact_pairs());
    let q = w.joint_positions();
    eprintln!("marker {:?} -> {:?}, contacts {:?}", m0.position_m, m.position_m, w.marker_contacts());
    eprintln!(
        "arm drift {:.4}, hand drift {:.4}",
        q.block_max_abs_diff(&q0, Block::ArmRight),
        q.block_max_abs_diff(&q0, Block::HandRight)
    );
    assert!((m.position_m - m0.position_m).norm() < 0.005, "the marker stays where it lies");
    assert!(w.marker_contacts().support);
    assert!(q.block_max_abs_diff(&q0, Block::ArmRight) < 0.02);
    // The official hand servos are soft (kp 0.2-0.7 N m/rad): the fingers sag a little under gravity.
    assert!(q.block_max_abs_diff(&q0, Block::HandLeft) < 0.15);
    assert_eq!(w.steps(), 1000);
    let _ = Side::Left;
}

#[test]
fn a_wrong_physics_field_is_refused_by_name() {
    let file = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("devices/sim_physics.toml");
    let text = std::fs::read_to_string(&file).unwrap();
    let dir = tempfile::tempdir().unwrap();
    for (extra, field) in [
        ("[robot.marker]\nrest_xy_m = [2.0, 0.0]\n", "robot.marker.rest_xy_m"),
        ("[robot.marker]\ncap_radius_m = 0.005\n", "robot.marker.cap_radius_m"),
        ("[robot.solver]\niterations = 0\n", "robot.solver.iterations"),
    ] {
        // The sub-table goes right after [robot]'s own keys, before [trackers].
        let edited = text.replacen("[trackers]", &format!("{extra}\n[trackers]"), 1);
        let path = dir.path().join("rig.toml");
        std::fs::write(&path, edited).unwrap();
        let err = RigConfig::load(&path).unwrap_err().to_string();
        assert!(err.contains(field), "{field}: {err}");
    }
}

#[test]
fn a_missing_hand_model_is_an_error_naming_the_file() {
    let (rig, _, mut p) = physics_rig();
    p.hand_mjcf_left = PathBuf::from("/nonexistent/left.xml");
    let err = PhysicsWorld::new(&rig, &p, &crate::layout::JointVector::zeros(), 0).err().unwrap().to_string();
    assert!(err.contains("/nonexistent/left.xml"), "{err}");
}

#[test]
fn the_hand_limits_of_the_layout_match_the_official_model() {
    // One source of truth in practice: the layout's table agrees with the vendored MJCF's ranges.
    let (_, _, p) = physics_rig();
    let text = std::fs::read_to_string(&p.hand_mjcf_right).unwrap();
    let doc = roxmltree::Document::parse(&text).unwrap();
    let limits = crate::layout::wuji_hand_limits();
    for j in 0..crate::layout::HAND_DOF {
        let name = crate::layout::hand_joint_name(Side::Right, j);
        let joint = doc.descendants().find(|n| n.has_tag_name("joint") && n.attribute("name") == Some(&name)).unwrap();
        let range: Vec<f64> =
            joint.attribute("range").unwrap().split_whitespace().map(|v| v.parse().unwrap()).collect();
        assert!(
            (range[0] - limits[j].0).abs() < 0.015 && (range[1] - limits[j].1).abs() < 0.015,
            "{name}: {range:?} vs {:?}",
            limits[j]
        );
    }
}
