//! Commands that run the station: the default job, the console, headless scenarios, replay, the
//! effective configuration, devices, calibration and the simulated robot server.

use super::print_json;
use crate::config::paths;
use crate::session::headless::{HeadlessOptions, load_session, run_headless, run_headless_with};
use crate::session::live::LiveOptions;
use crate::session::station::{ClockKind, LoadedRig};
use crate::viz::{LiveViz, RerunTarget};
use clap::Subcommand;
use std::path::{Path, PathBuf};

/// Where the console records, and for how long it stays open.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ConsoleArgs {
    /// Recordings folder (default: recordings/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Session name (default: console-<unix time>).
    #[arg(long)]
    pub name: Option<String>,
    /// Close the window after this many seconds (unattended runs, screenshots).
    #[arg(long)]
    pub close_after_s: Option<f64>,
    /// Log the session live to Rerun meanwhile: spawn, connect=<url> or save=<file.rrd>.
    #[arg(long)]
    pub rerun: Option<RerunTarget>,
    /// Train a latent residual on this sim grasp task in the session (J starts joint training,
    /// S / F label each episode); the policy becomes the residual over the task's reference.
    #[cfg(feature = "codec")]
    #[arg(long, value_enum)]
    pub rl: Option<crate::sim::synergy_task::SynergyTaskKind>,
    /// The codec for `--rl` (default: the sim codec in recordings/rl_experiment/codec, trained once).
    #[cfg(feature = "codec")]
    #[arg(long)]
    pub rl_codec: Option<PathBuf>,
}

#[derive(Subcommand, Debug)]
pub enum DevicesCommand {
    /// Start the rig's drivers, listen, and list each device: present, rate, last-sample age,
    /// errors. Exits non-zero when a required device is missing.
    Check {
        #[arg(long, default_value_t = 2.0)]
        listen_s: f64,
        #[arg(long)]
        json: bool,
    },
}

/// With no command: the operator console where there is a display, else the demo scenario.
pub(super) fn run_default(rig: &Path, session: Option<&Path>, headless: bool) -> anyhow::Result<()> {
    #[cfg(feature = "gui")]
    if !headless && crate::ui::display_available() {
        return run_console(rig, session, &ConsoleArgs::default());
    }
    let scenario = paths::project_root().join(paths::DEMO_SCENARIO);
    let why = if headless {
        "--headless"
    } else if cfg!(feature = "gui") {
        "no display"
    } else {
        "no console in this build"
    };
    eprintln!("dexloop: {why}; running the demo scenario {} headless", scenario.display());
    let mut options = HeadlessOptions::new(rig.to_path_buf(), scenario);
    options.session = session.map(Path::to_path_buf);
    print_json(&run_headless(&options)?)
}

/// A scenario without a GUI; its summary (and the Rerun logger's counts) as JSON.
pub(super) fn headless(options: &HeadlessOptions, rerun: Option<&RerunTarget>) -> anyhow::Result<()> {
    // On the virtual clock simulated time waits for the logger, so nothing is dropped.
    let viz = start_rerun(rerun, &options.rig, options.clock == ClockKind::Virtual)?;
    let observers: Vec<_> = viz.as_ref().map(LiveViz::observer).transpose()?.into_iter().collect();
    let summary = run_headless_with(options, observers)?;
    let mut out = serde_json::to_value(&summary)?;
    if let Some(v) = viz {
        out["rerun"] = v.finish()?;
    }
    print_json(&out)
}

/// The console's live session options for `args`.
pub(super) fn console_options(rig: &Path, session: crate::config::SessionConfig, args: &ConsoleArgs) -> LiveOptions {
    LiveOptions::console(rig, session, args.out.clone(), args.name.clone())
}

