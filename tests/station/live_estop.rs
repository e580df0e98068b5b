//! The e-stop of a live session has its own line: a full command inbox cannot refuse it.

use dexloop::control::{ControlRequest, Mode};
use dexloop::session::control_loop::LoopCommand;
use dexloop::session::live::{LiveOptions, LiveSession};
use dexloop::session::station::ClockKind;
use std::path::Path;

#[test]
fn an_estop_gets_through_a_full_inbox() {
    let dir = tempfile::tempdir().unwrap();
    let rig = Path::new(env!("CARGO_MANIFEST_DIR")).join("devices/sim.toml");
    let mut options =
        LiveOptions::console(&rig, Default::default(), Some(dir.path().to_path_buf()), Some("estop".into()));
    options.clock = ClockKind::Virtual;
    let mut live = LiveSession::open(options).unwrap();
    live.send(LoopCommand::Control(ControlRequest::EngageTeleop)).unwrap();
    live.advance_s(0.5);
    assert_eq!(live.snapshot().unwrap().mode, Mode::Teleop);
    // The loop has not ticked since: the inbox fills up and refuses what comes next.
    let mut sent = 0;
    while live.send(LoopCommand::Control(ControlRequest::EngageTeleop)).is_ok() {
        sent += 1;
        assert!(sent < 10_000, "the inbox never filled");
    }
    let refused = live.send(LoopCommand::Control(ControlRequest::Hold)).unwrap_err().to_string();
    assert!(refused.contains("inbox is full"), "{refused}");
    // The e-stop still gets through, and acts before anything queued.
    live.send(LoopCommand::Control(ControlRequest::EStop)).unwrap();
    live.advance_s(0.04); // one tick
    assert_eq!(live.snapshot().unwrap().mode, Mode::EStop);
    live.advance_s(0.2);
    assert_eq!(live.snapshot().unwrap().mode, Mode::EStop, "the queued teleop requests were refused");
    live.shutdown().unwrap();
}
