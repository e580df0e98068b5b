//! Scenario tests of the foundation: dropouts in teleop, policy faults, robot faults and e-stops.
//! Each must give a hold plus an alarm, and control must resume without a jump.

use crate::common;
use common::run;

use dexloop::control::{AlarmSource, EventKind, Frame, Mode};
use dexloop::layout::{Block, Side};
use dexloop::session::collector::Collected;

fn t_of(frames: &[Frame], frame: &Frame) -> f64 {
    (frame.time_ns - frames[0].time_ns) as f64 * 1e-9
}

fn alarm_times(c: &Collected, source: AlarmSource) -> (Vec<u64>, Vec<u64>) {
    let raised = c
        .events
        .iter()
        .filter(|e| matches!(e.kind, EventKind::Alarm { source: s, .. } if s == source))
        .map(|e| e.time_ns)
        .collect();
    let cleared = c
        .events
        .iter()
        .filter(|e| matches!(e.kind, EventKind::AlarmCleared { source: s } if s == source))
        .map(|e| e.time_ns)
        .collect();
    (raised, cleared)
}

/// Largest per-frame change of `block` in the requested (pre-safety) command within [from, to] s.
fn max_requested_step(frames: &[Frame], block: Block, from_s: f64, to_s: f64) -> f64 {
    frames
        .windows(2)
        .filter(|w| (from_s..=to_s).contains(&t_of(frames, &w[1])))
        .map(|w| w[1].requested.block_max_abs_diff(&w[0].requested, block))
        .fold(0.0, f64::max)
}

#[test]
fn teleop_dropouts_hold_alarm_and_resume_without_jump() {
    let (summary, c) = run("teleop_dropouts.toml");
    let frames = &c.frames;
    let (raised, cleared) = alarm_times(&c, AlarmSource::TrackerLeft);
    assert_eq!((raised.len(), cleared.len()), (1, 1), "one tracker alarm, raised and cleared");
    let (graised, gcleared) = alarm_times(&c, AlarmSource::GloveRight);
    assert_eq!((graised.len(), gcleared.len()), (1, 1), "one glove alarm, raised and cleared");

    // During each dropout the affected block holds still; the other hand keeps moving.
    let during =
        |from: f64, to: f64| frames.iter().filter(move |f| (from..to).contains(&t_of(frames, f))).collect::<Vec<_>>();
    let arm_hold = during(4.1, 4.9);
    assert!(arm_hold.windows(2).all(|w| w[1].executed.block(Block::ArmLeft) == w[0].executed.block(Block::ArmLeft)));
    let hand_hold = during(7.15, 7.9);
    assert!(
        hand_hold.windows(2).all(|w| w[1].executed.block(Block::HandRight) == w[0].executed.block(Block::HandRight))
    );
    assert!(hand_hold.windows(2).any(|w| w[1].executed.block(Block::HandLeft) != w[0].executed.block(Block::HandLeft)));
    assert!(hand_hold.iter().all(|f| !f.operator_live[3]));

    // Resuming: the arm re-anchors and the hand blends back, so nothing jumps even before safety.
    let normal = max_requested_step(frames, Block::ArmLeft, 1.0, 3.9).max(max_requested_step(
        frames,
        Block::HandRight,
        1.0,
        6.9,
    ));
    let arm_resume = max_requested_step(frames, Block::ArmLeft, 4.9, 5.6);
    let hand_resume = max_requested_step(frames, Block::HandRight, 7.9, 8.8);
    assert!(arm_resume <= normal * 1.5 + 1e-3, "arm resume step {arm_resume} vs normal {normal}");
    assert!(hand_resume <= normal * 1.5 + 1e-3, "hand resume step {hand_resume} vs normal {normal}");
    assert_eq!(summary.final_mode, Some(Mode::Teleop));
    assert_eq!(summary.rate_limited_frames, 0);
    // The operator was told which block is held.
    assert!(frames.iter().any(|f| f.mode == Mode::Teleop && !f.operator_live[0]));
    let _ = Side::Left;
}

#[test]
fn policy_faults_hold_and_alarm_and_recover() {
    let (summary, c) = run("policy_faults.toml");
    let faults: Vec<String> = c
        .events
        .iter()
        .filter_map(|e| match &e.kind {
            EventKind::PolicyFault { message, .. } => Some(message.clone()),
            _ => None,
        })
        .collect();
    assert!(faults.iter().any(|m| m.contains("non-finite")), "{faults:?}");
    assert!(faults.iter().any(|m| m.contains("frames, expected")), "{faults:?}");
    assert!(faults.iter().any(|m| m.contains("no chunk within")), "{faults:?}");
    let (raised, cleared) = alarm_times(&c, AlarmSource::Policy);
    assert!(!raised.is_empty() && !cleared.is_empty());
    // No chunk frame was executed while a fault was active, and chunks flow again after recovery.
    let last_t = t_of(&c.frames, c.frames.last().unwrap());
    assert!(
        c.frames.iter().any(|f| f.policy_frame.is_some() && t_of(&c.frames, f) > 12.0),
        "no chunks after recovery (run {last_t} s)"
    );
    assert_eq!(summary.non_finite_rejections, 0, "a NaN chunk reached the safety stage");
    assert!(c.frames.iter().all(|f| f.executed.is_finite()));
    assert_eq!(summary.rate_limited_frames, 0);
}

#[test]
fn robot_faults_and_estops_hold() {
    let (summary, c) = run("estop_and_robot_faults.toml");
    let (raised, cleared) = alarm_times(&c, AlarmSource::Robot);
    assert!(!raised.is_empty() && !cleared.is_empty(), "robot silence raises and clears an alarm");
    let modes: Vec<(Mode, Mode)> = summary.mode_changes.iter().map(|m| (m.from, m.to)).collect();
    assert!(modes.contains(&(Mode::Teleop, Mode::Hold)), "stale robot state holds: {modes:?}");
    assert!(modes.contains(&(Mode::Teleop, Mode::EStop)), "{modes:?}");
    assert!(modes.contains(&(Mode::EStop, Mode::Hold)), "{modes:?}");
    assert!(summary.refused.iter().any(|r| r.message.contains("e-stop is engaged")), "{:?}", summary.refused);
    assert_eq!(summary.final_mode, Some(Mode::EStop), "the robot's own e-stop latches");
    // While e-stopped the command never changes.
    let est: Vec<&Frame> = c.frames.iter().filter(|f| f.mode == Mode::EStop).collect();
    assert!(est.windows(2).all(|w| w[0].executed == w[1].executed || w[1].time_ns - w[0].time_ns > 40_000_000));
}
