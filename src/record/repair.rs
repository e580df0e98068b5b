//! Bringing a session index back in line with its files after a crash: an entry still marked
//! `recording` whose `.mcap` was finished (the crash came between the rename and the index write)
//! is marked complete with the file's frames and kind; an entry whose kind differs from the kind
//! its file records (a takeover the index never heard of) takes the file's. `dexloop inspect
//! --repair DIR` runs it alone; `dexloop recover DIR` first recovers every unfinished `.partial`.
//! Files are never modified.

use super::RecordError;
use super::index::{FileState, SessionIndex, update_index};
use super::inspect::inspect_file;
use super::recover::{RecoverReport, recover};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};

/// What a repair changed, and what it left for a person.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RepairReport {
    pub dir: PathBuf,
    /// Partial files recovered first (`recover DIR` only).
    pub recovered: Vec<RecoverReport>,
    /// One line per index entry changed.
    pub repaired: Vec<String>,
    /// One line per entry that could not be set right (a missing or unreadable file).
    pub problems: Vec<String>,
}

/// Recover every unfinished episode of the session in `dir`, then repair its index.
pub fn recover_session(dir: &Path) -> Result<RepairReport, RecordError> {
    let index = load(dir)?;
    let mut recovered = Vec::new();
    for entry in index.episodes.iter().filter(|e| e.state == FileState::Recording) {
        let partial = dir.join(format!("{}.partial", entry.file));
        if partial.exists() && !dir.join(&entry.file).exists() {
            recovered.push(recover(&partial)?);
        }
    }
    let mut report = repair_index(dir)?;
    report.recovered = recovered;
    Ok(report)
}

/// Set the index of the session in `dir` right from its finished files.
pub fn repair_index(dir: &Path) -> Result<RepairReport, RecordError> {
    let index = load(dir)?;
    let mut report = RepairReport { dir: dir.to_path_buf(), ..RepairReport::default() };
    // Read the files outside the index lock; apply the changes under it.
    let mut changes = Vec::new();
    for entry in &index.episodes {
        let path = dir.join(&entry.file);
        if matches!(entry.state, FileState::Deleted) {
            continue;
        }
        if !path.exists() {
            if entry.state == FileState::Recording {
                let partial = dir.join(format!("{}.partial", entry.file));
                report.problems.push(if partial.exists() {
                    format!("{}: not finished; run `dexloop recover {}`", entry.file, dir.display())
                } else {
                    format!("{}: missing (no .mcap and no .partial)", entry.file)
                });
            }
            continue;
        }
        let file = match inspect_file(&path) {
            Ok(f) => f,
            Err(e) => {
                report.problems.push(format!("{}: unreadable: {e}", entry.file));
                continue;
            }
        };
        let kind = file.meta.as_ref().map(|m| m.kind).unwrap_or(entry.kind);
        let complete = entry.state == FileState::Recording && file.end.is_some();
        if complete || kind != entry.kind {
            changes.push((entry.index, complete.then_some(file), kind));
        }
    }
    update_index(
        dir,
        || index.clone(),
        |index| {
            for (episode, finished, kind) in &changes {
                let Some(entry) = index.entry_mut(*episode) else { continue };
                let mut said = Vec::new();
                if let Some(file) = finished {
                    entry.state = FileState::Complete;
                    entry.frames = file.frames;
                    entry.duration_s = file.end.as_ref().map_or(file.duration_s, |e| e.duration_s);
                    entry.dropped = file.end.as_ref().map_or(0, |e| e.dropped);
                    said.push(format!("finished file, index said recording: marked complete ({} frames)", file.frames));
                }
                if entry.kind != *kind {
                    said.push(format!("kind {} -> {} (as its file records)", entry.kind.name(), kind.name()));
                    entry.kind = *kind;
                }
                if !said.is_empty() {
                    report.repaired.push(format!("{}: {}", entry.file, said.join("; ")));
                }
            }
            Ok(())
        },
    )?;
    Ok(report)
}

fn load(dir: &Path) -> Result<SessionIndex, RecordError> {
    SessionIndex::load(dir)?.ok_or_else(|| RecordError::Index {
        path: SessionIndex::path(dir),
        what: "not a session directory (no session index)".into(),
    })
}

impl fmt::Display for RepairReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for r in &self.recovered {
            write!(f, "{r}")?;
        }
        writeln!(f, "session {}: {} index entries repaired", self.dir.display(), self.repaired.len())?;
        for line in &self.repaired {
            writeln!(f, "  repaired {line}")?;
        }
        for line in &self.problems {
            writeln!(f, "  problem {line}")?;
        }
        Ok(())
    }
}
