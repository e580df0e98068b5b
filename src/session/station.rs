//! Assembling a station from a rig file: retargeting, control core, devices, clock and loop. The GUI
//! and the headless runner both start here, so neither owns logic the other lacks.

use super::control_loop::ControlLoop;
use super::rig::{SimHandles, build_devices};
use crate::clock::{Clock, RealClock, VirtualClock};
use crate::config::{RigConfig, SessionConfig};
use crate::control::{ControlCore, PolicySource};
use crate::retarget::Retargeter;
use crate::sim::scripted_policy::{ScriptedFault, ScriptedPolicy};
use anyhow::Context;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Which clock drives the loop.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ClockKind {
    /// Simulated time, as fast as the CPU allows; deterministic.
    Virtual,
    /// Wall time at the real control rate.
    Real,
}

/// Virtual runs start at 2026-01-01T00:00:00Z so their log times look like real ones.
pub(crate) const VIRTUAL_EPOCH_NS: u64 = 1_767_225_600 * crate::clock::NS_PER_S;

/// A loaded rig file and where its relative paths point.
#[derive(Clone)]
pub struct LoadedRig {
    pub config: RigConfig,
    pub dir: PathBuf,
    pub path: PathBuf,
}

impl LoadedRig {
    pub fn load(path: &Path) -> anyhow::Result<LoadedRig> {
        let (config, dir) = RigConfig::load(path)?;
        Ok(LoadedRig { config, dir, path: path.to_path_buf() })
    }
}

/// The scripted local policy behind a shared handle, so scenarios can make it misbehave.
pub(crate) type SharedScriptedPolicy = crate::control::SharedPolicy<ScriptedPolicy>;

/// Everything a running station is made of, before its loop starts.
pub(crate) struct Station {
    pub control_loop: ControlLoop,
    pub sim: Option<SimHandles>,
    pub clock: Arc<dyn Clock>,
    /// Health of every real driver (empty for an all-sim rig), for the device panel.
    pub device_status: Vec<super::rig::DeviceStatus>,
    /// The way back to a glove bridge (its own calibration flow), when the gloves have one.
    pub glove_link: Option<crate::drivers::glove_link::GloveLink>,
}

/// How to build a station.
pub(crate) struct StationOptions {
    pub session: SessionConfig,
    pub seed: u64,
    pub clock: ClockKind,
    pub prompt: String,
    /// Latency of the local scripted policy, used when no other source is given.
    pub scripted_latency_s: f64,
}

impl Station {
    pub fn build(
        rig: &LoadedRig,
        options: StationOptions,
        policy: Option<Box<dyn PolicySource>>,
    ) -> anyhow::Result<Station> {
        let retarget = Retargeter::from_rig(&rig.config, &rig.dir)
            .with_context(|| format!("loading kinematics and calibration of rig {}", rig.path.display()))?;
        let limits = retarget.joint_limits();
        let clock: Arc<dyn Clock> = match options.clock {
            ClockKind::Virtual => Arc::new(VirtualClock::starting_at(VIRTUAL_EPOCH_NS)),
            ClockKind::Real => Arc::new(RealClock::default()),
        };
        let devices = build_devices(&rig.config, &limits, options.seed, clock.clone())
            .with_context(|| format!("starting the devices of rig {}", rig.path.display()))?;
        let sim = devices.sim.clone();
        let device_status = devices.status.clone();
        let glove_link = devices.glove_link.clone();
        let core = ControlCore::new(options.session.clone(), retarget);
        let mut control_loop = ControlLoop::new(core, devices, clock.clone()).with_prompt(&options.prompt);
        control_loop = match policy {
            Some(p) => control_loop.with_policy(p),
            None => {
                let scripted = SharedScriptedPolicy::new(ScriptedPolicy::new(
                    options.session.chunk.horizon,
                    options.scripted_latency_s,
                    options.session.control.rate_hz,
                ));
                let hook_handle = scripted.clone();
                control_loop
                    .with_policy(Box::new(scripted))
                    .with_scripted_fault_hook(Box::new(move |f: ScriptedFault| hook_handle.with(|p| p.set_fault(f))))
            }
        };
        Ok(Station { control_loop, sim, clock, device_status, glove_link })
    }
}
