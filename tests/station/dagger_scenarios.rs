//! DAgger scenarios on the simulated rig: rollback, alignment, takeover blend, and the faults that
//! can hit them. Each must give defined, safe behaviour and a clear event.

use crate::common;
use common::run;

use dexloop::control::{AlarmSource, ControlEvent, EventKind, Frame, Mode};
use dexloop::layout::Block;
use dexloop::session::collector::Collected;

fn find<'a>(c: &'a Collected, pred: impl Fn(&EventKind) -> bool) -> Vec<&'a ControlEvent> {
    c.events.iter().filter(|e| pred(&e.kind)).collect()
}

fn frame_at(frames: &[Frame], t_ns: u64) -> &Frame {
    frames.iter().find(|f| f.time_ns >= t_ns).unwrap()
}

#[test]
fn dagger_round_rolls_back_aligns_and_blends() {
    let (summary, c) = run("dagger_round.toml");
    let started = find(&c, |k| matches!(k, EventKind::RollbackStarted { .. }));
    assert_eq!(started.len(), 1);
    let EventKind::RollbackStarted { point_ns, frames: path_len, .. } = started[0].kind else { unreachable!() };
    let reached = find(&c, |k| matches!(k, EventKind::RollbackReached { .. }));
    assert_eq!(reached.len(), 1);
    // Back at the point: the executed command equals the one executed at the point.
    let at_point = frame_at(&c.frames, point_ns);
    let after = frame_at(&c.frames, reached[0].time_ns);
    assert!(after.executed.max_abs_diff(&at_point.executed) < 1e-9);
    assert!(path_len > 50, "reverse replay of ~2 s: {path_len} frames");
    // The second rollback (9 s) is refused: older than the window.
    assert!(summary.refused.iter().any(|r| r.message.contains("older than the window")), "{:?}", summary.refused);
    // Takeover happened aligned, after the operator matched the robot's hands.
    assert_eq!(summary.takeovers.len(), 1);
    assert!(summary.takeovers[0].aligned, "{:?}", summary.takeovers);
    let EventKind::Takeover { rollback_point_ns, .. } = find(&c, |k| matches!(k, EventKind::Takeover { .. }))[0].kind
    else {
        unreachable!()
    };
    assert_eq!(rollback_point_ns, Some(point_ns), "the correction is marked from the rollback point");
    assert_eq!(find(&c, |k| matches!(k, EventKind::BlendComplete)).len(), 1);
    let alphas: Vec<f64> = c.frames.iter().filter_map(|f| f.blend_alpha).collect();
    assert!(alphas.first() == Some(&0.0) && alphas.windows(2).all(|w| w[1] >= w[0]));
    assert_eq!(summary.final_mode, Some(Mode::Teleop));
    assert_eq!(summary.rate_limited_frames, 0, "nothing was fast enough to hit the rate limit");
    // The robot held still at the rollback point until the takeover.
    let held: Vec<&Frame> =
        c.frames.iter().filter(|f| f.time_ns > reached[0].time_ns && f.mode == Mode::Hold).collect();
    assert!(held.windows(2).all(|w| w[0].executed == w[1].executed));
}

#[test]
fn takeover_during_rollback_stops_the_rollback_and_blends() {
    let (summary, c) = run("dagger_takeover_during_rollback.toml");
    assert!(
        summary.refused.iter().any(|r| r.message.contains("rollback aborted by takeover")),
        "{:?}",
        summary.refused
    );
    assert!(find(&c, |k| matches!(k, EventKind::RollbackReached { .. })).is_empty());
    let EventKind::Takeover { rollback_point_ns, .. } = find(&c, |k| matches!(k, EventKind::Takeover { .. }))[0].kind
    else {
        unreachable!()
    };
    assert_eq!(rollback_point_ns, None, "an aborted rollback marks no correction start");
    assert!(summary.mode_changes.iter().any(|m| m.from == Mode::Rollback && m.to == Mode::Blend));
    assert_eq!(summary.rate_limited_frames, 0);
}

#[test]
fn glove_dropout_and_estop_during_blend_are_safe() {
    let (summary, c) = run("dagger_blend_faults.toml");
    let dropout = find(&c, |k| matches!(k, EventKind::Alarm { source: AlarmSource::GloveRight, .. }));
    assert_eq!(dropout.len(), 1, "one glove alarm during the blend");
    // While the glove is out, its hand holds; the blend finishes after it returns, without jumps.
    let t0 = dropout[0].time_ns;
    let out: Vec<&Frame> = c.frames.iter().filter(|f| f.time_ns >= t0 && f.time_ns < t0 + 400_000_000).collect();
    assert!(out.windows(2).all(|w| w[0].executed.block(Block::HandRight) == w[1].executed.block(Block::HandRight)));
    assert!(out.iter().all(|f| f.mode == Mode::Blend));
    assert!(summary.mode_changes.iter().any(|m| m.from == Mode::Blend && m.to == Mode::Teleop));
    // E-stop during the second blend: frozen to the end.
    assert!(summary.mode_changes.iter().any(|m| m.from == Mode::Blend && m.to == Mode::EStop));
    assert_eq!(summary.final_mode, Some(Mode::EStop));
    let frozen: Vec<&Frame> = c.frames.iter().filter(|f| f.mode == Mode::EStop).collect();
    assert!(frozen.len() > 60 && frozen.windows(2).all(|w| w[0].executed == w[1].executed));
    assert_eq!(summary.rate_limited_frames, 0);
}
