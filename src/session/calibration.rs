//! The glove calibration flow: the operator holds a flat hand, a fist and a spread hand in turn;
//! glove samples from each are averaged and a per-joint map is fitted for both hands. The GUI shows
//! the same steps; `dexloop calibrate` runs them on the simulated operator. Wuji Gloves bring their
//! own flow, run by their SDK in the bridge ([`calibrate_through_bridge`]); the station's map is then
//! the identity, since the bridge already sends Wuji Hand joints.

use crate::clock::{Clock, NS_PER_S, RealClock, ns_to_secs, secs_to_ns};
use crate::devices::{GloveSample, Gloves};
use crate::drivers::device_report::CalibrationProgress;
use crate::drivers::glove_link::GloveLink;
use crate::layout::Side;
use crate::retarget::glove::{CalibrationError, CalibrationPose, GloveCalibration, fit_hand_map};
use std::sync::Arc;

/// How long each pose is sampled, and how long the operator gets to settle into it first.
#[derive(Clone, Copy, Debug)]
pub(crate) struct CalibrationTiming {
    pub settle_s: f64,
    pub hold_s: f64,
    pub sample_rate_hz: f64,
}

impl Default for CalibrationTiming {
    fn default() -> Self {
        CalibrationTiming { settle_s: 0.5, hold_s: 1.0, sample_rate_hz: 60.0 }
    }
}

/// Run the three poses on `gloves`, starting at `start_ns`. `prompt` is called as each pose begins
/// (the GUI shows it; the simulated operator obeys it) and `sleep_until` waits for a time.
pub(crate) fn calibrate_gloves(
    gloves: &mut dyn Gloves,
    glove_name: &str,
    start_ns: u64,
    timing: CalibrationTiming,
    mut prompt: impl FnMut(CalibrationPose),
    mut sleep_until: impl FnMut(u64),
) -> Result<GloveCalibration, CalibrationError> {
    let mut samples: [[Vec<GloveSample>; 3]; 2] = Default::default();
    let step_ns = (NS_PER_S as f64 / timing.sample_rate_hz) as u64;
    let mut t = start_ns;
    for (p, pose) in CalibrationPose::ALL.iter().enumerate() {
        prompt(*pose);
        t += secs_to_ns(timing.settle_s);
        let end = t + secs_to_ns(timing.hold_s);
        let mut last_capture = [None; 2];
        while t < end {
            sleep_until(t);
            for side in Side::BOTH {
                if let Some(s) = gloves.latest(side, t)
                    && last_capture[side.index()] != Some(s.capture_ns)
                {
                    last_capture[side.index()] = Some(s.capture_ns);
                    samples[side.index()][p].push(s.value);
                }
            }
            t += step_ns;
        }
    }
    let fit = |side: Side| {
        let s = &samples[side.index()];
        fit_hand_map(side, &s[0], &s[1], &s[2])
    };
    Ok(GloveCalibration {
        version: GloveCalibration::VERSION,
        glove: glove_name.to_string(),
        left: fit(Side::Left)?,
        right: fit(Side::Right)?,
    })
}

/// `dexloop calibrate`: the three poses on the rig's simulated operator, saved to `out` (default:
/// the rig's calibration file). `prompt` hears each pose as it begins. Returns where it saved.
pub(crate) fn calibrate_sim_gloves(
    rig: &super::station::LoadedRig,
    out: Option<&std::path::Path>,
    mut prompt: impl FnMut(CalibrationPose),
) -> anyhow::Result<std::path::PathBuf> {
    use crate::config::{GlovesConfig, TrackersConfig};
    use crate::sim::operator::{SharedOperator, SimOperator};
    let GlovesConfig::Sim { rate_hz: glove_hz } = rig.config.gloves else {
        anyhow::bail!(
            "dexloop calibrate drives the simulated gloves; rig {} has real ones (gloves.kind)",
            rig.path.display()
        );
    };
    let TrackersConfig::Sim { rate_hz: tracker_hz } = rig.config.trackers else {
        anyhow::bail!(
            "dexloop calibrate needs simulated trackers; rig {} has real ones (trackers.kind)",
            rig.path.display()
        );
    };
    let operator = SharedOperator::new(SimOperator::new(rig.config.operator.clone(), 0, tracker_hz, glove_hz));
    let mut gloves = operator.clone();
    let calibration = calibrate_gloves(
        &mut gloves,
        &format!("sim-glove-{}", rig.config.operator.glove_serial),
        0,
        CalibrationTiming::default(),
        |pose| {
            prompt(pose);
            operator.with(|o| o.hold_pose(Some(pose)));
        },
        |_| {},
    )?;
    let path = out.map(std::path::Path::to_path_buf).unwrap_or_else(|| rig.dir.join(&rig.config.calibration.gloves));
    calibration.save(&path)?;
    Ok(path)
}

/// How long a bridge may take to be heard at all (it may be starting), and to answer a request
/// (its first connection attempt may still be under way).
const BRIDGE_HEARD_S: f64 = 10.0;
const BRIDGE_ANSWER_S: f64 = 15.0;

