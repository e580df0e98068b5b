//! The command line. `main.rs` only parses and dispatches here, so every command is a library call.

use crate::clock::secs_to_ns;
use crate::session::control_loop::LoopCommand;
use crate::session::headless::{HeadlessOptions, load_session, run_headless};
use crate::session::jitter::{JitterObserver, jitter_report};
use crate::session::scenario::Scenario;
use crate::session::station::{ClockKind, LoadedRig, Station, StationOptions};
use crate::viz::{LiveViz, RerunTarget};
use anyhow::Context;
use clap::{Parser, Subcommand};
use std::path::{Path, PathBuf};

/// dexloop: teleoperation, DAgger and residual-RL post-training at the robot.
#[derive(Parser, Debug)]
#[command(version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
    /// Rig description (default: the simulated rig).
    #[arg(long, global = true)]
    pub rig: Option<PathBuf>,
    /// Session settings (default: built-in paper constants).
    #[arg(long, global = true)]
    pub session: Option<PathBuf>,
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
    },
    /// Turn a `.mcap.partial` left by a crash into a valid file with every complete chunk.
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
        what: DatasetCommand,
    },
    /// Label an episode of a session after it was closed (writes only the session index).
    Label {
        session_dir: PathBuf,
        episode: u32,
        #[arg(value_parser = parse_outcome)]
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
    },
    /// Measure things that need a running loop.
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
    /// Print the effective rig and session configuration as TOML.
    Config,
    /// Headless experiments comparing the method's mechanisms with their baselines (JSON output).
    Experiment {
        #[command(subcommand)]
        what: ExperimentCommand,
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
        what: DevicesCommand,
    },
    /// Fit the glove calibration (flat, fist, spread) on the simulated operator and save it.
    Calibrate {
        /// Where to write the calibration (default: the rig's calibration file).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// The operator console on the rig (what `dexloop` with no command opens where there is a display).
    #[cfg(feature = "gui")]
    Console {
        #[command(flatten)]
        console: ConsoleArgs,
    },
    /// Export recordings into the formats training and visualisation tools read.
    Export {
        #[command(subcommand)]
        what: ExportCommand,
    },
    /// Residual RL (paper Step 4).
    #[cfg(feature = "codec")]
    Rl {
        #[command(subcommand)]
        what: RlCommand,
    },
    /// Train, evaluate and apply the hand-action codec.
    #[cfg(feature = "codec")]
    Codec {
        #[command(subcommand)]
        what: CodecCommand,
    },
}

/// `dexloop codec ...`
#[cfg(feature = "codec")]
#[derive(Subcommand, Debug)]
pub enum CodecCommand {
    /// Train the codec of both hands and save `codec.safetensors` + `card.json`.
    Train {
        /// A folder of episodes (recordings or episode files), or `sim` for simulated operator data.
        #[arg(long)]
        data: String,
        /// Output model folder.
        #[arg(long)]
        out: PathBuf,
        /// Optimizer steps per hand (default: session `codec.steps`).
        #[arg(long)]
        steps: Option<usize>,
        /// Chunks per step (default: session `codec.batch_size`).
        #[arg(long)]
        batch_size: Option<usize>,
        #[command(flatten)]
        sim: SimDataArgs,
    },
    /// Validation MAE per joint, per finger and pooled, against Frame PCA, and a latent-width sweep.
    Eval {
        #[arg(long)]
        model: PathBuf,
        /// Episodes to evaluate on (default: `sim`); the held-out split is the training split.
        #[arg(long, default_value = "sim")]
        data: String,
        /// Print the report as JSON on stdout.
        #[arg(long)]
        json: bool,
        /// Skip the latent-width sweep (it trains one codec per width).
        #[arg(long)]
        no_sweep: bool,
        /// Steps per sweep codec (default: the evaluated codec's training steps).
        #[arg(long)]
        sweep_steps: Option<usize>,
        /// Where to write the sweep plot (default: `<model>/latent_sweep.svg`).
        #[arg(long)]
        plot: Option<PathBuf>,
        #[command(flatten)]
        sim: SimDataArgs,
    },
    /// Accept a model folder trained elsewhere: hash its weights and card so dexloop loads it.
    Seal {
        #[arg(long)]
        model: PathBuf,
    },
    /// Encode episodes to latent targets (H x 32 per chunk start) for SFT export.
    Encode {
        #[arg(long)]
        model: PathBuf,
        /// Recording folders (sessions), `.mcap` episodes, episode files, or folders of them.
        #[arg(required = true)]
        episodes: Vec<PathBuf>,
        /// Output folder: one `<episode>.latents.safetensors` per episode.
        #[arg(long)]
        out: PathBuf,
    },
}

/// How much simulated data `--data sim` makes.
#[cfg(feature = "codec")]
#[derive(clap::Args, Debug, Clone)]
pub struct SimDataArgs {
    /// Simulated episodes (with `--data sim`).
    #[arg(long, default_value_t = 200)]
    pub sim_episodes: usize,
    /// Length of each simulated episode (s).
    #[arg(long, default_value_t = 30.0)]
    pub sim_seconds: f64,
    /// Seed of the simulated operators.
    #[arg(long, default_value_t = 0)]
    pub sim_seed: u64,
}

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

