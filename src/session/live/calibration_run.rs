//! The glove calibration flow run from the console: flat, fist and spread in turn on its own
//! named thread (it waits between poses), with its progress in a latest-value slot and the result
//! saved to the rig's calibration file under `devices/`. The simulated operator obeys the prompts;
//! Wuji Gloves run their SDK's own flow in their bridge, followed here step by step; other real
//! gloves are calibrated with `dexloop calibrate` on their own rig.

use crate::clock::Clock;
use crate::devices::slot::LatestSlot;
use crate::drivers::glove_link::GloveLink;
use crate::layout::Side;
use crate::retarget::glove::CalibrationPose;
use crate::session::calibration::{
    CalibrationTiming, calibrate_gloves, calibrate_through_bridge, identity_after_bridge,
};
use crate::sim::operator::SharedOperator;
use std::path::PathBuf;
use std::sync::Arc;

/// Where the flow stands.
#[derive(Clone, Debug, Default, PartialEq)]
pub enum CalibrationStatus {
    #[default]
    Idle,
    /// The operator is asked to hold this pose.
    Holding(CalibrationPose),
    /// The glove bridge runs its SDK's flow; its newest progress line.
    Bridge(String),
    Saved(PathBuf),
    Failed(String),
}

/// Starts the flow and reports on it.
pub struct CalibrationRun {
    operator: Option<SharedOperator>,
    bridge: Option<GloveLink>,
    glove_name: String,
    out: PathBuf,
    clock: Arc<dyn Clock>,
    status: LatestSlot<CalibrationStatus>,
}

impl CalibrationRun {
    pub(super) fn new(
        operator: Option<SharedOperator>,
        bridge: Option<GloveLink>,
        glove_name: String,
        out: PathBuf,
        clock: Arc<dyn Clock>,
    ) -> Self {
        CalibrationRun { operator, bridge, glove_name, out, clock, status: LatestSlot::default() }
    }

    /// The gloves calibrate through their bridge's SDK flow (not the station's three poses).
    pub fn by_bridge(&self) -> bool {
        self.operator.is_none() && self.bridge.is_some()
    }

    /// The bridge's flow for both hands on the `calibration` thread, then the identity map saved.
    fn start_bridge(&self, link: GloveLink) -> anyhow::Result<()> {
        let (status, clock, out) = (self.status.clone(), self.clock.clone(), self.out.clone());
        status.put(CalibrationStatus::Bridge("asking the glove bridge".into()));
        std::thread::Builder::new().name("calibration".into()).spawn(move || {
            let report = |side: Side, p: &crate::drivers::device_report::CalibrationProgress| {
                status.put(CalibrationStatus::Bridge(format!("{side:?} glove: {}", p.line())))
            };
            let outcome = calibrate_through_bridge(&link, &Side::BOTH, 900.0, clock.as_ref(), report)
                .and_then(|_| Ok(identity_after_bridge(&link).save(&out)?));
            status.put(match outcome {
                Ok(()) => CalibrationStatus::Saved(out),
                Err(e) => CalibrationStatus::Failed(format!("{e:#}")),
            });
        })?;
        Ok(())
    }

    pub fn status(&self) -> CalibrationStatus {
        self.status.get().unwrap_or_default()
    }