/// Run the glove bridge's own calibration flow for each of `sides` in turn, through `link`,
/// reporting each new progress line; the SDK's result per side. An absent glove, a bridge that is
/// not there or does not answer, a failed flow and `timeout_s` are errors in words.
pub(crate) fn calibrate_through_bridge(
    link: &GloveLink,
    sides: &[Side],
    timeout_s: f64,
    clock: &dyn Clock,
    mut progress: impl FnMut(Side, &CalibrationProgress),
) -> anyhow::Result<Vec<(Side, String)>> {
    let start = clock.now_ns();
    let elapsed = |clock: &dyn Clock| ns_to_secs(clock.now_ns().saturating_sub(start));
    while link.peer().is_none() {
        anyhow::ensure!(
            elapsed(clock) < BRIDGE_HEARD_S,
            "no glove bridge heard within {BRIDGE_HEARD_S} s: start devices/bridges/wuji_glove_udp_bridge.py --to <gloves.bind>"
        );
        clock.sleep_until_ns(clock.now_ns() + POLL_NS);
    }
    let mut results = Vec::new();
    for &side in sides {
        let id = link.request_calibration(side).map_err(anyhow::Error::msg)?;
        let asked = clock.now_ns();
        let mut last = None;
        loop {
            if let Some(p) = link.calibration(side, id) {
                if last.as_ref() != Some(&p) {
                    progress(side, &p);
                }
                match p.state.as_str() {
                    "done" => {
                        results.push((side, p.result.clone().unwrap_or_default()));
                        break;
                    }
                    "failed" => anyhow::bail!(
                        "the {} glove's calibration failed: {}",
                        side.name(),
                        p.result.as_deref().unwrap_or("no reason given")
                    ),
                    _ => {}
                }
                last = Some(p);
            } else if ns_to_secs(clock.now_ns().saturating_sub(asked)) > BRIDGE_ANSWER_S {
                anyhow::bail!(
                    "the glove bridge did not answer the {} glove's calibration request within {BRIDGE_ANSWER_S} s ({})",
                    side.name(),
                    bridge_says(link, side)
                );
            }
            anyhow::ensure!(
                elapsed(clock) < timeout_s,
                "the glove calibration took longer than {timeout_s} s ({})",
                bridge_says(link, side)
            );
            clock.sleep_until_ns(clock.now_ns() + POLL_NS);
        }
    }
    Ok(results)
}

const POLL_NS: u64 = 50_000_000;

/// What the bridge last reported of `side`'s glove, for an error message.
fn bridge_says(link: &GloveLink, side: Side) -> String {
    link.reported(side).map_or_else(|| format!("the bridge reported no {} glove", side.name()), |r| r.line())
}

/// The station's map after a bridge calibrated the gloves: the identity, named after the gloves'
/// serials as the bridge reports them (so a recording's calibration hash tells them apart).
pub(crate) fn identity_after_bridge(link: &GloveLink) -> GloveCalibration {
    let serial = |side: Side| link.reported(side).and_then(|r| r.serial).unwrap_or_else(|| "unknown".into());
    GloveCalibration::identity(&format!("wuji-glove {} {}", serial(Side::Left), serial(Side::Right)))
}

/// `dexloop calibrate` on a rig with Wuji Gloves: the SDK's flow for `sides` through the bridge,
/// then the identity map saved to `out` (default: the rig's calibration file).
pub(crate) fn calibrate_wuji_gloves(
    rig: &super::station::LoadedRig,
    out: Option<&std::path::Path>,
    sides: &[Side],
    timeout_s: f64,
    mut progress: impl FnMut(Side, &CalibrationProgress),
) -> anyhow::Result<std::path::PathBuf> {
    let clock: Arc<dyn Clock> = Arc::new(RealClock::default());
    let gloves = super::rig::udp_gloves_of(&rig.config, clock.clone())?;
    let link = gloves.link.as_ref().ok_or_else(|| anyhow::anyhow!("the glove receiver has no way back"))?;
    for (side, result) in calibrate_through_bridge(link, sides, timeout_s, clock.as_ref(), &mut progress)? {
        eprintln!("calibration: {} glove done: {result}", side.name());
    }
    let path = out.map(std::path::Path::to_path_buf).unwrap_or_else(|| rig.dir.join(&rig.config.calibration.gloves));
    identity_after_bridge(link).save(&path)?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::SimOperatorConfig;
    use crate::sim::operator::{SharedOperator, SimOperator};

    #[test]
    fn recovers_the_simulated_gloves_hidden_model() {
        let op = SharedOperator::new(SimOperator::new(SimOperatorConfig::default(), 9, 90.0, 120.0));
        let mut gloves = op.clone();
        let cal = calibrate_gloves(
            &mut gloves,
            "sim",
            0,
            CalibrationTiming::default(),
            |pose| op.with(|o| o.hold_pose(Some(pose))),
            |_| {},
        )
        .unwrap();
        for side in Side::BOTH {
            let truth = op.with(|o| *o.sensor_model(side));
            let map = cal.hand(side);
            for j in 0..20 {
                assert!(
                    (map.gain[j] - truth.gain[j]).abs() < 0.05,
                    "{side:?} joint {j}: gain {} vs {}",
                    map.gain[j],
                    truth.gain[j]
                );
                assert!(
                    (map.offset_rad[j] - truth.offset_rad[j]).abs() < 0.03,
                    "{side:?} joint {j}: offset {} vs {}",
                    map.offset_rad[j],
                    truth.offset_rad[j]
                );
            }
        }
    }
}
