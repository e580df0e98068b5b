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
    let DatasetCommand::Manifest { sessions, round, out } = what;
    let alpha_new = load_session(session)?.dagger.alpha_new;
    let manifest = crate::dataset::manifest::build_manifest(sessions, *round, alpha_new)?;
    match out {
        Some(path) => Ok(crate::dataset::manifest::write_manifest(&manifest, path)?),
        None => print_json(&manifest),
    }
}

/// `export lerobot`: `session_dir` is the global `--session`, which names the recorded session here.
pub(super) fn export(what: &ExportCommand, session_dir: Option<&Path>) -> anyhow::Result<()> {
    let ExportCommand::Lerobot { out, round, latent, settings, images } = what;
    let session_dir = session_dir.ok_or_else(|| anyhow::anyhow!("--session <dir> is required"))?.to_path_buf();
    let settings = load_session(settings.as_deref())?;
    let options = crate::dataset::lerobot::ExportOptions {
        session_dir,
        out: out.clone(),
        round: *round,
        alpha_new: settings.dagger.alpha_new,
        fps: settings.control.rate_hz.round() as u32,
        storage: crate::dataset::lerobot::storage_for(*images),
        latent: latent.clone(),
    };
    print_json(&crate::dataset::lerobot::export_lerobot(&options)?)
}
