//! The glove calibration flow: the operator holds a flat hand, a fist and a spread hand in turn;
//! glove samples from each are averaged and a per-joint map is fitted for both hands. The GUI shows
//! the same steps; `dexloop calibrate` runs them on the simulated operator.

use crate::clock::{NS_PER_S, secs_to_ns};
use crate::devices::{GloveSample, Gloves};
use crate::layout::Side;
use crate::retarget::glove::{CalibrationError, CalibrationPose, GloveCalibration, fit_hand_map};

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
