//! Property tests of the DAgger takeover: over random policy trajectories, operator gestures and
//! takeover moments, the executed hand command stays continuous across the switch (within the rate
//! limit and the blend's own slope bound), alpha runs from 0 to 1 over tau_b, and the recorded
//! operator command is the live one at every frame.

use dexloop::config::{RigConfig, SessionConfig};
use dexloop::control::{ChunkReply, ControlCore, ControlInputs, ControlRequest, Frame, Mode, PolicyChunk};
use dexloop::devices::{GloveSample, RobotState, Stamped, TrackerPose};
use dexloop::layout::{Block, HAND_DOF, JointVector, Side};
use dexloop::retarget::Retargeter;
use nalgebra::{UnitQuaternion, Vector3};
use proptest::prelude::*;
use std::path::Path;

fn core() -> ControlCore {
    let rig_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("devices/sim.toml");
    let (rig, dir) = RigConfig::load(&rig_path).unwrap();
    ControlCore::new(SessionConfig::default(), Retargeter::from_rig(&rig, &dir).unwrap())
}

#[derive(Clone, Debug)]
struct Case {
    /// Policy hand targets (rad) and speeds for the chunks.
    policy_target: Vec<f64>,
    /// Operator gesture: base posture and a slow drift.
    gesture: Vec<f64>,
    drift_hz: f64,
    takeover_tick: u64,
}

fn case() -> impl Strategy<Value = Case> {
    (
        prop::collection::vec(0.0..1.4f64, HAND_DOF),
        prop::collection::vec(0.0..1.4f64, HAND_DOF),
        0.05..0.5f64,
        40u64..160,
    )
        .prop_map(|(policy_target, gesture, drift_hz, takeover_tick)| Case {
            policy_target,
            gesture,
            drift_hz,
            takeover_tick,
        })
}

fn glove(c: &Case, t_s: f64) -> GloveSample {
    let mut angles = [0.0; HAND_DOF];
    for j in 0..HAND_DOF {
        angles[j] = c.gesture[j] + 0.2 * (std::f64::consts::TAU * c.drift_hz * t_s + j as f64).sin();
    }
    GloveSample { angles_rad: angles, confidence: [1.0; HAND_DOF], device_time_us: None }
}

