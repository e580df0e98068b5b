//! The command line: argument definitions and dispatch, one module per command group. Each
//! command parses its arguments, calls the library and prints; the work itself lives in
//! `session`, `experiment`, `dataset`, `codec` and `rl`. `main.rs` only parses and calls [`run`].

mod bench;
#[cfg(feature = "codec")]
mod codec;
mod data;
#[cfg(feature = "fleet")]
mod fleet;
#[cfg(feature = "codec")]
mod policy;
#[cfg(feature = "codec")]
mod rl;
mod station;

pub use station::ConsoleArgs;

use crate::config::paths;
use crate::session::station::ClockKind;
use crate::viz::RerunTarget;
use clap::{Parser, Subcommand};
use std::path::PathBuf;

/// dexloop: teleoperation, DAgger and residual-RL post-training at the robot.
#[derive(Parser, Debug)]
#[command(version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
    /// Rig description (default: the simulated rig).
    #[arg(long, global = true)]
    pub rig: Option<PathBuf>,
    /// Session settings (default: built-in paper constants). `export lerobot` takes recorded
    /// session folders here instead, as many as it merges.
    #[arg(long = "session", global = true)]
    pub sessions: Vec<PathBuf>,
    /// With no command: run the demo scenario headless even where a display is available.
    #[arg(long)]
    pub headless: bool,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run a scripted scenario without a GUI and print a JSON summary.
    Headless {
        #[arg(long)]
        scenario: PathBuf,
        #[arg(long, value_enum, default_value = "virtual")]
        clock: ClockKind,
        /// Write the executed commands (54 little-endian f64 per frame) to this file.
        #[arg(long)]
        command_log: Option<PathBuf>,
        /// Run policy episodes against this openpi-protocol server (ws:// or wss://).
        #[arg(long)]
        policy: Option<String>,
        /// Record the scenario's episodes under this folder (default: recordings/ when it records).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Session name of the recordings (default: the scenario's name).
        #[arg(long)]
        name: Option<String>,
        /// Print a progress line to stderr every second of run time.
        #[arg(long)]
        progress: bool,
        /// Decode latent policy actions with this codec model folder.
        #[arg(long)]
        codec: Option<PathBuf>,
        /// Log the run live to Rerun: spawn, connect=<url> or save=<file.rrd>.
        #[arg(long)]
        rerun: Option<RerunTarget>,
    },
    /// Topics, counts, duration, dropped frames and labels of an episode file or a session folder.
    Inspect {
        path: PathBuf,
        #[arg(long)]
        json: bool,
        /// For a session folder: set its index right from its finished files (an entry left
        /// `recording` by a crash, a kind the file records differently).
        #[arg(long)]
        repair: bool,
    },
    /// Turn a `.mcap.partial` left by a crash into a valid file with every complete chunk; for a
    /// session folder, every unfinished episode, then the index repair of `inspect --repair`.
    Recover {
        path: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Feed a recorded episode back through the control core on the virtual clock and compare.
    Replay {
        path: PathBuf,
        /// Also show the recorded episode in Rerun: spawn, connect=<url> or save=<file.rrd>.
        #[arg(long)]
        rerun: Option<RerunTarget>,
    },
    /// Training datasets from recordings.
    Dataset {
        #[command(subcommand)]
        what: data::DatasetCommand,
    },
    /// The residual learner as a service for the fleet's stations.
    #[cfg(feature = "fleet")]
    Learner {
        #[command(subcommand)]
        what: fleet::LearnerCommand,
    },
    /// The fleet: presence and status, a router, member keys.
    #[cfg(feature = "fleet")]
    Fleet {
        #[command(subcommand)]
        what: fleet::FleetCommand,
    },
    /// Label an episode of a session after it was closed (writes only the session index).
    Label {
        session_dir: PathBuf,
        episode: u32,
        #[arg(value_parser = data::parse_outcome)]
        outcome: crate::record::Outcome,
    },
    /// Serve the simulated reference policy on openpi's websocket protocol.
    ServePolicy {
        #[arg(long, default_value_t = 8000)]
        port: u16,
        #[arg(long, default_value = "hold")]
        task: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// For `--task hold`: the share of episodes the reference policy gets right.
        #[arg(long, default_value_t = 0.5)]
        competence: f64,
        /// Serve a policy trained by `dexloop policy train` instead of a scripted one (`--task`
        /// and `--competence` are then unused; observation keys come from the rig).
        #[arg(long)]
        model: Option<PathBuf>,
    },
    /// Measure things that need a running loop.
    Bench {
        #[command(subcommand)]
        what: bench::BenchCommand,
    },
    /// Print the effective rig and session configuration as TOML.
    Config,
    /// Headless experiments comparing the method's mechanisms with their baselines (JSON output).
    Experiment {
        #[command(subcommand)]
        what: bench::ExperimentCommand,
    },
    /// Serve the simulated robot on the robot-bridge protocol (UDP), for a rig with `robot.kind = "bridge"`.
    SimRobot {
        #[arg(long, default_value = "127.0.0.1:9870")]
        bind: String,
        /// Hold the robot when no command arrived for this long.
        #[arg(long, default_value_t = 0.25)]
        command_timeout_s: f64,
        /// Stop after this many seconds (default: run until killed).
        #[arg(long)]
        seconds: Option<f64>,
    },
    /// Real devices of a rig.
    Devices {
        #[command(subcommand)]
        what: station::DevicesCommand,
    },
    /// Calibrate the gloves and save the station's map: flat, fist and spread on the simulated
    /// operator, or, with `gloves.kind = "wuji"`, the Wuji SDK's own flow through the glove bridge.
    Calibrate {
        /// Where to write the calibration (default: the rig's calibration file).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Wuji Gloves: calibrate only this hand (default: left, then right).
        #[arg(long, value_parser = ["left", "right"])]
        side: Option<String>,
        /// Wuji Gloves: give up after this long (the SDK's own default is 900 s).
        #[arg(long, default_value_t = 900.0)]
        timeout_s: f64,
    },
    /// The operator console on the rig (what `dexloop` with no command opens where there is a display).
    #[cfg(feature = "gui")]
    Console {
        #[command(flatten)]
        console: station::ConsoleArgs,
    },
    /// Export recordings into the formats training and visualisation tools read.
    Export {
        #[command(subcommand)]
        what: data::ExportCommand,
    },
    /// Residual RL (paper Step 4).
    #[cfg(feature = "codec")]
    Rl {
        #[command(subcommand)]
        what: rl::RlCommand,
    },
    /// Train, evaluate and apply the hand-action codec.
    #[cfg(feature = "codec")]
    Codec {
        #[command(subcommand)]
        what: codec::CodecCommand,
    },
    /// Step 2: train the station's latent-action policy from recordings and judge it on physics.
    #[cfg(feature = "codec")]
    Policy {
        #[command(subcommand)]
        what: policy::PolicyCommand,
    },
}