#[derive(Subcommand, Debug)]
pub enum DatasetCommand {
    /// The training manifest of a DAgger round: supervision segments and alpha_new sampling weights.
    Manifest {
        /// Session folders (each with a session.json).
        #[arg(long = "session-dir", required = true)]
        sessions: Vec<PathBuf>,
        #[arg(long)]
        round: u32,
        /// Where to write the manifest JSON (default: print it).
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

#[derive(Subcommand, Debug)]
pub enum ExportCommand {
    /// A LeRobotDataset v3.0 folder of the session's demonstrations and corrections. The session
    /// folder is given with `--session <dir>` (here it names the recorded session, not a settings file).
    Lerobot {
        #[arg(long)]
        out: PathBuf,
        /// Export up to this DAgger round, weighted as its manifest (default: the newest round).
        #[arg(long)]
        round: Option<u32>,
        /// Add `action.latent` targets encoded with this codec model folder.
        #[arg(long)]
        latent: Option<PathBuf>,
        /// Session settings for alpha_new and the control rate (default: built-in paper constants).
        #[arg(long)]
        settings: Option<PathBuf>,
        /// Store camera frames as images in the parquet even when ffmpeg is available.
        #[arg(long)]
        images: bool,
    },
}

#[derive(Subcommand, Debug)]
pub enum ExperimentCommand {
    /// Direct switching against rollback + alignment + blend, over seeded takeovers.
    Takeover {
        #[arg(long, default_value_t = 50)]
        seeds: u64,
        /// Also list every run.
        #[arg(long)]
        runs: bool,
    },
}

/// `dexloop rl ...`
#[cfg(feature = "codec")]
#[derive(Subcommand, Debug)]
pub enum RlCommand {
    /// The latent or raw residual on a sim task, end to end (codec, policy server, control core,
    /// learner) on the virtual clock; writes CSV, JSON and the success-curve plot.
    Experiment {
        #[arg(long, value_enum)]
        task: crate::sim::synergy_task::SynergyTaskKind,
        #[arg(long, value_enum)]
        variant: crate::experiment::residual_rl::ResidualVariant,
        /// Seeds `first_seed..first_seed + N`.
        #[arg(long, default_value_t = 3)]
        seeds: u64,
        /// The first seed (to split one comparison over several processes or machines).
        #[arg(long, default_value_t = 0)]
        first_seed: u64,
        /// Training transitions per seed (default: session `rl.budget_transitions`).
        #[arg(long)]
        transitions: Option<usize>,
        /// Start the joint phase after this many transitions (the operator's J).
        #[arg(long, default_value_t = 750)]
        joint_at: usize,
        /// Use the session's `[rl]` as it is instead of the sim scale (which sets d_h 64, a 32-float
        /// token and beta_residual 0 over whatever the session says).
        #[arg(long)]
        paper_scale: bool,
        /// The codec model folder (default: a sim codec trained once into `<out>/codec`).
        #[arg(long)]
        codec: Option<PathBuf>,
        #[arg(long, default_value = "recordings/rl_experiment")]
        out: PathBuf,
        /// Print the report as JSON on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Check a sim task's premises through the codec: the bound can make up the reference's
    /// deficit, latent residuals keep the grasp even, matched per-joint noise does not.
    Reach {
        #[arg(long, value_enum)]
        task: crate::sim::synergy_task::SynergyTaskKind,
        /// The codec model folder (default: the sim codec in `<out>/codec`, trained if missing).
        #[arg(long)]
        codec: Option<PathBuf>,
        #[arg(long, default_value = "recordings/rl_experiment")]
        out: PathBuf,
    },
    /// Merge the JSON reports of one comparison run in parts (`--first-seed`) into
    /// `<out>/<task>_<variant>.csv` and `.json`, and redraw the task's plot.
    Merge {
        /// The parts' `<task>_<variant>.json` files.
        #[arg(required = true)]
        reports: Vec<PathBuf>,
        #[arg(long, default_value = "recordings/rl_experiment")]
        out: PathBuf,
    },
    /// Redraw `<out>/<task>.png` and `.svg` from the `<task>_<variant>.csv` files in `out`.
    Plot {
        #[arg(long, value_enum)]
        task: crate::sim::synergy_task::SynergyTaskKind,
        #[arg(long, default_value = "recordings/rl_experiment")]
        out: PathBuf,
    },
}

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// Period jitter of the real-clock control loop during teleop.
    Jitter {
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
        /// Keep the other core busy with a spinning thread while measuring.
        #[arg(long)]
        load: bool,
        /// Record an episode (three cameras and every stream) to a temporary folder meanwhile.
        #[arg(long)]
        record: bool,
        /// Log live to Rerun meanwhile: spawn, connect=<url> or save=<file.rrd>.
        #[arg(long)]
        rerun: Option<RerunTarget>,
        /// Keep an `rl-learner` thread training meanwhile (the session's `[rl]` nets, paper size by
        /// default, on synthetic labelled episodes), as during residual RL at the robot.
        #[cfg(feature = "codec")]
        #[arg(long)]
        learner: bool,
    },
    /// LeRobot export throughput (frames/s) with videos and with images, on a recorded scenario.
    Export {
        /// The scenario to record first.
        #[arg(long, default_value = "tests/scenarios/record_session.toml")]
        scenario: PathBuf,
    },
    /// Console frame time (all panels, live cameras) and loop jitter with the console against without.
    #[cfg(feature = "gui")]
    Ui {
        /// Seconds of each of the two runs (with and without the console).
        #[arg(long, default_value_t = 20.0)]
        seconds: f64,
    },
}

/// The crate root, for finding the default rig and scenarios when run through cargo.
pub fn project_root() -> PathBuf {
    let here = PathBuf::from(".");
    if here.join("devices/sim.toml").exists() { here } else { PathBuf::from(env!("CARGO_MANIFEST_DIR")) }
}

fn rig_path(cli: &Cli) -> PathBuf {
    cli.rig.clone().unwrap_or_else(|| project_root().join("devices/sim.toml"))
}

/// Run the parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    let rig = rig_path(&cli);
    match &cli.command {
        None => run_default(&rig, cli.session.as_deref(), cli.headless),
        #[cfg(feature = "gui")]
        Some(Command::Console { console }) => run_console(&rig, cli.session.as_deref(), console),
        #[cfg(feature = "gui")]
        Some(Command::Bench { what: BenchCommand::Ui { seconds } }) => bench_ui(&rig, cli.session.as_deref(), *seconds),
        Some(Command::ServePolicy { port, task, seed, competence }) => {
            Ok(crate::policy::run_serve_policy(*port, task, *seed, *competence)?)
        }
        Some(Command::Inspect { path, json }) => print_report(&crate::record::inspect(path)?, *json),
        Some(Command::Recover { path, json }) => print_report(&crate::record::recover(path)?, *json),
        Some(Command::Dataset { what: DatasetCommand::Manifest { sessions, round, out } }) => {
            let alpha_new = load_session(cli.session.as_deref())?.dagger.alpha_new;
            let manifest = crate::dataset::manifest::build_manifest(sessions, *round, alpha_new)?;
            match out {
                Some(path) => crate::dataset::manifest::write_manifest(&manifest, path)?,
                None => println!("{}", serde_json::to_string_pretty(&manifest)?),
            }
            Ok(())
        }
        Some(Command::Replay { path, rerun }) => {
            let loaded = LoadedRig::load(&rig)?;
            let shown = match rerun {
                Some(target) => {
                    let viz = LiveViz::start(target, &loaded, true)?;
                    viz.send_recording(path)?;
                    Some(viz.finish()?)
                }
                None => None,
            };
            let report = crate::session::replay::replay(path, &loaded, &load_session(cli.session.as_deref())?)?;
            let mut out = serde_json::to_value(&report)?;
            if let Some(stats) = shown {
                out["rerun"] = stats;
            }
            println!("{}", serde_json::to_string_pretty(&out)?);
            if report.identical { Ok(()) } else { anyhow::bail!("the replay diverged from the recording") }
        }
        Some(Command::Label { session_dir, episode, outcome }) => {
            let entry = crate::record::label(session_dir, *episode, *outcome)?;
            println!("episode {} ({}) labelled {}", entry.index, entry.kind, entry.outcome);
            Ok(())
        }
        Some(Command::Headless { scenario, clock, command_log, policy, out, name, progress, codec, rerun }) => {
            let options = HeadlessOptions {
                rig,
                session: cli.session.clone(),
                scenario: scenario.clone(),
                clock: *clock,
                command_log: command_log.clone(),
                policy_url: policy.clone(),
                out: out.clone(),
                session_name: name.clone(),
                progress: *progress,
                codec: codec.clone(),
            };
            // On the virtual clock simulated time waits for the logger, so nothing is dropped.
            let viz = start_rerun(rerun.as_ref(), &options.rig, *clock == ClockKind::Virtual)?;
            let observers: Vec<_> = viz.as_ref().map(LiveViz::observer).transpose()?.into_iter().collect();
            let summary = crate::session::headless::run_headless_with(&options, observers)?;
            let mut out = serde_json::to_value(&summary)?;
            if let Some(v) = viz {
                out["rerun"] = v.finish()?;
            }
            println!("{}", serde_json::to_string_pretty(&out)?);
            Ok(())
        }
        #[cfg(feature = "codec")]
        Some(Command::Bench { what: BenchCommand::Jitter { seconds, load, record, rerun, learner } }) => {
            let _learner =
                if *learner { Some(TrainingLearner::start(&load_session(cli.session.as_deref())?)?) } else { None };
            bench_jitter(&rig, cli.session.as_deref(), *seconds, *load, *record, rerun.as_ref())
        }
        #[cfg(not(feature = "codec"))]
        Some(Command::Bench { what: BenchCommand::Jitter { seconds, load, record, rerun } }) => {
            bench_jitter(&rig, cli.session.as_deref(), *seconds, *load, *record, rerun.as_ref())
        }
        Some(Command::Bench { what: BenchCommand::Export { scenario } }) => bench_export(&rig, scenario),
        Some(Command::Calibrate { out }) => calibrate(&rig, out.as_deref()),
        Some(Command::SimRobot { bind, command_timeout_s, seconds }) => {
            sim_robot(&rig, bind, *command_timeout_s, *seconds)
        }
        Some(Command::Devices { what: DevicesCommand::Check { listen_s, json } }) => {
            let loaded = LoadedRig::load(&rig)?;
            let report = crate::session::devices_check::check_devices(&loaded, *listen_s)?;
            if *json {
                println!("{}", serde_json::to_string_pretty(&report).context("encoding the report")?);
            } else {
                print!("{}", report.table());
            }
            let missing = report.missing();
            if missing.is_empty() {
                Ok(())
            } else {
                anyhow::bail!("required device(s) missing: {}", missing.join(", "))
            }
        }
        Some(Command::Experiment { what: ExperimentCommand::Takeover { seeds, runs } }) => {
            let loaded = LoadedRig::load(&rig)?;
            let mut report = crate::experiment::takeover::run_experiment(&loaded, *seeds)?;
            if !runs {
                report.runs.clear();
            }
            println!("{}", serde_json::to_string_pretty(&report)?);
            Ok(())
        }
        Some(Command::Export { what: ExportCommand::Lerobot { out, round, latent, settings, images } }) => {
            let session_dir = cli.session.clone().ok_or_else(|| anyhow::anyhow!("--session <dir> is required"))?;
            let settings = load_session(settings.as_deref())?;
            let storage = if *images || !crate::dataset::lerobot::ffmpeg_available() {
                crate::dataset::lerobot::ImageStorage::Images
            } else {
                crate::dataset::lerobot::ImageStorage::Video
            };
            let options = crate::dataset::lerobot::ExportOptions {
                session_dir,
                out: out.clone(),
                round: *round,
                alpha_new: settings.dagger.alpha_new,
                fps: settings.control.rate_hz.round() as u32,
                storage,
                latent: latent.clone(),
            };
            let report = crate::dataset::lerobot::export_lerobot(&options)?;
            println!("{}", serde_json::to_string_pretty(&report)?);
            Ok(())
        }
        #[cfg(feature = "codec")]
        Some(Command::Codec { what }) => codec_command(what, cli.session.as_deref()),
        #[cfg(feature = "codec")]
        Some(Command::Rl { what }) => rl_command(what, &rig, cli.session.as_deref()),
        Some(Command::Config) => {
            let loaded = LoadedRig::load(&rig)?;
            let session = load_session(cli.session.as_deref())?;
            println!("# rig: {}\n{}", rig.display(), crate::config::to_toml(&loaded.config)?);
            println!("# session\n{}", crate::config::to_toml(&session)?);
            Ok(())
        }
    }
}

/// The console's live session on `rig`: real clock, recordings under `recordings/<name>`.
#[cfg(feature = "gui")]
fn console_options(
    rig: &Path,
    session: crate::config::SessionConfig,
    args: &ConsoleArgs,
) -> crate::session::live::LiveOptions {
    let unix_s = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    crate::session::live::LiveOptions {
        rig: rig.to_path_buf(),
        session,
        clock: ClockKind::Real,
        seed: 0,
        recordings: args.out.clone().unwrap_or_else(|| PathBuf::from("recordings")),
        session_name: args.name.clone().unwrap_or_else(|| format!("console-{unix_s}")),
        episode: Default::default(),
        calibration_out: None,
        observers: Vec::new(),
        #[cfg(feature = "codec")]
        rl: None,
    }
}

#[cfg(feature = "gui")]
fn run_console(rig: &Path, session: Option<&Path>, args: &ConsoleArgs) -> anyhow::Result<()> {
    let mut options = console_options(rig, load_session(session)?, args);
    #[cfg(feature = "codec")]
    if let Some(task) = args.rl {
        options.session.rl = options.session.rl.sim_scale();
        let codec = sim_codec_dir(args.rl_codec.as_deref(), Path::new("recordings/rl_experiment"), &options.session)?;
        options.rl = Some(crate::session::live::rl::LiveRlOptions {
            task,
            variant: crate::experiment::residual_rl::ResidualVariant::Latent,
            codec,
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

#[cfg(feature = "gui")]
fn bench_ui(rig: &Path, session: Option<&Path>, seconds: f64) -> anyhow::Result<()> {
    let session = load_session(session)?;
    let dir = std::env::temp_dir().join(format!("dexloop-bench-ui-{}", std::process::id()));
    let report = crate::ui::frame_bench::bench_ui(seconds, || {
        let args = ConsoleArgs { out: Some(dir.clone()), ..ConsoleArgs::default() };
        console_options(rig, session.clone(), &args)
    });
    std::fs::remove_dir_all(&dir).ok();
    println!("{}", serde_json::to_string_pretty(&report?).context("encoding the report")?);
    Ok(())
}

/// Live Rerun logging when a target was given. `blocking`: wait for the logger (virtual clock)
/// instead of dropping (real clock).
fn start_rerun(target: Option<&RerunTarget>, rig: &Path, blocking: bool) -> anyhow::Result<Option<LiveViz>> {
    target.map(|t| LiveViz::start(t, &LoadedRig::load(rig)?, blocking)).transpose()
}

/// With no command: the operator console where there is a display, else the demo scenario.
fn run_default(rig: &Path, session: Option<&Path>, headless: bool) -> anyhow::Result<()> {
    #[cfg(feature = "gui")]
    if !headless && crate::ui::display_available() {
        return run_console(rig, session, &ConsoleArgs::default());
    }
    let scenario = project_root().join("tests/scenarios/demo.toml");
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
    let summary = run_headless(&options)?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(())
}

fn bench_jitter(
    rig: &Path,
    session: Option<&Path>,
    seconds: f64,
    load: bool,
    record: bool,
    rerun: Option<&RerunTarget>,
) -> anyhow::Result<()> {
    let loaded = LoadedRig::load(rig)?;
    let options = StationOptions {
        session: load_session(session)?,
        seed: 1,
        clock: ClockKind::Real,
        prompt: String::new(),
        scripted_latency_s: 0.0,
    };
    let period_ns = options.session.control.period_ns();
    let mut station = Station::build(&loaded, options, None)?;
    let (observer, starts) = JitterObserver::new();
    station.control_loop.add_observer(Box::new(observer));
    let viz = match rerun {
        Some(target) => Some(LiveViz::start(target, &loaded, false)?),
        None => None,
    };
    if let Some(v) = &viz {
        station.control_loop.add_observer(v.observer()?);
    }
    station.control_loop.schedule(secs_to_ns(0.2), Scenario::engage_teleop_command());
    let record_dir = std::env::temp_dir().join(format!("dexloop-jitter-{}", std::process::id()));
    let episodes = if record {
        use crate::record::{EpisodeKind, Recorder, RecorderOptions};
        use crate::session::episodes::{EpisodeAction, EpisodeDefaults, EpisodeRecorder};
        let options = RecorderOptions { clock: station.clock.clone(), ..RecorderOptions::default() };
        let recorder = Recorder::start(&record_dir, "jitter", options)?;
        let (episodes, log) = EpisodeRecorder::new(recorder, EpisodeDefaults::default(), true)?;
        station.control_loop = station.control_loop.with_episodes(episodes);
        let start = EpisodeAction::Start {
            kind: EpisodeKind::Demonstration,
            task: "jitter".into(),
            prompt: String::new(),
            dagger_round: 0,
        };
        station.control_loop.schedule(secs_to_ns(0.1), LoopCommand::Episode(start));
        Some(log)
    } else {
        None
    };
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let spinner = if load {
        let stop = stop.clone();
        Some(std::thread::Builder::new().name("load".into()).spawn(move || {
            let mut x = 0u64;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                std::hint::black_box(x);
            }
        })?)
    } else {
        None
    };
    let start_ns = station.control_loop.start_ns();
    let handle = station.control_loop.spawn(Some(secs_to_ns(seconds)))?;
    handle.join().map_err(|_| anyhow::anyhow!("the control thread panicked"))?;
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    if let Some(s) = spinner {
        s.join().map_err(|_| anyhow::anyhow!("the load thread panicked"))?;
    }
    if let Some(log) = episodes {
        log.close();
        for s in log.summaries() {
            eprintln!("recorded {} frames, {} bytes, {} dropped", s.frames, s.bytes, s.dropped);
        }
        std::fs::remove_dir_all(&record_dir).ok();
    }
    if let Some(v) = viz {
        eprintln!("rerun: {}", v.finish()?);
    }
    let starts = starts.lock().map_err(|_| anyhow::anyhow!("jitter log poisoned"))?.clone();
    let report = jitter_report(&starts, start_ns, period_ns);
    println!("{}", serde_json::to_string_pretty(&report).context("encoding the report")?);
    Ok(())
}

/// An `rl-learner` kept busy for `bench jitter --learner`: a feeder thread submits a synthetic
/// labelled episode whenever the learner is idle, so it runs its 200 TD3 steps back to back.
#[cfg(feature = "codec")]
struct TrainingLearner {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    feeder: Option<std::thread::JoinHandle<()>>,
}

#[cfg(feature = "codec")]
impl TrainingLearner {
    fn start(session: &crate::config::SessionConfig) -> anyhow::Result<Self> {
        use crate::rl::learner::{Learner, LearnerFaultPlan};
        use crate::rl::replay::{Episode, ReplayBuffer, Step, StepDims};
        use crate::rl::residual::ResidualSpace;
        use crate::rl::update::{LearnerDims, Td3};
        use rand::{RngExt, SeedableRng};
        let rl = crate::config::RlConfig { warmup_transitions: 0, ..session.rl.clone() };
        let space = ResidualSpace::latent(&rl, &session.chunk);
        let (h, w) = (session.chunk.horizon, space.width());
        let dims =
            StepDims { token: rl.rl_token_dim, state: crate::layout::JOINT_DIM, reference: w, horizon: h, residual: w };
        let td3 = Td3::new(
            space,
            LearnerDims { token: dims.token, state: dims.state },
            &rl,
            1,
            &burn::tensor::Device::flex(),
        );
        let mut learner = Learner::spawn(td3, ReplayBuffer::new(dims, &rl), &rl, 1, LearnerFaultPlan::default())?;
        learner.start_joint().map_err(|e| anyhow::anyhow!("{e}"))?;
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let halt = stop.clone();
        let feeder = std::thread::Builder::new().name("learner-feed".into()).spawn(move || {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
            let mut random = |n: usize| (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect::<Vec<f32>>();
            let mut episodes = 0usize;
            while !halt.load(std::sync::atomic::Ordering::Relaxed) {
                if learner.idle() {
                    let steps = (0..8)
                        .map(|_| Step {
                            token: random(dims.token),
                            state: random(dims.state),
                            reference: random(h * w),
                            residual: random(h * w),
                        })
                        .collect();
                    if learner.submit(Episode { steps, success: episodes % 2 == 0 }).is_err() {
                        return;
                    }
                    episodes += 1;
                }
                std::thread::sleep(std::time::Duration::from_millis(5));
            }
            eprintln!("learner: {episodes} episodes submitted, status {:?}", learner.status().map(|s| s.updates));
        })?;
        Ok(TrainingLearner { stop, feeder: Some(feeder) })
    }
}

#[cfg(feature = "codec")]
impl Drop for TrainingLearner {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(f) = self.feeder.take() {
            let _ = f.join();
        }
    }
}

fn bench_export(rig: &Path, scenario: &Path) -> anyhow::Result<()> {
    use crate::dataset::lerobot::{ExportOptions, ImageStorage, export_lerobot, ffmpeg_available};
    let dir = std::env::temp_dir().join(format!("dexloop-export-bench-{}", std::process::id()));
    let mut options = HeadlessOptions::new(rig.to_path_buf(), project_root().join(scenario));
    options.out = Some(dir.clone());
    options.session_name = Some("bench".into());
    run_headless(&options)?;
    let session = load_session(None)?;
    let mut storages = vec![ImageStorage::Images];
    if ffmpeg_available() {
        storages.insert(0, ImageStorage::Video);
    }
    let mut reports = Vec::new();
    for storage in storages {
        let export = ExportOptions {
            session_dir: dir.join("bench"),
            out: dir.join(format!("lerobot-{storage:?}")),
            round: None,
            alpha_new: session.dagger.alpha_new,
            fps: session.control.rate_hz.round() as u32,
            storage,
            latent: None,
        };
        reports.push(export_lerobot(&export)?);
    }
    std::fs::remove_dir_all(&dir).ok();
    println!("{}", serde_json::to_string_pretty(&reports)?);
    Ok(())
}

fn sim_robot(rig: &Path, bind: &str, command_timeout_s: f64, seconds: Option<f64>) -> anyhow::Result<()> {
    use crate::clock::{Clock, RealClock};
    use crate::config::{RobotConfig, SimRobotConfig};
    use crate::drivers::sim_robot_endpoint::{EndpointConfig, SimRobotEndpoint};
    use crate::sim::robot::{SharedRobot, SimRobot};
    let loaded = LoadedRig::load(rig)?;
    let retarget = crate::retarget::Retargeter::from_rig(&loaded.config, &loaded.dir)
        .with_context(|| format!("loading kinematics of rig {}", rig.display()))?;
    let limits = retarget.joint_limits();
    let robot_cfg = match &loaded.config.robot {
        RobotConfig::Sim(c) => c.clone(),
        RobotConfig::Bridge { .. } => SimRobotConfig { lag_s: 0.05, noise_rad: 0.0005, state_rate_hz: 100.0 },
    };
    let clock: std::sync::Arc<dyn Clock> = std::sync::Arc::new(RealClock::default());
    let start = crate::session::rig::start_posture(&loaded.config, &limits);
    let rate = robot_cfg.state_rate_hz;
    let robot = SharedRobot::new(SimRobot::new(robot_cfg, 0x5EED, limits, start, clock.now_ns()));
    let config = EndpointConfig { bind: bind.to_string(), command_timeout_s, state_rate_hz: rate };
    let endpoint = SimRobotEndpoint::spawn(config, robot, clock.clone())?;
    eprintln!("sim-robot: serving the robot bridge on udp://{}", endpoint.local_addr);
    let deadline = seconds.map(|s| clock.now_ns() + secs_to_ns(s));
    let mut last = endpoint.status();
    loop {
        std::thread::sleep(std::time::Duration::from_millis(100));
        let s = endpoint.status();
        if s.holding != last.holding {
            eprintln!("sim-robot: {}", if s.holding { "no commands: holding" } else { "commands resumed" });
        }
        last = s;
        if deadline.is_some_and(|d| clock.now_ns() >= d) {
            return Ok(());
        }
    }
}

fn calibrate(rig: &Path, out: Option<&Path>) -> anyhow::Result<()> {
    use crate::config::{GlovesConfig, TrackersConfig};
    use crate::session::calibration::{CalibrationTiming, calibrate_gloves};
    use crate::sim::operator::{SharedOperator, SimOperator};
    let loaded = LoadedRig::load(rig)?;
    let GlovesConfig::Sim { rate_hz: glove_hz } = loaded.config.gloves else {
        anyhow::bail!(
            "dexloop calibrate drives the simulated gloves; rig {} has real ones (gloves.kind)",
            rig.display()
        );
    };
    let TrackersConfig::Sim { rate_hz: tracker_hz } = loaded.config.trackers else {
        anyhow::bail!(
            "dexloop calibrate needs simulated trackers; rig {} has real ones (trackers.kind)",
            rig.display()
        );
    };
    let operator = SharedOperator::new(SimOperator::new(loaded.config.operator.clone(), 0, tracker_hz, glove_hz));
    let mut gloves = operator.clone();
    let calibration = calibrate_gloves(
        &mut gloves,
        &format!("sim-glove-{}", loaded.config.operator.glove_serial),
        0,
        CalibrationTiming::default(),
        |pose| {
            eprintln!("calibration: hold a {} hand", pose.name());
            operator.with(|o| o.hold_pose(Some(pose)));
        },
        |_| {},
    )?;
    let path = out.map(Path::to_path_buf).unwrap_or_else(|| loaded.dir.join(&loaded.config.calibration.gloves));
    calibration.save(&path)?;
    eprintln!("calibration: saved {}", path.display());
    Ok(())
}

fn parse_outcome(s: &str) -> Result<crate::record::Outcome, String> {
    match crate::record::Outcome::from_name(s) {
        Some(crate::record::Outcome::Discarded) | None => {
            Err(format!("`{s}` is not a label: use success, failure or unlabelled"))
        }
        Some(o) => Ok(o),
    }
}

/// Print a report as text, or as JSON with `--json`.
fn print_report<R: std::fmt::Display + serde::Serialize>(report: &R, json: bool) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(report)?);
    } else {
        println!("{report}");
    }
    Ok(())
}

#[cfg(feature = "codec")]
fn codec_episodes(data: &str, sim: &SimDataArgs, rate_hz: f64) -> anyhow::Result<Vec<crate::codec::Episode>> {
    use crate::codec::{SimDataOptions, load_episodes_from_recordings, sim_episodes};
    if data == "sim" {
        let options =
            SimDataOptions { episodes: sim.sim_episodes, seconds: sim.sim_seconds, rate_hz, seed: sim.sim_seed };
        eprintln!("codec: simulating {} operator episodes of {} s", options.episodes, options.seconds);
        Ok(sim_episodes(&options))
    } else {
        Ok(load_episodes_from_recordings(Path::new(data))?)
    }
}

#[cfg(feature = "codec")]
fn duration_text(secs: f64) -> String {
    let s = secs.max(0.0).round() as u64;
    if s >= 3600 { format!("{}h{:02}m", s / 3600, s / 60 % 60) } else { format!("{}m{:02}s", s / 60, s % 60) }
}

/// A progress line on stderr at most once a second (and at every validation).
#[cfg(feature = "codec")]
fn progress_printer(label: String) -> impl FnMut(&crate::codec::Progress) {
    let mut last = std::time::Instant::now() - std::time::Duration::from_secs(2);
    move |p: &crate::codec::Progress| {
        if p.val_mae_deg.is_none() && last.elapsed().as_secs_f64() < 1.0 && p.step != p.steps {
            return;
        }
        last = std::time::Instant::now();
        let width = 24;
        let filled = width * p.step / p.steps.max(1);
        let bar: String = (0..width).map(|i| if i < filled { '#' } else { '.' }).collect();
        let val = match (p.val_mae_deg, p.best_val_mae_deg) {
            (Some(v), Some(b)) => format!(" | val {v:.3} deg (best {b:.3})"),
            (None, Some(b)) => format!(" | best val {b:.3} deg"),
            _ => String::new(),
        };
        eprintln!(
            "{label} {} [{bar}] {}/{} loss {:.5} (recon {:.5}, kl {:.3} x {:.1e}) lr {:.2e}{val} | {:.1} steps/s, ETA {}",
            p.side.name(),
            p.step,
            p.steps,
            p.loss,
            p.recon,
            p.kl,
            p.kl_beta,
            p.learning_rate,
            p.step as f64 / p.elapsed_s.max(1e-9),
            duration_text(p.eta_s)
        );
    }
}

#[cfg(feature = "codec")]
fn codec_command(what: &CodecCommand, session: Option<&Path>) -> anyhow::Result<()> {
    use crate::codec::ActionCodec;
    use crate::codec::pipeline::{TrainOptions, evaluate, latent_sweep, train_codec};
    let session = load_session(session)?;
    let config = &session.codec;
    let horizon = session.chunk.horizon;
    match what {
        CodecCommand::Train { data, out, steps, batch_size, sim } => {
            let episodes = codec_episodes(data, sim, session.control.rate_hz)?;
            let options = TrainOptions {
                horizon,
                steps: steps.unwrap_or(config.steps),
                batch_size: batch_size.unwrap_or(config.batch_size),
                device: burn::tensor::Device::flex(),
            };
            eprintln!(
                "codec: {} episodes, {} steps per hand at batch {}, H = {horizon}, latent {}",
                episodes.len(),
                options.steps,
                options.batch_size,
                config.latent_dim
            );
            let mut codec = train_codec(&episodes, config, &options, &mut progress_printer("train".into()))?;
            codec.save(out).with_context(|| format!("saving the codec to {}", out.display()))?;
            let card = &codec.card;
            eprintln!(
                "codec: saved {} to {}: validation MAE {:.3} deg per joint (Frame PCA {:.3} deg)",
                card.codec_id(),
                out.display(),
                card.pooled_val_mae_deg(),
                card.training.pca_val_mae_deg.unwrap_or(f64::NAN)
            );
            Ok(())
        }
        CodecCommand::Eval { model, data, json, no_sweep, sweep_steps, plot, sim } => {
            let codec = ActionCodec::load(model)?;
            let episodes = codec_episodes(data, sim, session.control.rate_hz)?;
            let mut report = evaluate(&codec, &episodes, config)?;
            if !no_sweep {
                let options = TrainOptions {
                    horizon: codec.horizon(),
                    steps: sweep_steps.unwrap_or(codec.card.training.steps),
                    batch_size: codec.card.training.batch_size,
                    device: burn::tensor::Device::flex(),
                };
                let sides = crate::layout::Side::BOTH;
                let mut printers: std::collections::BTreeMap<usize, _> = std::collections::BTreeMap::new();
                report.sweep = latent_sweep(&episodes, config, &options, &sides, &mut |width, p| {
                    printers.entry(width).or_insert_with(|| progress_printer(format!("sweep z={width}")))(p)
                })?;
                let path = plot.clone().unwrap_or_else(|| model.join("latent_sweep.svg"));
                std::fs::write(&path, crate::codec::plot::sweep_svg(&report.sweep))
                    .with_context(|| format!("writing {}", path.display()))?;
                eprintln!("codec: sweep plot written to {}", path.display());
            }
            if *json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print_eval(&report);
            }
            Ok(())
        }
        CodecCommand::Seal { model } => {
            let codec = ActionCodec::seal(model)?;
            eprintln!("codec: sealed {} as {}", model.display(), codec.card.codec_id());
            Ok(())
        }
        CodecCommand::Encode { model, episodes, out } => {
            let job = crate::codec::encode_job::EncodeJob::spawn(model.clone(), episodes.clone(), out.clone())?;
            let mut shown = 0;
            loop {
                let p = job.progress();
                for path in &p.written[shown..] {
                    eprintln!("codec: [{}/{}] {}", shown + 1, p.total, path.display());
                    shown += 1;
                }
                if p.finished {
                    break;
                }
                std::thread::sleep(std::time::Duration::from_millis(100));
            }
            let p = job.join()?;
            eprintln!("codec: {} episodes, {} latent chunks written to {}", p.done, p.chunks, out.display());
            Ok(())
        }
    }
}

