//! `dexloop devices check`: start the rig's drivers, listen for a while, and report per device
//! whether it is present, its rate, the age of its newest sample and its errors, and below it what
//! its vendor bridge reports of the devices behind it.

use super::rig::build_devices;
use super::station::LoadedRig;
use crate::clock::{Clock, RealClock, ns_to_secs, secs_to_ns};
use crate::config::{GlovesConfig, RobotConfig, TrackersConfig};
use crate::drivers::stats::DriverStats;
use crate::retarget::Retargeter;
use anyhow::Context;
use serde::Serialize;
use std::sync::Arc;

/// One line of the report.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct DeviceReport {
    pub name: String,
    pub required: bool,
    pub present: bool,
    /// Samples per second over the listening window.
    pub rate_hz: f64,
    /// Age of the newest sample at the end of the window (None = never heard).
    pub last_sample_age_ms: Option<f64>,
    pub stats: Option<DriverStats>,
}

/// The whole report.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct CheckReport {
    pub rig: String,
    pub listen_s: f64,
    pub devices: Vec<DeviceReport>,
}

impl CheckReport {
    /// Required devices that were not heard from.
    pub fn missing(&self) -> Vec<&str> {
        self.devices.iter().filter(|d| d.required && !d.present).map(|d| d.name.as_str()).collect()
    }

    /// A table for the terminal.
    pub fn table(&self) -> String {
        let mut out = format!("rig {} (listened {:.1} s)\n", self.rig, self.listen_s);
        out.push_str(&format!(
            "{:<40} {:<8} {:<8} {:>9} {:>10}  errors\n",
            "device", "required", "present", "rate_hz", "age_ms"
        ));
        for d in &self.devices {
            let age = d.last_sample_age_ms.map(|a| format!("{a:.0}")).unwrap_or_else(|| "never".into());
            let errors = match &d.stats {
                None => "simulated".to_string(),
                Some(s) => format!(
                    "crc {} truncated {} malformed {} garbage_bytes {} gaps {} lost {} dropped {} unbound {} reconnects {} watchdog {}{}",
                    s.crc_errors,
                    s.truncated,
                    s.malformed,
                    s.garbage_bytes,
                    s.gaps,
                    s.lost,
                    s.stale_dropped,
                    s.unbound,
                    s.reconnects,
                    s.watchdog_trips,
                    s.last_error.as_ref().map(|e| format!("; last: {e}")).unwrap_or_default()
                ),
            };
            out.push_str(&format!(
                "{:<40} {:<8} {:<8} {:>9.1} {:>10}  {}\n",
                d.name,
                if d.required { "yes" } else { "no" },
                if d.present { "PRESENT" } else { "ABSENT" },
                d.rate_hz,
                age,
                errors
            ));
            // What a vendor bridge says of the devices behind this driver (serial, firmware, alerts).
            for r in d.stats.iter().flat_map(|s| &s.reported) {
                out.push_str(&format!("    {}\n", r.line()));
            }
        }
        out
    }
}

/// Start the devices of `rig`, listen `listen_s` seconds, and report.
pub(crate) fn check_devices(rig: &LoadedRig, listen_s: f64) -> anyhow::Result<CheckReport> {
    let retarget = Retargeter::from_rig(&rig.config, &rig.dir)
        .with_context(|| format!("loading kinematics of rig {}", rig.path.display()))?;
    let clock: Arc<dyn Clock> = Arc::new(RealClock::default());
    let devices = build_devices(&rig.config, &retarget.joint_limits(), 0, clock.clone())
        .with_context(|| format!("starting the devices of rig {}", rig.path.display()))?;
    let start_ns = clock.now_ns();
    clock.sleep_until_ns(start_ns + secs_to_ns(listen_s));
    let now_ns = clock.now_ns();
    let window_s = ns_to_secs(now_ns - start_ns).max(1e-9);
    let mut reports = Vec::new();
    let c = &rig.config;
    let sims = [
        ("robot (sim)", matches!(c.robot, RobotConfig::Sim(_) | RobotConfig::Physics(_))),
        ("trackers (sim)", matches!(c.trackers, TrackersConfig::Sim { .. })),
        ("gloves (sim)", matches!(c.gloves, GlovesConfig::Sim { .. })),
    ];
    for (name, is_sim) in sims {
        if is_sim {
            reports.push(DeviceReport {
                name: name.into(),
                required: true,
                present: true,
                rate_hz: 0.0,
                last_sample_age_ms: None,
                stats: None,
            });
        }
    }
    for d in &devices.status {
        let s = d.stats.snapshot();
        let heard = s.last_sample_ns > 0;
        let age_ms = heard.then(|| ns_to_secs(now_ns.saturating_sub(s.last_sample_ns)) * 1e3);
        reports.push(DeviceReport {
            name: d.name.clone(),
            required: d.required,
            present: heard && age_ms.is_some_and(|a| a < 1000.0),
            rate_hz: s.samples as f64 / window_s,
            last_sample_age_ms: age_ms,
            stats: Some(s),
        });
    }
    drop(devices);
    Ok(CheckReport { rig: rig.path.display().to_string(), listen_s: window_s, devices: reports })
}
