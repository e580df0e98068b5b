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
    let (rig, _, p) = physics_rig();
    world_with(&rig, &p)
}

fn world_with(rig: &RigConfig, p: &crate::config::PhysicsRobotConfig) -> PhysicsWorld {
    // The rig's rest posture with open hands, as the station starts the robot.
    let mut q = crate::layout::JointVector::zeros();
    let flat = crate::retarget::glove::pose_targets(crate::retarget::glove::CalibrationPose::Flat);
    for side in Side::BOTH {
        let rest =
            if side == Side::Left { &rig.kinematics.rest_posture_left } else { &rig.kinematics.rest_posture_right };
        q.set_block(Block::arm(side), rest);
        q.set_block(Block::hand(side), &flat);
    }
    PhysicsWorld::new(rig, p, &q, 0).expect("the scene compiles")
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

/// The operator's pinch settings (`[operator.grasp]`): the grasp point in the flange frame, the
/// thumb, approach and pinch closures and the pitch; its error fields are not used here.
type Pinch = crate::config::GraspSkillConfig;

/// Drive the world straight through IK (no teleop path): reach over the marker, close, lift.
fn scripted_grasp(seed: u64, pinch: &Pinch) -> crate::physics::MarkerOutcome {
    use crate::layout::ARM_DOF;
    let (rig, dir, mut p) = physics_rig();
    let retarget = crate::retarget::Retargeter::from_rig(&rig, &dir).unwrap();
    if let Ok(v) = std::env::var("PROBE_YAW") {
        p.marker.spread_yaw_rad = v.parse().unwrap();
    }
    let mut w = world_with(&rig, &p);
    w.randomise_marker(seed);
    let mut q = w.joint_positions();
    let side = Side::Right;
    let arm = |q: &crate::layout::JointVector| -> [f64; ARM_DOF] { q.block(Block::arm(side)).try_into().unwrap() };
    let rest_flange = retarget.world_from_ee(side, &arm(&q));
    let centre = w.marker_pose().position_m.coords;
    let rotation = super::pinch::pinch_rotation(&w.marker_axis(), pinch.pitch_rad, 0.0);
    let over = |h: f64| super::pinch::flange_over(&centre, &rotation, pinch.grasp_point_in_flange_m, h);
    let mut judge = crate::physics::MarkerJudge::new(crate::physics::MarkerTask::Grasp);
    let dt = 1.0 / 30.0;
    let mut t = 0.0;
    let mut seed_q = arm(&q);
    let verbose = std::env::var("PROBE_VERBOSE").is_ok();
    while t < 9.0 {
        let (target, s_hand) = match t {
            t if t < 1.5 => (rest_flange.lerp_slerp(&over(0.06), t / 1.5), 0.0),
            t if t < 2.5 => (over(0.06).lerp_slerp(&over(0.0), t - 1.5), 0.0),
            t if t < 3.3 => (over(0.0), (t - 2.5) / 0.8),
            t if t < 4.8 => (over(0.0).lerp_slerp(&over(0.15), (t - 3.3) / 1.5), 1.0),
            _ => (over(0.15), 1.0),
        };
        let base = retarget.world_from_base(side);
        let sol = retarget.ik(side).solve(&(base.inverse() * target), &seed_q);
        seed_q = sol.q;
        q.set_block(Block::arm(side), &sol.q);
        let fingers = pinch.approach_closure + s_hand * (pinch.pinch_closure - pinch.approach_closure);
        let thumb = pinch.thumb_closure + s_hand * (pinch.thumb_pinch_closure - pinch.thumb_closure);
        q.set_block(Block::hand(side), &super::pinch::hand_shape(thumb, fingers, pinch.outer_closure));
        w.set_command(&q);
        t += dt;
        w.step_to(crate::clock::secs_to_ns(t));
        judge.observe(&w.marker_observation());
        if verbose && ((t * 30.0).round() as i64) % 15 == 0 {
            eprintln!(
                "t {t:.2} ik err {:.3} marker {:?} contacts {:?}",
                sol.position_error_m,
                w.marker_pose().position_m.coords.as_slice(),
                w.contact_pairs().iter().filter(|c| c.0 == "marker" || c.1 == "marker").collect::<Vec<_>>()
            );
        }
    }
    judge.outcome().clone()
}

#[test]
fn a_hand_that_closes_five_centimetres_beside_the_marker_never_lifts_it() {
    // Beside = outside the hand: the pinch point 5 cm short of the marker across its axis (the
    // fingertips close in front of it), or 5 cm past either end along it (the marker is 14.5 cm
    // long). 5 cm the other way across puts the marker under the finger roots, and closing the
    // hand there scoops it up on 5 of seeds 1-12: a real grasp, not a miss.
    let marker = crate::config::MarkerConfig::default();
    let half_length = 0.5 * (marker.barrel_length_m + marker.cap_length_m);
    for seed in 1..=4 {
        for (dx, dy) in [(0.05, 0.0), (0.0, half_length + 0.05), (0.0, -half_length - 0.05)] {
            let mut pinch = Pinch::default();
            pinch.grasp_point_in_flange_m[0] += dx;
            pinch.grasp_point_in_flange_m[1] += dy;
            let out = scripted_grasp(seed, &pinch);
            assert!(!out.success && out.longest_hold_s < 0.5, "seed {seed}, ({dx}, {dy}) m beside: {out:?}");
        }
    }
}

#[test]
fn the_pinch_lifts_the_marker_in_physics_on_most_scenes() {
    // Straight through IK, no operator noise: the hand model, the contacts and the judge together
    // lift the marker on most scenes (11 of seeds 1-12; see the README's grasp numbers), and can
    // fail to.
    let lifted = (1..=4).filter(|s| scripted_grasp(*s, &Pinch::default()).success).count();
    assert!(lifted >= 3, "the scripted pinch lifted the marker on {lifted} of seeds 1-4");
}

#[test]
#[ignore = "a probe for tuning the operator's grasp geometry; prints a table"]
fn probe_grasp_geometry() {
    let grid = |v: &str, d: Vec<f64>| -> Vec<f64> {
        std::env::var(v).map(|s| s.split(',').map(|x| x.parse().unwrap()).collect()).unwrap_or(d)
    };
    let seeds = grid("PROBE_SEEDS", vec![1.0]);
    for gx in grid("PROBE_GX", vec![0.13, 0.135, 0.14]) {
        for gz in grid("PROBE_GZ", vec![-0.035, -0.04, -0.045]) {
            for thumb in grid("PROBE_THUMB", vec![0.6, 0.7]) {
                for close in grid("PROBE_PINCH", vec![0.55, 0.6, 0.65]) {
                    let one = |k: &str, d: f64| grid(k, vec![d])[0];
                    let p = Pinch {
                        grasp_point_in_flange_m: [gx, one("PROBE_GY", 0.01), gz],
                        thumb_closure: thumb,
                        approach_closure: one("PROBE_PRE", 0.2),
                        pinch_closure: close,
                        pitch_rad: one("PROBE_PITCH", Pinch::default().pitch_rad),
                        thumb_pinch_closure: one("PROBE_THUMB_PINCH", thumb + 0.1),
                        outer_closure: one("PROBE_OUTER", Pinch::default().outer_closure),
                        ..Pinch::default()
                    };
                    let outs: Vec<_> = seeds.iter().map(|s| scripted_grasp(*s as u64, &p)).collect();
                    let ok = outs.iter().filter(|o| o.success).count();
                    let lifts: Vec<String> =
                        outs.iter().map(|o| format!("{:.3}/{:.1}", o.max_lift_m, o.longest_hold_s)).collect();
                    eprintln!("{p:?}: {ok}/{} {}", outs.len(), lifts.join(" "));
                }
            }
        }
    }
}

#[test]
#[ignore = "a probe: fingertip positions in the flange frame for candidate postures"]
fn probe_fingertips() {
    use crate::layout::{ARM_DOF, HAND_DOF};
    use crate::retarget::glove::{CalibrationPose, pose_targets};
    let (rig, dir, _) = physics_rig();
    let retarget = crate::retarget::Retargeter::from_rig(&rig, &dir).unwrap();
    let mut w = start_world();
    let q0 = w.joint_positions();
    let arm: [f64; ARM_DOF] = q0.block(Block::arm(Side::Right)).try_into().unwrap();
    let flange = retarget.world_from_ee(Side::Right, &arm);
    let flat = pose_targets(CalibrationPose::Flat);
    let fist = pose_targets(CalibrationPose::Fist);
    let limits = crate::layout::wuji_hand_limits();
    let env =
        |k: &str| std::env::var(k).ok().map(|v| v.split(',').map(|x| x.parse::<f64>().unwrap()).collect::<Vec<_>>());
    let mut postures: Vec<(String, [f64; HAND_DOF])> = vec![("flat".into(), flat), ("fist".into(), fist)];
    for c in [0.2, 0.3, 0.4, 0.5, 0.6, 0.7] {
        let mut q = flat;
        for j in 0..HAND_DOF {
            q[j] = if j < 4 { fist[j] } else { flat[j] + c * (fist[j] - flat[j]) };
        }
        postures.push((format!("thumb fist, fingers {c}"), q));
    }
    for t in [0.5, 0.7, 0.85] {
        let mut q = flat;
        for j in 0..4 {
            q[j] = flat[j] + t * (fist[j] - flat[j]);
        }
        postures.push((format!("thumb {t}, fingers flat"), q));
    }
    if let Some(v) = env("PROBE_HAND") {
        let mut q = [0.0; HAND_DOF];
        q.copy_from_slice(&v);
        postures.push(("env".into(), q));
    }
    eprintln!("limits {limits:?}\nflat {flat:?}\nfist {fist:?}");
    for (name, hand) in postures {
        let mut q = q0;
        q.set_block(Block::hand(Side::Right), &hand);
        w.set_posture(&q);
        let tip = |f: usize| {
            let p =
                w.point_on_body(&format!("right_finger{f}_link4"), &nalgebra::Vector3::new(0.0, 0.0, 0.03)).unwrap();
            let l = flange.inverse_transform_point(&p);
            format!("[{:.3} {:.3} {:.3}]", l.x, l.y, l.z)
        };
        eprintln!("{name}: thumb {} index {} middle {} ring {} little {}", tip(1), tip(2), tip(3), tip(4), tip(5));
    }
}

#[test]
#[ignore = "a random search over the pinch, scored on seeds 101-108 (not the evaluation scenes)"]
fn probe_grasp_search() {
    use rand::{RngExt, SeedableRng};
    let n: usize = std::env::var("PROBE_N").map(|v| v.parse().unwrap()).unwrap_or(40);
    let env = |k: &str, d: f64| std::env::var(k).map(|v| v.parse().unwrap()).unwrap_or(d);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(env("PROBE_RNG", 7.0) as u64);
    let (pitch_lo, pitch_hi) = (env("PROBE_PITCH_LO", -0.25), env("PROBE_PITCH_HI", 0.25));
    let candidates: Vec<Pinch> = (0..n)
        .map(|_| Pinch {
            grasp_point_in_flange_m: [
                rng.random_range(0.09..0.17),
                rng.random_range(-0.02..0.03),
                rng.random_range(-0.07..-0.02),
            ],
            thumb_closure: rng.random_range(0.4..0.9),
            approach_closure: rng.random_range(0.0..0.35),
            pinch_closure: rng.random_range(0.45..0.8),
            pitch_rad: rng.random_range(pitch_lo..pitch_hi),
            ..Pinch::default()
        })
        .collect();
    let score = |p: &Pinch| (101..=108).filter(|s| scripted_grasp(*s, p).success).count();
    let (a, b) = candidates.split_at(n / 2);
    let (ra, rb) = std::thread::scope(|scope| {
        let ha = scope.spawn(|| a.iter().map(|p| (score(p), p.clone())).collect::<Vec<_>>());
        let hb = scope.spawn(|| b.iter().map(|p| (score(p), p.clone())).collect::<Vec<_>>());
        (ha.join().unwrap(), hb.join().unwrap())
    });
    let mut all: Vec<_> = ra.into_iter().chain(rb).collect();
    all.sort_by(|x, y| y.0.cmp(&x.0));
    for (k, p) in all.iter().take(8) {
        eprintln!("{k}/8 {p:?}");
    }
}

#[test]
#[ignore = "a probe: how far IK falls short over the marker, by the pinch's pitch and heading"]
fn probe_reach() {
    use crate::layout::ARM_DOF;
    let (rig, dir, p) = physics_rig();
    let retarget = crate::retarget::Retargeter::from_rig(&rig, &dir).unwrap();
    let pinch = Pinch::default();
    for seed in 1..=12u64 {
        let mut w = world_with(&rig, &p);
        w.randomise_marker(seed);
        let q = w.joint_positions();
        let side = Side::Right;
        let centre = w.marker_pose().position_m.coords;
        let mut line = format!(
            "seed {seed} c {:.3} {:.3} axis_yaw {:.2}:",
            centre.x,
            centre.y,
            w.marker_axis().y.atan2(w.marker_axis().x)
        );
        for pitch in [0.0, 0.3, 0.6] {
            for dyaw in [-0.3, 0.0, 0.3] {
                let rotation = super::pinch::pinch_rotation(&w.marker_axis(), pitch, dyaw);
                let target = super::pinch::flange_over(&centre, &rotation, pinch.grasp_point_in_flange_m, 0.0);
                let base = retarget.world_from_base(side);
                let seed_q: [f64; ARM_DOF] = q.block(Block::arm(side)).try_into().unwrap();
                let mut s = seed_q;
                let mut sol = retarget.ik(side).solve(&(base.inverse() * target), &s);
                for _ in 0..5 {
                    s = sol.q;
                    sol = retarget.ik(side).solve(&(base.inverse() * target), &s);
                }
                line += &format!(" p{pitch}y{dyaw}:{:.3}", sol.position_error_m);
                if pitch == 0.0 && dyaw == 0.0 {
                    eprintln!("   q {:?}", sol.q.iter().map(|v| format!("{v:.2}")).collect::<Vec<_>>());
                }
            }
        }
        eprintln!("{line}");
    }
}
