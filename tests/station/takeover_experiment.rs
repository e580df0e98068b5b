//! The sim shows the DAgger mechanism matters: over seeded takeovers on the marker-holding task,
//! rollback + alignment + blend beats direct switching on every reported metric.

use dexloop::experiment::takeover::run_experiment;
use dexloop::session::station::LoadedRig;
use std::path::Path;

#[test]
fn rollback_align_blend_beats_direct_switching() {
    let rig = LoadedRig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("devices/sim.toml")).unwrap();
    let report = run_experiment(&rig, 8).unwrap();
    let (d, b) = (&report.direct, &report.rollback_align_blend);
    assert!(b.mean_peak_requested_step_rad < 0.5 * d.mean_peak_requested_step_rad, "{d:?} vs {b:?}");
    assert!(b.mean_rate_limited_frames < d.mean_rate_limited_frames, "{d:?} vs {b:?}");
    assert!(b.mean_realignment_s < d.mean_realignment_s, "{d:?} vs {b:?}");
    assert!(b.success_rate >= d.success_rate + 0.5, "{d:?} vs {b:?}");
    assert!(report.favours_blend);
    assert!(
        report
            .runs
            .iter()
            .filter(|r| r.variant != dexloop::experiment::takeover::TakeoverVariant::Direct)
            .all(|r| r.aligned_at_takeover)
    );
}

/// On the physics rig the operator picks the marker up by teleoperation, the policy's grip drifts
/// open in MuJoCo, and the marker itself says whether the takeover saved it: switching straight to
/// the operator's resting hand opens the fingers and drops it where the paper's way keeps it.
#[test]
fn on_physics_the_blend_keeps_the_marker_that_direct_switching_drops() {
    let rig = LoadedRig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("devices/sim_physics.toml")).unwrap();
    // Seeds 0-4: direct switching keeps the marker on 2 of them, the paper's way on 3 (over
    // seeds 0-49, 14 of 47 against 32 of 47; README).
    let report = run_experiment(&rig, 5).unwrap();
    assert_eq!(report.task, "physics-hold-marker");
    let (d, b) = (&report.direct, &report.rollback_align_blend);
    assert!(d.runs >= 2 && d.runs == b.runs, "{report:?}");
    assert!(b.mean_peak_requested_step_rad < 0.1 * d.mean_peak_requested_step_rad, "{d:?} vs {b:?}");
    assert!(b.mean_rate_limited_frames < d.mean_rate_limited_frames, "{d:?} vs {b:?}");
    assert!(b.mean_realignment_s < d.mean_realignment_s, "{d:?} vs {b:?}");
    assert!(b.success_rate > d.success_rate && d.success_rate < 1.0, "{d:?} vs {b:?}");
    // The first seed again gives the same two runs: physics steps on the virtual clock.
    let again = run_experiment(&rig, 1).unwrap();
    assert_eq!(again.runs[..], report.runs[..2]);
}
