//! The device panel's rows: for every tracker, glove, camera and the robot, its sample rate, the
//! age of its newest sample and its state (ok, stale, error with the reason), worked out on the
//! control thread from what the loop reads, plus the counters of every real driver.

use crate::clock::{NS_PER_S, ns_to_secs, secs_to_ns};
use crate::config::{ControlConfig, RigConfig};
use crate::control::AlarmSource;
use crate::devices::DeviceHealth;
use crate::drivers::device_report::ReportedDevice;
use crate::drivers::stats::DriverStats;
use crate::layout::Side;
use crate::session::observer::TickReport;
use crate::session::rig::DeviceStatus;
use std::collections::BTreeMap;

/// Bridges report their devices about once a second; silence this long makes the row stale.
const REPORT_SILENT_S: f64 = 3.0;

/// A camera frame older than this many frame periods is stale.
const CAMERA_STALE_PERIODS: f64 = 3.0;

/// One row of the device panel.
#[derive(Clone, Debug, PartialEq)]
pub struct DeviceRow {
    pub name: String,
    /// tracker, glove, camera, robot or driver.
    pub kind: &'static str,
    pub rate_hz: f64,
    /// Age of the newest sample at the tick (`None` = never heard).
    pub age_s: Option<f64>,
    pub state: DeviceHealth,
}

/// Arrivals counted over about a second for a rate, and the newest capture time.
#[derive(Clone, Debug, Default)]
struct RateMeter {
    window_start_ns: Option<u64>,
    count: u64,
    rate_hz: f64,
    last_capture_ns: Option<u64>,
}

impl RateMeter {
    fn sample(&mut self, capture_ns: u64) {
        if self.last_capture_ns != Some(capture_ns) {
            self.last_capture_ns = Some(capture_ns);
            self.count += 1;
        }
    }

    fn roll(&mut self, now_ns: u64) {
        let start = *self.window_start_ns.get_or_insert(now_ns);
        let elapsed = now_ns.saturating_sub(start);
        if elapsed >= NS_PER_S {
            self.rate_hz = self.count as f64 / ns_to_secs(elapsed);
            self.count = 0;
            self.window_start_ns = Some(now_ns);
        }
    }

    fn age_s(&self, now_ns: u64) -> Option<f64> {
        self.last_capture_ns.map(|t| ns_to_secs(now_ns.saturating_sub(t)))
    }
}

/// One device the loop reads: how to tell its alarm and when it is stale.
struct Tracked {
    name: String,
    kind: &'static str,
    alarm: Option<AlarmSource>,
    stale_ns: u64,
    meter: RateMeter,
}

impl Tracked {
    fn row(&self, now_ns: u64, alarms: &BTreeMap<AlarmSource, String>) -> DeviceRow {
        let age_s = self.meter.age_s(now_ns);
        let state = match age_s {
            None => DeviceHealth::Stale("no sample yet".into()),
            Some(age) if secs_to_ns(age) > self.stale_ns => {
                DeviceHealth::Stale(format!("newest sample {:.0} ms old", age * 1e3))
            }
            Some(_) => match self.alarm.and_then(|a| alarms.get(&a)) {
                Some(message) => DeviceHealth::Error(message.clone()),
                None => DeviceHealth::Ok,
            },
        };
        DeviceRow { name: self.name.clone(), kind: self.kind, rate_hz: self.meter.rate_hz, age_s, state }
    }
}

/// Keeps the rows up to date tick by tick.
pub(super) struct DeviceHealthMonitor {
    trackers: [Tracked; 2],
    gloves: [Tracked; 2],
    robot: Tracked,
    cameras: Vec<Tracked>,
    drivers: Vec<DeviceStatus>,
}

impl DeviceHealthMonitor {
    pub(super) fn new(rig: &RigConfig, control: &ControlConfig, drivers: Vec<DeviceStatus>) -> Self {
        let tracked = |name: String, kind, alarm, stale_s: f64| Tracked {
            name,
            kind,
            alarm,
            stale_ns: secs_to_ns(stale_s),
            meter: RateMeter::default(),
        };
        let side_alarm = |side: Side, left, right| if side == Side::Left { left } else { right };
        let tracker = |side: Side| {
            let alarm = side_alarm(side, AlarmSource::TrackerLeft, AlarmSource::TrackerRight);
            tracked(format!("tracker {}", side.name()), "tracker", Some(alarm), control.tracker_stale_s)
        };
        let glove = |side: Side| {
            let alarm = side_alarm(side, AlarmSource::GloveLeft, AlarmSource::GloveRight);
            tracked(format!("glove {}", side.name()), "glove", Some(alarm), control.glove_stale_s)
        };
        let cameras = rig
            .cameras
            .iter()
            .map(|c| {
                let stale_s = CAMERA_STALE_PERIODS / c.rate_hz.max(1e-3);
                tracked(format!("camera {}", c.name), "camera", None, stale_s)
            })
            .collect();
        DeviceHealthMonitor {
            trackers: [tracker(Side::Left), tracker(Side::Right)],
            gloves: [glove(Side::Left), glove(Side::Right)],
            robot: tracked("robot".into(), "robot", Some(AlarmSource::Robot), control.robot_stale_s),
            cameras,
            drivers,
        }
    }

