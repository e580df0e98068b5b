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