#[cfg(feature = "gui")]
pub(super) fn run_console(rig: &Path, session: Option<&Path>, args: &ConsoleArgs) -> anyhow::Result<()> {
    let mut options = console_options(rig, load_session(session)?, args);
    #[cfg(feature = "codec")]
    if let Some(task) = args.rl {
        options.session.rl = options.session.rl.sim_scale();
        let codec =
            super::rl::sim_codec(args.rl_codec.as_deref(), Path::new(paths::RL_EXPERIMENT_DIR), &options.session)?;
        options.rl = Some(crate::session::live::rl::LiveRlOptions {
            task,
            variant: crate::session::rl_stack::ResidualVariant::Latent,
            codec,
            replay: None,
            learner: Default::default(),
        });
    }
    let close_after = args.close_after_s.map(std::time::Duration::from_secs_f64);
    // The console runs on the real clock: the logger drops (and counts) rather than wait.
    let viz = start_rerun(args.rerun.as_ref(), rig, false)?;
    options.observers.extend(viz.as_ref().map(LiveViz::observer).transpose()?);
    crate::ui::run_console(options, close_after)?;
    if let Some(v) = viz {
        eprintln!("rerun: {}", v.finish()?);
    }
    Ok(())
}

/// Live Rerun logging when a target was given. `blocking`: wait for the logger (virtual clock)
/// instead of dropping (real clock).
pub(super) fn start_rerun(target: Option<&RerunTarget>, rig: &Path, blocking: bool) -> anyhow::Result<Option<LiveViz>> {
    target.map(|t| LiveViz::start(t, &LoadedRig::load(rig)?, blocking)).transpose()
}

/// Feed a recorded episode back through the core; fails when the replay diverges.
pub(super) fn replay(
    rig: &Path,
    session: Option<&Path>,
    path: &Path,
    rerun: Option<&RerunTarget>,
) -> anyhow::Result<()> {
    let loaded = LoadedRig::load(rig)?;
    let shown = match rerun {
        Some(target) => {
            let viz = LiveViz::start(target, &loaded, true)?;
            viz.send_recording(path)?;
            Some(viz.finish()?)
        }
        None => None,
    };
    let report = crate::session::episode_replay::replay(path, &loaded, &load_session(session)?)?;
    let mut out = serde_json::to_value(&report)?;
    if let Some(stats) = shown {
        out["rerun"] = stats;
    }
    print_json(&out)?;
    if report.identical { Ok(()) } else { anyhow::bail!("the replay diverged from the recording") }
}

pub(super) fn print_config(rig: &Path, session: Option<&Path>) -> anyhow::Result<()> {
    let loaded = LoadedRig::load(rig)?;
    let session = load_session(session)?;
    println!("# rig: {}\n{}", rig.display(), crate::config::to_toml(&loaded.config)?);
    println!("# session\n{}", crate::config::to_toml(&session)?);
    Ok(())
}

pub(super) fn devices(rig: &Path, what: &DevicesCommand) -> anyhow::Result<()> {
    let DevicesCommand::Check { listen_s, json } = what;
    let loaded = LoadedRig::load(rig)?;
    let report = crate::session::devices_check::check_devices(&loaded, *listen_s)?;
    if *json {
        print_json(&report)?;
    } else {
        print!("{}", report.table());
    }
    let missing = report.missing();
    if missing.is_empty() { Ok(()) } else { anyhow::bail!("required device(s) missing: {}", missing.join(", ")) }
}

pub(super) fn calibrate(rig: &Path, out: Option<&Path>, side: Option<&str>, timeout_s: f64) -> anyhow::Result<()> {
    use crate::layout::Side;
    let loaded = LoadedRig::load(rig)?;
    let path = if let crate::config::GlovesConfig::Wuji { .. } = loaded.config.gloves {
        let sides = match side {
            Some("left") => vec![Side::Left],
            Some("right") => vec![Side::Right],
            _ => Side::BOTH.to_vec(),
        };
        crate::session::calibration::calibrate_wuji_gloves(&loaded, out, &sides, timeout_s, |side, p| {
            eprintln!("calibration: {side:?} glove: {}", p.line())
        })?
    } else {
        anyhow::ensure!(side.is_none(), "--side is for Wuji Gloves (gloves.kind = \"wuji\")");
        crate::session::calibration::calibrate_sim_gloves(&loaded, out, |pose| {
            eprintln!("calibration: hold a {} hand", pose.name())
        })?
    };
    eprintln!("calibration: saved {}", path.display());
    Ok(())
}

pub(super) fn sim_robot(rig: &Path, bind: &str, command_timeout_s: f64, seconds: Option<f64>) -> anyhow::Result<()> {
    let loaded = LoadedRig::load(rig)?;
    crate::session::sim_robot::serve_sim_robot(&loaded, bind, command_timeout_s, seconds, |e| {
        eprintln!("sim-robot: {e}")
    })
}