    /// Count this tick's new samples and return the rows.
    pub(super) fn observe(&mut self, report: &TickReport, camera_names: &[String]) -> Vec<DeviceRow> {
        let now_ns = report.now_ns;
        for (side, pose) in &report.new_trackers {
            self.trackers[side.index()].meter.sample(pose.capture_ns);
        }
        for (side, glove) in &report.new_gloves {
            self.gloves[side.index()].meter.sample(glove.capture_ns);
        }
        for (name, image) in &report.new_images {
            if let Some(i) = camera_names.iter().position(|n| n == name)
                && let Some(camera) = self.cameras.get_mut(i)
            {
                camera.meter.sample(image.capture_ns);
            }
        }
        if let Some(measured) = report.output.frame.as_ref().and_then(|f| f.measured.as_ref()) {
            self.robot.meter.sample(measured.capture_ns);
        }
        let alarms = report.core.active_alarms();
        let mut rows = Vec::new();
        let all = self.trackers.iter_mut().chain(self.gloves.iter_mut()).chain(self.cameras.iter_mut());
        for device in all.chain(std::iter::once(&mut self.robot)) {
            device.meter.roll(now_ns);
            rows.push(device.row(now_ns, alarms));
        }
        for d in &self.drivers {
            let stats = d.stats.snapshot();
            rows.push(driver_row(d, &stats, now_ns));
            rows.extend(stats.reported.iter().map(|r| reported_row(r, now_ns)));
        }
        rows
    }
}

/// A real driver's own view of its device.
fn driver_row(device: &DeviceStatus, stats: &DriverStats, now_ns: u64) -> DeviceRow {
    let age_s = (stats.last_sample_ns > 0).then(|| ns_to_secs(now_ns.saturating_sub(stats.last_sample_ns)));
    let state = match (age_s, stats.connected) {
        (None, _) if device.required => DeviceHealth::Error("required device never heard from".into()),
        (None, _) => DeviceHealth::Stale("never heard from".into()),
        (Some(_), false) => DeviceHealth::Error(stats.last_error.clone().unwrap_or_else(|| "not connected".into())),
        (Some(_), true) => DeviceHealth::Ok,
    };
    DeviceRow { name: device.name.clone(), kind: "driver", rate_hz: stats.rate_hz, age_s, state }
}

/// A device as its vendor bridge reports it: its identity in the name, its state in the SDK's words.
fn reported_row(r: &ReportedDevice, now_ns: u64) -> DeviceRow {
    let mut name = format!("  {}", r.label());
    for v in [&r.serial, &r.firmware].into_iter().flatten() {
        name.push_str(&format!(" {v}"));
    }
    let said = || {
        let mut words = r.message.clone().unwrap_or_else(|| r.state.clone());
        if !r.alerts.is_empty() {
            words.push_str(&format!("; alerts: {}", r.alerts.join(", ")));
        }
        words
    };
    let age_s = ns_to_secs(now_ns.saturating_sub(r.received_ns));
    let state = match r.state.as_str() {
        _ if age_s > REPORT_SILENT_S => DeviceHealth::Stale(format!("the bridge last reported {age_s:.0} s ago")),
        "connected" if r.alerts.is_empty() => DeviceHealth::Ok,
        "calibrating" => DeviceHealth::Stale(r.calibration.as_ref().map_or_else(said, |c| c.line())),
        _ => DeviceHealth::Error(said()),
    };
    DeviceRow { name, kind: "bridge", rate_hz: 0.0, age_s: Some(age_s), state }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(state: &str) -> ReportedDevice {
        ReportedDevice {
            device: "wuji_hand".into(),
            side: Some("left".into()),
            state: state.into(),
            firmware: Some("0x01020304".into()),
            received_ns: NS_PER_S,
            ..Default::default()
        }
    }

    #[test]
    fn a_bridges_report_is_a_row_with_its_identity_and_the_sdks_words() {
        let ok = reported_row(&report("connected"), 2 * NS_PER_S);
        assert_eq!(
            (ok.name.as_str(), &ok.state, ok.age_s),
            ("  wuji_hand left 0x01020304", &DeviceHealth::Ok, Some(1.0))
        );
        let absent = ReportedDevice { message: Some("No device found for VID=0x0483".into()), ..report("absent") };
        assert_eq!(reported_row(&absent, NS_PER_S).state, DeviceHealth::Error("No device found for VID=0x0483".into()));
        let hot = ReportedDevice { alerts: vec!["joint 3 at 74 C".into()], ..report("connected") };
        assert_eq!(
            reported_row(&hot, NS_PER_S).state,
            DeviceHealth::Error("connected; alerts: joint 3 at 74 C".into())
        );
        let silent = reported_row(&report("connected"), 5 * NS_PER_S);
        assert_eq!(silent.state, DeviceHealth::Stale("the bridge last reported 4 s ago".into()));
    }
}