    /// Start the flow on the `calibration` thread. The poses are timed on the session clock: a
    /// virtual clock samples them at once, a real one gives the operator time to hold each.
    pub fn start(&self) -> anyhow::Result<()> {
        if let CalibrationStatus::Holding(_) | CalibrationStatus::Bridge(_) = self.status() {
            anyhow::bail!("a calibration is already running");
        }
        if let (None, Some(link)) = (&self.operator, &self.bridge) {
            return self.start_bridge(link.clone());
        }
        let Some(operator) = self.operator.clone() else {
            anyhow::bail!("this rig's gloves are real: calibrate them with `dexloop calibrate --rig <rig>`");
        };
        let (status, clock, out, glove_name) =
            (self.status.clone(), self.clock.clone(), self.out.clone(), self.glove_name.clone());
        status.put(CalibrationStatus::Holding(CalibrationPose::Flat));
        std::thread::Builder::new().name("calibration".into()).spawn(move || {
            let mut gloves = operator.clone();
            let start_ns = clock.now_ns();
            let result = calibrate_gloves(
                &mut gloves,
                &glove_name,
                start_ns,
                CalibrationTiming::default(),
                |pose| {
                    status.put(CalibrationStatus::Holding(pose));
                    operator.with(|o| o.hold_pose(Some(pose)));
                },
                |t| {
                    if !clock.is_virtual() {
                        clock.sleep_until_ns(t)
                    }
                },
            );
            operator.with(|o| o.hold_pose(None));
            let outcome = result.map_err(|e| e.to_string()).and_then(|c| c.save(&out).map_err(|e| e.to_string()));
            status.put(match outcome {
                Ok(()) => CalibrationStatus::Saved(out),
                Err(e) => CalibrationStatus::Failed(e),
            });
        })?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::RealClock;
    use crate::drivers::device_report::{CalibrateRequest, CalibrationProgress, ReportedDevice, encode_report};
    use std::time::{Duration, Instant};

    #[test]
    fn the_consoles_flow_runs_the_bridges_calibration_and_saves_the_identity() {
        // The console's button on a Wuji rig: no simulated operator, a glove bridge on the link.
        // A peer answers as the bridge does (the bridge itself runs against the real SDK in
        // tests/station/wuji_glove_bridge.rs).
        let clock: Arc<dyn Clock> = Arc::new(RealClock::default());
        let gloves = crate::drivers::udp_glove::udp_gloves("127.0.0.1:0", None, clock.clone()).unwrap();
        let to = gloves.local_addr.unwrap();
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("gloves.toml");
        let run = CalibrationRun::new(None, gloves.link.clone(), "unused".into(), out.clone(), clock);
        assert!(run.by_bridge());
        let peer = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        peer.set_read_timeout(Some(Duration::from_millis(20))).unwrap();
        let report = |side: &str, calibration| ReportedDevice {
            device: "wuji_glove".into(),
            side: Some(side.into()),
            state: "connected".into(),
            serial: Some(format!("WG-{side}")),
            calibration,
            ..Default::default()
        };
        for side in ["left", "right"] {
            peer.send_to(&encode_report(&report(side, None)), to).unwrap();
        }
        std::thread::sleep(Duration::from_millis(50));
        run.start().unwrap();
        assert!(run.start().is_err(), "one flow at a time");
        let (mut seen_running, t0) = (false, Instant::now());
        while t0.elapsed() < Duration::from_secs(10) {
            let mut buf = [0u8; 64];
            if let Ok((n, _)) = peer.recv_from(&mut buf) {
                let r = CalibrateRequest::decode(&buf[..n]).unwrap();
                let side = if r.side == Side::Left { "left" } else { "right" };
                for state in ["running", "done"] {
                    let p = CalibrationProgress {
                        request_id: r.request_id,
                        state: state.into(),
                        step_total: 3,
                        ..Default::default()
                    };
                    peer.send_to(&encode_report(&report(side, Some(p))), to).unwrap();
                    std::thread::sleep(Duration::from_millis(120));
                    seen_running |=
                        matches!(run.status(), CalibrationStatus::Bridge(line) if line.contains("running step 1/3"));
                }
            }
            if let CalibrationStatus::Saved(_) | CalibrationStatus::Failed(_) = run.status() {
                break;
            }
        }
        assert_eq!(run.status(), CalibrationStatus::Saved(out.clone()));
        assert!(seen_running, "the console shows the bridge's steps");
        let saved = crate::retarget::glove::GloveCalibration::load(&out).unwrap();
        assert_eq!(saved.glove, "wuji-glove WG-left WG-right");
    }
}
