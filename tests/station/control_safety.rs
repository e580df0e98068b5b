//! Property tests of the control core's safety guarantees: whatever the inputs (random command
//! streams, mode switches, NaN and infinity anywhere), no executed command leaves the joint limits,
//! steps more than the rate limit in one frame, or is non-finite.

use dexloop::config::{RigConfig, SessionConfig};
use dexloop::control::{ChunkReply, ControlCore, ControlInputs, ControlRequest, PolicyChunk};
use dexloop::devices::{GloveSample, RobotState, Stamped, TrackerPose};
use dexloop::layout::{HAND_DOF, JOINT_DIM, JointVector};
use dexloop::retarget::Retargeter;
use nalgebra::{UnitQuaternion, Vector3};
use proptest::prelude::*;
use std::path::Path;

fn core() -> ControlCore {
    let rig_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("devices/sim.toml");
    let (rig, dir) = RigConfig::load(&rig_path).unwrap();
    ControlCore::new(SessionConfig::default(), Retargeter::from_rig(&rig, &dir).unwrap())
}

/// A float that is usually ordinary and sometimes NaN or infinite.
fn wild(range: std::ops::Range<f64>) -> impl Strategy<Value = f64> {
    prop_oneof![
        20 => range,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
    ]
}

#[derive(Clone, Debug)]
struct TickInput {
    robot: Option<(Vec<f64>, u64)>,
    gloves: [Option<(Vec<f64>, f64, u64)>; 2],
    trackers: [Option<(Vec<f64>, bool, u64)>; 2],
    request: Option<u8>,
    reply: Option<(Vec<f64>, usize)>,
}

fn tick_input() -> impl Strategy<Value = TickInput> {
    let robot = proptest::option::weighted(0.9, (prop::collection::vec(wild(-3.0..3.0), JOINT_DIM), 0u64..300_000_000));
    let glove = || {
        proptest::option::weighted(
            0.85,
            (prop::collection::vec(wild(-2.0..3.0), HAND_DOF), 0.0..1.0f64, 0u64..200_000_000),
        )
    };
    let tracker = || {
        proptest::option::weighted(0.85, (prop::collection::vec(wild(-2.0..2.0), 6), any::<bool>(), 0u64..200_000_000))
    };
    let request = proptest::option::weighted(0.08, 0u8..5);
    let reply = proptest::option::weighted(0.1, (prop::collection::vec(wild(-4.0..4.0), 4), 30usize..34));
    (robot, glove(), glove(), tracker(), tracker(), request, reply).prop_map(
        |(robot, gl, gr, tl, tr, request, reply)| TickInput {
            robot,
            gloves: [gl, gr],
            trackers: [tl, tr],
            request,
            reply,
        },
    )
}

