//! `dexloop learner ...`, `dexloop fleet ...` and the fleet's `dataset` commands (feature `fleet`).

use crate::config::FleetConfig;
use crate::fleet;
use crate::session::headless::load_session;
use clap::Subcommand;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// `dexloop learner ...`
#[derive(Subcommand, Debug)]
pub enum LearnerCommand {
    /// Run the residual learner for the fleet's stations: episodes in over Zenoh, actor
    /// snapshots out, its inbox kept in `--state` (a restart resumes from it).
    Serve {
        /// This learner's fleet file (its `id`, endpoints, keys, accepted stations).
        #[arg(long)]
        fleet: PathBuf,
        #[arg(long, default_value = "learner-state")]
        state: PathBuf,
        /// Seeds the nets and the batch sampling.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Use the session's `[rl]` as it is instead of the sim scale (as `rl experiment`).
        #[arg(long)]
        paper_scale: bool,
        /// Stop after this many seconds (default: run until killed).
        #[arg(long)]
        seconds: Option<f64>,
        #[command(flatten)]
        device: super::DeviceArg,
    },
}

/// `dexloop fleet ...`
#[derive(Subcommand, Debug)]
pub enum FleetCommand {
    /// Every member the fleet can see: liveliness, version, and its status numbers.
    Status {
        #[arg(long)]
        fleet: PathBuf,
        /// How long to wait for answers (s).
        #[arg(long, default_value_t = 2.0)]
        timeout_s: f64,
        #[arg(long)]
        json: bool,
    },
    /// A Zenoh router in this process (Zenoh's own router; `zenohd` does the same job).
    Router {
        /// Endpoints to listen on.
        #[arg(long, default_value = "tcp/127.0.0.1:7447")]
        listen: Vec<String>,
        /// Zenoh's configuration file (TLS, access control).
        #[arg(long)]
        zenoh_config: Option<PathBuf>,
        /// Stop after this many seconds (default: run until killed).
        #[arg(long)]
        seconds: Option<f64>,
    },
    /// Write a member's Ed25519 key pair: `<dir>/<id>.key` (mode 600) and `<dir>/<id>.pub`.
    Keygen {
        #[arg(long)]
        id: String,
        #[arg(long, default_value = "fleet-keys")]
        dir: PathBuf,
    },
}

/// The fleet's `dataset ...` commands (flattened into `dexloop dataset`).
#[derive(Subcommand, Debug)]
pub enum FleetDatasetCommand {
    /// Store the fleet's closed episodes under `--root`, once each, and build the merged LeRobot
    /// export on request.
    Serve {
        #[arg(long)]
        fleet: PathBuf,
        #[arg(long)]
        root: PathBuf,
        #[arg(long)]
        seconds: Option<f64>,
    },
    /// Publish the closed episodes of these session folders that the fleet's dataset host lacks.
    Publish {
        #[arg(long)]
        fleet: PathBuf,
        #[arg(long = "session-dir", required = true)]
        sessions: Vec<PathBuf>,
        /// Publish again every this many seconds (a station catching up as it records).
        #[arg(long)]
        every_s: Option<f64>,
    },
    /// Ask the fleet's dataset host for its merged LeRobot export.
    FleetExport {
        #[arg(long)]
        fleet: PathBuf,
        #[arg(long, default_value_t = 600.0)]
        timeout_s: f64,
    },
}

/// Wait `seconds`, or forever.
fn run_for(seconds: Option<f64>, finished: impl Fn() -> bool) {
    let deadline = seconds.map(|s| std::time::Instant::now() + Duration::from_secs_f64(s));
    while !finished() && deadline.is_none_or(|d| std::time::Instant::now() < d) {
        std::thread::sleep(Duration::from_millis(50));
    }
}

pub(super) fn learner_command(what: &LearnerCommand, session: Option<&Path>) -> anyhow::Result<()> {
    let LearnerCommand::Serve { fleet, state, seed, paper_scale, seconds, device } = what;
    let mut session = load_session(session)?;
    device.apply(&mut session);
    if !paper_scale {
        session.rl = session.rl.sim_scale();
    }
    let fleet = FleetConfig::load(fleet)?;
    let options = fleet::learner_host::LearnerHostOptions { fleet, session, state: state.clone(), seed: *seed };
    let host = fleet::learner_host::LearnerHost::start(options)?;
    eprintln!("learner serving; state in {}", state.display());
    run_for(*seconds, || host.finished());
    eprintln!("learner: {}", serde_json::to_string(&host.status())?);
    host.shutdown()
}

pub(super) fn fleet_command(what: &FleetCommand) -> anyhow::Result<()> {
    match what {
        FleetCommand::Status { fleet, timeout_s, json } => {
            let config = FleetConfig::load(fleet)?;
            let session = fleet::session::open(&config, fleet::session::Mode::Member)?;
            let seen = fleet::presence::survey(
                &session,
                &fleet::keys::Keys::of(&config),
                Duration::from_secs_f64(*timeout_s),
            )?;
            if *json { super::print_json(&seen) } else { Ok(print!("{}", fleet::presence::table(&seen))) }
        }
        FleetCommand::Router { listen, zenoh_config, seconds } => {
            let mut config = FleetConfig::local("router", &[]);
            config.listen = listen.clone();
            config.zenoh_config = zenoh_config.clone();
            let _router = fleet::session::open(&config, fleet::session::Mode::Router)?;
            eprintln!("zenoh router listening on {listen:?}");
            run_for(*seconds, || false);
            Ok(())
        }
        FleetCommand::Keygen { id, dir } => {
            anyhow::ensure!(crate::config::valid_name(id), "id {id:?}: use letters, digits, '-' or '_'");
            let (key, public) = fleet::identity::keygen(dir, id)?;
            println!("{}\n{}", key.display(), public.display());
            Ok(())
        }
    }
}

pub(super) fn dataset_command(what: &FleetDatasetCommand) -> anyhow::Result<()> {
    match what {
        FleetDatasetCommand::Serve { fleet, root, seconds } => {
            let host = fleet::dataset_host::DatasetHost::start(FleetConfig::load(fleet)?, root.clone())?;
            eprintln!("dataset host serving {}", root.display());
            run_for(*seconds, || false);
            host.shutdown()
        }
        FleetDatasetCommand::Publish { fleet, sessions, every_s } => {
            let config = FleetConfig::load(fleet)?;
            loop {
                match fleet::dataset_host::publish_sessions(&config, sessions) {
                    Ok(report) => println!("{}", serde_json::to_string(&report)?),
                    Err(e) if every_s.is_some() => eprintln!("publish: {e:#} (trying again)"),
                    Err(e) => return Err(e),
                }
                let Some(every) = every_s else { return Ok(()) };
                std::thread::sleep(Duration::from_secs_f64(*every));
            }
        }
        FleetDatasetCommand::FleetExport { fleet, timeout_s } => {
            let report =
                fleet::dataset_host::request_export(&FleetConfig::load(fleet)?, Duration::from_secs_f64(*timeout_s))?;
            super::print_json(&report)
        }
    }
}
