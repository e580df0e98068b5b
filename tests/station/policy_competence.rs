//! `serve-policy --task hold --competence C`: over many episodes (one client connection each),
//! about C of them succeed on the simulated marker-holding task, run through the real websocket,
//! control core and sim robot.

use crate::common;
use dexloop::control::Frame;
use dexloop::policy::{ServeOptions, serve, sim_policy_for};
use dexloop::sim::hold_task::{HoldTask, HoldTaskSpec};

fn held_to_the_end(frames: &[Frame]) -> bool {
    // The task's success criterion, applied to the robot's measured hand.
    let mut task = HoldTask::new(HoldTaskSpec { drift_start_s: 0.0, drift_rad_per_s: 0.0 });
    for f in frames {
        if let Some(m) = &f.measured {
            task.step(&m.value, f.time_ns);
        }
    }
    task.holding()
}

#[test]
fn competence_sets_the_success_rate() {
    let server =
        serve("127.0.0.1:0".parse().unwrap(), sim_policy_for("hold", 3, 0.5), ServeOptions::default()).unwrap();
    let episodes = 16;
    let mut successes = 0;
    for _ in 0..episodes {
        let mut options = common::options("remote_policy.toml");
        options.policy_url = Some(server.url());
        let (_, collected) = common::run_collected(&options);
        if held_to_the_end(&collected.frames) {
            successes += 1;
        }
    }
    let rate = successes as f64 / episodes as f64;
    assert!((0.25..=0.75).contains(&rate), "success rate {rate} for competence 0.5");
    assert_eq!(server.connections(), episodes as u64);
    server.shutdown();
}