#[cfg(feature = "codec")]
fn print_eval(report: &crate::codec::EvalReport) {
    println!(
        "codec {} (latent {} per hand), {} held-out episodes",
        report.codec_id, report.latent_dim, report.episodes_val
    );
    if !report.same_data_as_training {
        println!("note: this data is not the codec's training data; the held-out split differs");
    }
    for hand in &report.hands {
        println!("\n{} hand ({} windows)   codec deg   PCA deg", hand.side.name(), hand.windows);
        for (j, name) in hand.joint_names.iter().enumerate() {
            println!("  {name:<24} {:>9.3} {:>9.3}", hand.codec.per_joint_deg[j], hand.pca.per_joint_deg[j]);
        }
        for (f, finger) in ["thumb", "index", "middle", "ring", "little"].iter().enumerate() {
            println!("  finger {finger:<17} {:>9.3} {:>9.3}", hand.codec.per_finger_deg[f], hand.pca.per_finger_deg[f]);
        }
        println!("  pooled {:<17} {:>9.3} {:>9.3}", "", hand.codec.pooled_deg, hand.pca.pooled_deg);
    }
    println!(
        "\nboth hands pooled: codec {:.3} deg, Frame PCA {:.3} deg",
        report.codec_pooled_deg, report.pca_pooled_deg
    );
    for p in &report.sweep {
        println!("sweep latent {:>2}: codec {:.3} deg, PCA {:.3} deg", p.width, p.codec_deg, p.pca_deg);
    }
}

