//! Commands over recordings: inspect, recover, label, the DAgger round manifest and the LeRobot
//! export.

use super::print_json;
use crate::session::headless::load_session;
use clap::Subcommand;
use std::path::{Path, PathBuf};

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
    /// The fleet's dataset host, and a station publishing to it (`serve`, `publish`, `fleet-export`).
    #[cfg(feature = "fleet")]
    #[command(flatten)]
    Fleet(super::fleet::FleetDatasetCommand),
}

#[derive(Subcommand, Debug)]
pub enum ExportCommand {
    /// A LeRobotDataset folder of the demonstrations and corrections of one or more sessions. The
    /// session folders are given with `--session <dir>`, once per session (here it names recorded
    /// sessions, not a settings file).
    Lerobot {
        #[arg(long)]
        out: PathBuf,
        /// v2.1 is what stock openpi reads (its pinned LeRobot, lerobot 0.3.x); v3.0 is lerobot 0.4.x's.
        #[arg(long, default_value = "v2.1")]
        format: crate::dataset::lerobot::Format,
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
        /// Map a session's camera name onto the dataset's (`OLD=NEW`; repeat for more).
        #[arg(long = "rename-camera", value_name = "OLD=NEW")]
        renames: Vec<crate::dataset::lerobot::CameraRenames>,
        /// Leave out episodes whose fps, cameras or frame sizes differ from the first episode's
        /// (listed in the report) instead of refusing the export.
        #[arg(long)]
        skip_mismatched: bool,
    },
}

pub(super) fn parse_outcome(s: &str) -> Result<crate::record::Outcome, String> {
    match crate::record::Outcome::from_name(s) {
        Some(crate::record::Outcome::Discarded) | None => {
            Err(format!("`{s}` is not a label: use success, failure or unlabelled"))
        }
        Some(o) => Ok(o),
    }
}

/// Print a report as text, or as JSON with `--json`.
pub(super) fn print_report<R: std::fmt::Display + serde::Serialize>(report: &R, json: bool) -> anyhow::Result<()> {
    if json {
        print_json(report)
    } else {
        println!("{report}");
        Ok(())
    }
}

pub(super) fn label(session_dir: &Path, episode: u32, outcome: crate::record::Outcome) -> anyhow::Result<()> {
    let entry = crate::record::label(session_dir, episode, outcome)?;
    println!("episode {} ({}) labelled {}", entry.index, entry.kind, entry.outcome);
    Ok(())
}

pub(super) fn dataset(what: &DatasetCommand, session: Option<&Path>) -> anyhow::Result<()> {
    let (sessions, round, out) = match what {
        DatasetCommand::Manifest { sessions, round, out } => (sessions, round, out),
        #[cfg(feature = "fleet")]
        DatasetCommand::Fleet(what) => return super::fleet::dataset_command(what),
    };
    let alpha_new = load_session(session)?.dagger.alpha_new;
    let manifest = crate::dataset::manifest::build_manifest(sessions, *round, alpha_new)?;
    match out {
        Some(path) => Ok(crate::dataset::manifest::write_manifest(&manifest, path)?),
        None => print_json(&manifest),
    }
}

/// `export lerobot`: `sessions` are the global `--session`s, which name recorded sessions here.
pub(super) fn export(what: &ExportCommand, sessions: &[PathBuf]) -> anyhow::Result<()> {
    let ExportCommand::Lerobot { out, format, round, latent, settings, images, renames, skip_mismatched } = what;
    if sessions.is_empty() {
        anyhow::bail!("--session <dir> is required (once per session to merge)");
    }
    let settings = load_session(settings.as_deref())?;
    let options = crate::dataset::lerobot::ExportOptions {
        sessions: sessions.to_vec(),
        out: out.clone(),
        format: *format,
        round: *round,
        alpha_new: settings.dagger.alpha_new,
        fps: settings.control.rate_hz.round() as u32,
        storage: crate::dataset::lerobot::storage_for(*images),
        latent: latent.clone(),
        renames: crate::dataset::lerobot::CameraRenames::merged(renames),
        skip_mismatched: *skip_mismatched,
    };
    print_json(&crate::dataset::lerobot::export_lerobot(&options)?)
}