fn run(c: &Case) -> (Vec<Frame>, Vec<[f64; HAND_DOF]>, ControlCore) {
    let mut core = core();
    let period = core.config().control.period_ns();
    let horizon = core.config().chunk.horizon;
    let mut q = JointVector::zeros();
    let limits = core.retargeter().joint_limits();
    limits.clamp(&mut q);
    let tracker =
        TrackerPose { position_m: Vector3::new(0.3, 0.2, 1.0), orientation: UnitQuaternion::identity(), valid: true };
    let mut frames = Vec::new();
    let mut live_hands = Vec::new();
    let mut pending: Option<u64> = None;
    for k in 0..(c.takeover_tick + 120) {
        let now = 1_000_000_000 + k * period;
        let t_s = k as f64 * period as f64 * 1e-9;
        let g = glove(c, t_s);
        let mut inputs = ControlInputs {
            robot: Some(Stamped::new(now, RobotState { q, estop: false, fault: None })),
            trackers: [Some(Stamped::new(now, tracker)), Some(Stamped::new(now, tracker))],
            gloves: [Some(Stamped::new(now, g)), Some(Stamped::new(now, g))],
            ..Default::default()
        };
        if k == 1 {
            inputs.requests.push(ControlRequest::StartPolicy);
        }
        if k == c.takeover_tick {
            inputs.requests.push(ControlRequest::Takeover);
        }
        if let Some(id) = pending.take() {
            // The policy moves the hands towards its target along a chunk that starts at q0.
            let frames = (1..=horizon)
                .map(|f| {
                    let mut cmd = q;
                    for side in Side::BOTH {
                        let r = Block::hand(side).joint_range();
                        for j in 0..HAND_DOF {
                            cmd[r.start + j] +=
                                (f as f64 / horizon as f64) * 0.5 * (c.policy_target[j] - q[r.start + j]);
                        }
                    }
                    cmd
                })
                .collect();
            inputs.policy_reply = Some(ChunkReply::Chunk(PolicyChunk {
                request_id: id,
                frames,
                latent: None,
                rl_token: None,
                server_infer_ms: None,
                server_prev_total_ms: None,
            }));
        }
        let out = core.step(&inputs, now);
        if let Some(r) = out.policy_request {
            pending = Some(r.id);
        }
        if let Some(cmd) = out.command {
            q = cmd;
        }
        if let Some(f) = out.frame {
            live_hands.push(core.retargeter().hand_command(Side::Right, &g));
            frames.push(f);
        }
    }
    (frames, live_hands, core)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn takeover_is_continuous_and_records_the_live_command(c in case()) {
        let (frames, live, core) = run(&c);
        let max_step = core.config().safety.max_step_rad;
        let blend_s = core.config().dagger.blend_s;
        let dt = core.config().control.period_ns() as f64 * 1e-9;
        let start = frames.iter().position(|f| f.mode == Mode::Blend).expect("takeover happened");
        let hand = Block::HandRight;
        let q_hold = frames[start - 1].executed;
        // alpha(0) = 0: the first blend frame still sends q_hold.
        prop_assert_eq!(frames[start].blend_alpha, Some(0.0));
        prop_assert!(frames[start].requested.block_max_abs_diff(&q_hold, hand) < 1e-12);
        // alpha reaches 1 after tau_b and the blend hands over to teleop.
        let done = frames.iter().position(|f| f.mode == Mode::Teleop).expect("blend completed");
        let blend_frames = done - start;
        prop_assert!(((blend_frames as f64 * dt) - blend_s).abs() <= 2.0 * dt, "blend took {} frames", blend_frames);
        // The blend's own slope bound: d/dt[(1-a) q_hold + a q_live] <= |q_live - q_hold| / tau_b + |dq_live/dt|.
        let gap = (start..done).map(|i| frames[i].operator.block_max_abs_diff(&q_hold, hand)).fold(0.0, f64::max);
        let live_step = (start + 1..done).map(|i| frames[i].operator.block_max_abs_diff(&frames[i - 1].operator, hand)).fold(0.0, f64::max);
        let slope_bound = gap * dt / blend_s + live_step + 1e-9;
        for i in start + 1..frames.len() {
            let step = frames[i].executed.block_max_abs_diff(&frames[i - 1].executed, hand);
            prop_assert!(step <= max_step + 1e-12, "frame {}: step {} above rate limit", i, step);
            let requested = frames[i].requested.block_max_abs_diff(&frames[i - 1].requested, hand);
            if i < done {
                prop_assert!(requested <= slope_bound, "frame {}: blend step {} above slope bound {}", i, requested, slope_bound);
            }
        }
        // The recorded operator command is the live (retargeted) command, never the blended one.
        for (f, l) in frames.iter().zip(&live) {
            prop_assert_eq!(f.operator.block(hand), &l[..]);
        }
        prop_assert!(frames[start..].iter().all(|f| f.intervention));
        prop_assert!(frames[..start].iter().all(|f| !f.intervention));
    }
}

/// Drive a core from a hold with a stationary robot, returning the refusal reasons of `requests`.
fn refusals(requests: &[(u64, ControlRequest)], ticks: u64) -> Vec<String> {
    let mut core = core();
    let period = core.config().control.period_ns();
    let mut reasons = Vec::new();
    for k in 0..ticks {
        let now = k * period;
        let mut inputs = ControlInputs {
            robot: Some(Stamped::new(now, RobotState { q: JointVector::zeros(), estop: false, fault: None })),
            ..Default::default()
        };
        inputs.requests = requests.iter().filter(|(t, _)| *t == k).map(|(_, r)| r.clone()).collect();
        for e in core.step(&inputs, now).events {
            if let dexloop::control::EventKind::Refused { reason, .. } = e.kind {
                reasons.push(reason);
            }
        }
    }
    reasons
}

#[test]
fn rollback_refusals_name_the_reason() {
    let r = refusals(&[(0, ControlRequest::Rollback { offset_s: 1.0 })], 2);
    assert_eq!(r, vec!["the rollback window is empty".to_string()]);
    let r = refusals(&[(30, ControlRequest::Rollback { offset_s: 4.0 })], 32);
    assert_eq!(r.len(), 1);
    assert!(r[0].contains("older than the window"), "{r:?}");
}