/// Run the parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    let rig = cli.rig.clone().unwrap_or_else(|| paths::project_root().join(paths::SIM_RIG));
    let exports = matches!(cli.command, Some(Command::Export { .. }));
    if cli.sessions.len() > 1 && !exports {
        anyhow::bail!("--session was given {} times: only `export lerobot` takes several", cli.sessions.len());
    }
    let session = cli.sessions.first().map(PathBuf::as_path);
    let Some(command) = &cli.command else { return station::run_default(&rig, session, cli.headless) };
    match command {
        Command::Headless { scenario, clock, command_log, policy, out, name, progress, codec, rerun } => {
            let options = crate::session::headless::HeadlessOptions {
                rig,
                session: session.map(PathBuf::from),
                scenario: scenario.clone(),
                clock: *clock,
                command_log: command_log.clone(),
                policy_url: policy.clone(),
                out: out.clone(),
                session_name: name.clone(),
                progress: *progress,
                codec: codec.clone(),
            };
            station::headless(&options, rerun.as_ref())
        }
        #[cfg(feature = "gui")]
        Command::Console { console } => station::run_console(&rig, session, console),
        Command::Replay { path, rerun } => station::replay(&rig, session, path, rerun.as_ref()),
        Command::Config => station::print_config(&rig, session),
        Command::Calibrate { out, side, timeout_s } => {
            station::calibrate(&rig, out.as_deref(), side.as_deref(), *timeout_s)
        }
        Command::SimRobot { bind, command_timeout_s, seconds } => {
            station::sim_robot(&rig, bind, *command_timeout_s, *seconds)
        }
        Command::Devices { what } => station::devices(&rig, what),
        #[cfg(feature = "codec")]
        Command::ServePolicy { port, seed, model: Some(model), .. } => policy::serve_model(model, *port, *seed, &rig),
        Command::ServePolicy { port, task, seed, competence, .. } => {
            Ok(crate::policy::run_serve_policy(*port, task, *seed, *competence)?)
        }
        Command::Inspect { path, json, repair: false } => data::print_report(&crate::record::inspect(path)?, *json),
        Command::Inspect { path, json, repair: true } => data::print_report(&crate::record::repair_index(path)?, *json),
        Command::Recover { path, json } if path.is_dir() => {
            data::print_report(&crate::record::recover_session(path)?, *json)
        }
        Command::Recover { path, json } => data::print_report(&crate::record::recover(path)?, *json),
        Command::Label { session_dir, episode, outcome } => data::label(session_dir, *episode, *outcome),
        Command::Dataset { what } => data::dataset(what, session),
        #[cfg(feature = "fleet")]
        Command::Learner { what } => fleet::learner_command(what, session),
        #[cfg(feature = "fleet")]
        Command::Fleet { what } => fleet::fleet_command(what),
        Command::Export { what } => data::export(what, &cli.sessions),
        Command::Bench { what } => bench::bench(what, &rig, session),
        Command::Experiment { what } => bench::experiment(what, &rig),
        #[cfg(feature = "codec")]
        Command::Codec { what } => codec::codec_command(what, session),
        #[cfg(feature = "codec")]
        Command::Rl { what } => rl::rl_command(what, &rig, session),
        #[cfg(feature = "codec")]
        Command::Policy { what } => policy::policy_command(what, &rig, session),
    }
}

/// Print a value as pretty JSON on stdout.
fn print_json<T: serde::Serialize + ?Sized>(value: &T) -> anyhow::Result<()> {
    println!("{}", serde_json::to_string_pretty(value)?);
    Ok(())
}

/// `--device`: where a training command's learner runs.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct DeviceArg {
    /// `cpu`, or `gpu` for burn's wgpu backend (default: session `compute.device`).
    #[arg(long)]
    pub device: Option<crate::config::ComputeDevice>,
}

impl DeviceArg {
    /// `--device`, or the session's device without it.
    fn choice(&self, session: &crate::config::SessionConfig) -> crate::config::ComputeDevice {
        self.device.unwrap_or(session.compute.device)
    }

    /// The session with `--device` applied, so every learner of the command trains there.
    fn apply(&self, session: &mut crate::config::SessionConfig) {
        session.compute.device = self.choice(session);
    }

    /// The device, opened, and said on stderr.
    #[cfg(feature = "codec")]
    fn open(&self, session: &crate::config::SessionConfig) -> anyhow::Result<burn::tensor::Device> {
        let device = crate::compute::open(self.choice(session))?;
        eprintln!("training on {}", crate::compute::describe(&device));
        Ok(device)
    }
}