/// `codec`, or the sim codec in `<out>/codec`, trained there once.
#[cfg(feature = "codec")]
fn sim_codec_dir(codec: Option<&Path>, out: &Path, session: &crate::config::SessionConfig) -> anyhow::Result<PathBuf> {
    if let Some(dir) = codec {
        return Ok(dir.to_path_buf());
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let dir = out.join("codec");
    if !dir.join(crate::codec::card::CARD_FILE).exists() {
        eprintln!("rl: training the sim codec once into {}", dir.display());
    }
    crate::experiment::residual_rl::ensure_sim_codec(&dir, session)?;
    Ok(dir)
}

#[cfg(feature = "codec")]
fn rl_command(what: &RlCommand, rig: &Path, session: Option<&Path>) -> anyhow::Result<()> {
    use crate::experiment::residual_rl::{RlExperimentOptions, run_experiment};
    let (task, variant, seeds, transitions, joint_at, paper_scale, codec, out, json) = match what {
        RlCommand::Experiment {
            task,
            variant,
            seeds,
            first_seed,
            transitions,
            joint_at,
            paper_scale,
            codec,
            out,
            json,
        } => (task, variant, *first_seed..*first_seed + *seeds, transitions, joint_at, paper_scale, codec, out, json),
        RlCommand::Merge { reports, out } => {
            let mut parts = Vec::new();
            for path in reports {
                let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
                parts.push(
                    serde_json::from_str(&text)
                        .with_context(|| format!("{}: not an rl experiment report", path.display()))?,
                );
            }
            let report = crate::experiment::residual_rl::RlExperimentReport::merge(parts)?;
            write_rl_report(&report, out)?;
            print_rl_summary(&report);
            return Ok(());
        }
        RlCommand::Plot { task, out } => {
            let png = crate::experiment::residual_rl::plot_task(out, *task)?;
            eprintln!("rl: wrote {} and its .svg", png.display());
            return Ok(());
        }
        RlCommand::Reach { task, codec, out } => {
            let session = load_session(session)?;
            let codec = crate::codec::ActionCodec::load(&sim_codec_dir(codec.as_deref(), out, &session)?)?;
            let report = crate::experiment::task_reach::measure_reach(&codec, *task, &session.rl, &session.chunk)?;
            println!("{}", serde_json::to_string_pretty(&report)?);
            let violations = report.violations();
            anyhow::ensure!(
                violations.is_empty(),
                "{} task premises do not hold: {}",
                task.name(),
                violations.join("; ")
            );
            return Ok(());
        }
    };
    let mut session = load_session(session)?;
    if !paper_scale {
        session.rl = session.rl.sim_scale();
    }
    let codec_dir = sim_codec_dir(codec.as_deref(), out, &session)?;
    let options = RlExperimentOptions {
        task: *task,
        variant: *variant,
        seeds: seeds.collect(),
        transitions: transitions.unwrap_or(session.rl.budget_transitions),
        joint_at_transitions: *joint_at,
        session,
    };
    let loaded = LoadedRig::load(rig)?;
    let report = run_experiment(&loaded, &codec_dir, &options, &mut |p| {
        eprintln!(
            "rl {} {:?} seed {}: {} transitions ({} episodes): eval success {:.2} (training {:.2}, size misses by axis {:?}), eval residual rms {:.4}, deficit left {:.3}, error elsewhere {:.3?} [{:.0} s]",
            task.name(),
            variant,
            p.seed,
            p.transitions,
            p.episodes,
            p.success_rate,
            p.train_success_rate,
            p.train_size_misses,
            p.eval_residual_rms,
            p.eval_remaining_deficit,
            p.eval_error_elsewhere,
            p.wall_s
        )
    })?;
    let report_json = write_rl_report(&report, out)?;
    if *json {
        println!("{report_json}");
    } else {
        print_rl_summary(&report);
    }
    Ok(())
}

/// `<out>/<task>_<variant>.csv` and `.json`, and the task's plot over every variant in `out`.
/// Returns the JSON.
#[cfg(feature = "codec")]
fn write_rl_report(report: &crate::experiment::residual_rl::RlExperimentReport, out: &Path) -> anyhow::Result<String> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let stem = out.join(format!("{}_{}", report.task.name(), format!("{:?}", report.variant).to_lowercase()));
    let json = serde_json::to_string_pretty(report)?;
    for (ext, text) in [("csv", crate::experiment::residual_rl::curve_csv(report)), ("json", json.clone())] {
        let path = stem.with_extension(ext);
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    let plot = crate::experiment::residual_rl::plot_task(out, report.task)?;
    eprintln!("rl: wrote {}.csv/.json and {}", stem.display(), plot.display());
    Ok(json)
}

#[cfg(feature = "codec")]
fn print_rl_summary(report: &crate::experiment::residual_rl::RlExperimentReport) {
    println!(
        "{} {:?}: reference {:.2} -> {:.2} after {} transitions (mean of {} seeds; best of the mean curve {:.2}, mean of each seed's best {:.2}), {:.0} s",
        report.task.name(),
        report.variant,
        report.reference_success_rate,
        report.final_success_rate,
        report.transitions,
        report.runs.len(),
        report.best_mean_curve_rate,
        report.best_success_rate,
        report.wall_s
    );
}
