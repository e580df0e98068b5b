//! Policy episodes through the real websocket against the simulated policy server, with the server
//! misbehaving: NaN actions, a wrong action dimension, garbage, a traceback, a dropped connection
//! and a hang. Each gives a hold, an alarm and a recorded fault; nothing bad is executed; chunks
//! flow again afterwards (the client reconnects after the dropped connection).

use crate::common;
use dexloop::control::{AlarmSource, EventKind};
use dexloop::policy::{FaultPlan, InjectedFault, ScriptedSimPolicy, ServeOptions, serve};
use std::net::SocketAddr;
use std::time::Duration;

#[test]
fn remote_faults_hold_alarm_and_recover() {
    let plan = FaultPlan::none()
        .at(3, InjectedFault::NanActions)
        .at(5, InjectedFault::WrongActionDim(40))
        .at(7, InjectedFault::Garbage)
        .at(9, InjectedFault::TextError("RuntimeError: CUDA out of memory".into()))
        .at(11, InjectedFault::CloseConnection)
        .at(13, InjectedFault::Hang(Duration::from_secs(3)));
    let options = ServeOptions { faults: plan, ..ServeOptions::default() };
    let addr: SocketAddr = "127.0.0.1:0".parse().unwrap();
    let server = serve(addr, Box::new(ScriptedSimPolicy::new("hold", 1)), options).unwrap();

    let mut headless = common::options("remote_policy.toml");
    headless.policy_url = Some(server.url());
    let (summary, c) = common::run_collected(&headless);

    let faults: Vec<&str> = c
        .events
        .iter()
        .filter_map(|e| match &e.kind {
            EventKind::PolicyFault { message, .. } => Some(message.as_str()),
            _ => None,
        })
        .collect();
    let has = |needle: &str| faults.iter().any(|m| m.contains(needle));
    assert!(has("non-finite"), "{faults:?}");
    assert!(has("malformed") || has("Malformed") || has("columns"), "{faults:?}");
    assert!(has("CUDA out of memory"), "{faults:?}");
    assert!(has("within") || has("timed out") || has("timeout"), "{faults:?}");
    assert!(faults.len() >= 6, "{faults:?}");
    let raised =
        c.events.iter().filter(|e| matches!(e.kind, EventKind::Alarm { source: AlarmSource::Policy, .. })).count();
    let cleared =
        c.events.iter().filter(|e| matches!(e.kind, EventKind::AlarmCleared { source: AlarmSource::Policy })).count();
    assert!(raised >= 3 && cleared >= 3, "raised {raised}, cleared {cleared}");
    assert!(c.frames.iter().all(|f| f.executed.is_finite()));
    assert_eq!(summary.non_finite_rejections, 0);
    // The scripted server's trajectory is indexed by request count, so skipped requests make it jump:
    // the safety stage must cut those jumps to the rate limit.
    assert!(summary.max_command_step_rad <= std::f64::consts::PI / 18.0 + 1e-9);
    let last_chunk = c.frames.iter().rev().find(|f| f.policy_frame.is_some()).map(|f| f.time_ns).unwrap();
    let last_fault =
        c.events.iter().rev().find(|e| matches!(e.kind, EventKind::PolicyFault { .. })).map(|e| e.time_ns).unwrap();
    assert!(last_chunk > last_fault, "chunks resume after the last fault");
    assert!(server.connections() >= 2, "the client reconnected after the dropped connection");
    server.shutdown();
}