fn tracker_pose(v: &[f64], valid: bool) -> TrackerPose {
    TrackerPose {
        position_m: Vector3::new(v[0], v[1], v[2]),
        orientation: UnitQuaternion::from_euler_angles(v[3], v[4], v[5]),
        valid,
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn executed_commands_stay_safe(ticks in prop::collection::vec(tick_input(), 40..160)) {
        let mut core = core();
        let limits = core.retargeter().joint_limits();
        let max_step = core.config().safety.max_step_rad;
        let period = core.config().control.period_ns();
        let mut last: Option<JointVector> = None;
        let mut last_request_id = None;
        for (k, t) in ticks.iter().enumerate() {
            let now = 1_000_000_000 + k as u64 * period;
            let mut inputs = ControlInputs::default();
            inputs.robot = t.robot.as_ref().map(|(q, age)| Stamped::new(
                now.saturating_sub(*age),
                RobotState { q: JointVector::from_slice(q).unwrap(), estop: false, fault: None },
            ));
            for i in 0..2 {
                inputs.gloves[i] = t.gloves[i].as_ref().map(|(a, conf, age)| {
                    let mut angles = [0.0; HAND_DOF];
                    angles.copy_from_slice(a);
                    Stamped::new(now.saturating_sub(*age), GloveSample { angles_rad: angles, confidence: [*conf; HAND_DOF], device_time_us: None })
                });
                inputs.trackers[i] = t.trackers[i].as_ref().map(|(v, valid, age)| Stamped::new(now.saturating_sub(*age), tracker_pose(v, *valid)));
            }
            if let Some(r) = t.request {
                inputs.requests.push(match r {
                    0 => ControlRequest::EngageTeleop,
                    1 => ControlRequest::StartPolicy,
                    2 => ControlRequest::Hold,
                    3 => ControlRequest::EStop,
                    _ => ControlRequest::ReleaseEStop,
                });
            }
            if let (Some((values, len)), Some(id)) = (&t.reply, last_request_id) {
                let frames = (0..*len).map(|f| {
                    let mut q = JointVector::zeros();
                    for j in 0..JOINT_DIM { q[j] = values[(f + j) % values.len()]; }
                    q
                }).collect();
                inputs.policy_reply = Some(ChunkReply::Chunk(PolicyChunk { request_id: id, frames, latent: None, rl_token: None, server_infer_ms: None, server_prev_total_ms: None }));
            }
            let out = core.step(&inputs, now);
            if let Some(req) = &out.policy_request { last_request_id = Some(req.id); }
            if let Some(cmd) = out.command {
                prop_assert!(cmd.is_finite(), "non-finite command at tick {}", k);
                prop_assert!(limits.contains(&cmd), "command outside limits at tick {}", k);
                if let Some(prev) = last {
                    // A bigger step is only a re-seed: control resumed and the command starts at
                    // the measured state (sanitised into the limits), where the robot is.
                    let step = cmd.max_abs_diff(&prev);
                    let reseeded = inputs.robot.as_ref().is_some_and(|r| cmd.max_abs_diff(&seeded(&r.value.q, &limits)) <= 1e-9);
                    prop_assert!(step <= max_step + 1e-9 || reseeded, "step {} > {} at tick {}", step, max_step, k);
                }
                last = Some(cmd);
            }
        }
    }
}

/// The measured state as the safety stage seeds from it: non-finite joints at mid-range, clamped.
fn seeded(q: &JointVector, limits: &dexloop::layout::JointLimits) -> JointVector {
    let mut s = *q;
    for i in 0..JOINT_DIM {
        if !s[i].is_finite() {
            s[i] = 0.5 * (limits.lower[i] + limits.upper[i]);
        }
    }
    limits.clamp(&mut s);
    s
}

#[test]
fn after_an_estop_release_the_command_starts_where_the_robot_was_moved_to() {
    let mut core = core();
    let period = core.config().control.period_ns();
    let state = |now: u64, q: JointVector| Stamped::new(now, RobotState { q, estop: false, fault: None });
    let home = JointVector::zeros();
    core.step(&ControlInputs { robot: Some(state(0, home)), ..Default::default() }, 0);
    core.step(
        &ControlInputs {
            robot: Some(state(period, home)),
            requests: vec![ControlRequest::EStop],
            ..Default::default()
        },
        period,
    );
    // While stopped, someone pushes the arm 0.8 rad away on every arm joint.
    let mut pushed = home;
    for i in 0..7 {
        pushed[i] = -0.8;
        pushed[27 + i] = 0.6;
    }
    let pushed = seeded(&pushed, &core.retargeter().joint_limits());
    for k in 2..10u64 {
        core.step(&ControlInputs { robot: Some(state(k * period, pushed)), ..Default::default() }, k * period);
    }
    let release = ControlInputs {
        robot: Some(state(10 * period, pushed)),
        requests: vec![ControlRequest::ReleaseEStop],
        ..Default::default()
    };
    core.step(&release, 10 * period);
    let max_step = core.config().safety.max_step_rad;
    for k in 11..20u64 {
        let cmd = core
            .step(&ControlInputs { robot: Some(state(k * period, pushed)), ..Default::default() }, k * period)
            .command
            .unwrap();
        // Held where the robot is, not driven back to where the e-stop froze the command.
        assert!(
            cmd.max_abs_diff(&pushed) <= max_step + 1e-9,
            "tick {k}: {} rad from the robot",
            cmd.max_abs_diff(&pushed)
        );
    }
}

#[test]
fn a_command_is_kept_near_the_measured_state() {
    let mut core = core();
    let period = core.config().control.period_ns();
    let bound = core.config().safety.max_tracking_error_rad;
    let state = |now: u64, q: JointVector| Stamped::new(now, RobotState { q, estop: false, fault: None });
    let mut inputs = ControlInputs { robot: Some(state(0, JointVector::zeros())), ..Default::default() };
    core.step(&inputs, 0);
    // The robot is held back (a collision, a slipping joint): its left shoulder stays at 0.9 rad
    // below the held command while the command holds. The command follows it to the bound.
    let mut lagging = JointVector::zeros();
    lagging[1] = -0.9;
    let lagging = seeded(&lagging, &core.retargeter().joint_limits());
    let mut cmd = JointVector::zeros();
    for k in 1..30u64 {
        inputs.robot = Some(state(k * period, lagging));
        cmd = core.step(&inputs, k * period).command.unwrap();
    }
    assert!((cmd[1] - lagging[1]).abs() <= bound + 1e-9, "{} rad from the robot", (cmd[1] - lagging[1]).abs());
}

#[test]
fn estop_freezes_the_command_until_released() {
    let mut core = core();
    let period = core.config().control.period_ns();
    let state = |now: u64| Stamped::new(now, RobotState { q: JointVector::zeros(), estop: false, fault: None });
    let mut inputs = ControlInputs { robot: Some(state(0)), ..Default::default() };
    inputs.requests.push(ControlRequest::StartPolicy);
    core.step(&inputs, 0);
    let frozen = core
        .step(
            &ControlInputs { robot: Some(state(period)), requests: vec![ControlRequest::EStop], ..Default::default() },
            period,
        )
        .command
        .unwrap();
    for k in 2..20u64 {
        let out = core.step(
            &ControlInputs {
                robot: Some(state(k * period)),
                requests: vec![ControlRequest::StartPolicy],
                ..Default::default()
            },
            k * period,
        );
        assert_eq!(out.command.unwrap(), frozen);
        assert_eq!(core.mode(), dexloop::control::Mode::EStop);
    }
}
