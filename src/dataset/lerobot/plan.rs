//! Which episodes an export takes, from one session folder or several (other stations too), and
//! what keeps them one dataset: every episode at the same fps, with the same cameras at the same
//! frame size, and no recording in it twice. A mismatch is refused, naming both sides, unless the
//! export is told how to reconcile it (camera renames) or to leave such episodes out.

use super::features::CameraShape;
use super::source::{SourceEpisode, jpeg_size};
use crate::record::{EpisodeEntry, EpisodeKind, FileState, Outcome, SessionIndex};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;

/// One episode to export.
#[derive(Clone, Debug)]
pub(crate) struct PlannedEpisode {
    pub session_dir: PathBuf,
    /// The session's name in its index.
    pub session: String,
    pub entry: EpisodeEntry,
}

impl PlannedEpisode {
    pub fn file(&self) -> PathBuf {
        self.session_dir.join(&self.entry.file)
    }

    /// How errors name the episode.
    pub fn label(&self) -> String {
        format!("episode {} of session {} ({})", self.entry.index, self.session, self.file().display())
    }
}

/// Whether an indexed episode is training data: kept demonstrations and corrections.
fn exported(entry: &EpisodeEntry, round: u32) -> bool {
    matches!(entry.kind, EpisodeKind::Demonstration | EpisodeKind::Correction)
        && entry.outcome != Outcome::Discarded
        && matches!(entry.state, FileState::Complete | FileState::Recovered)
        && entry.dagger_round <= round
}

/// The episodes of `sessions` up to `round` (default: the newest round of any of them), in the
/// order given and index order within a session; and the round.
pub(crate) fn plan(sessions: &[PathBuf], round: Option<u32>) -> anyhow::Result<(Vec<PlannedEpisode>, u32)> {
    if sessions.is_empty() {
        anyhow::bail!("no session folder given: name one or more with --session <dir>");
    }
    let mut indexes = Vec::new();
    for dir in sessions {
        let index = SessionIndex::load(dir)?
            .ok_or_else(|| anyhow::anyhow!("{}: no session.json (not a session folder)", dir.display()))?;
        indexes.push((dir, index));
    }
    let newest = indexes.iter().flat_map(|(_, i)| i.episodes.iter().map(|e| e.dagger_round)).max().unwrap_or(0);
    let round = round.unwrap_or(newest);
    let mut episodes = Vec::new();
    for (dir, index) in &indexes {
        for entry in index.episodes.iter().filter(|e| exported(e, round)) {
            episodes.push(PlannedEpisode {
                session_dir: dir.to_path_buf(),
                session: index.session.clone(),
                entry: entry.clone(),
            });
        }
    }
    if episodes.is_empty() {
        let dirs: Vec<String> = sessions.iter().map(|d| d.display().to_string()).collect();
        anyhow::bail!("{}: no kept demonstration or correction episode up to round {round}", dirs.join(", "));
    }
    Ok((episodes, round))
}

/// `--rename-camera OLD=NEW`: one station's camera names mapped onto the dataset's.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct CameraRenames(pub Vec<(String, String)>);

impl std::str::FromStr for CameraRenames {
    type Err = String;

    /// `OLD=NEW`; several are given as several flags.
    fn from_str(s: &str) -> Result<Self, String> {
        match s.split_once('=') {
            Some((old, new)) if !old.is_empty() && !new.is_empty() && !new.contains('/') => {
                Ok(CameraRenames(vec![(old.to_string(), new.to_string())]))
            }
            _ => Err(format!("`{s}` is not OLD=NEW (two camera names, no `/` in the new one)")),
        }
    }
}

impl CameraRenames {
    pub fn merged(all: &[CameraRenames]) -> Self {
        CameraRenames(all.iter().flat_map(|r| r.0.iter().cloned()).collect())
    }

    /// Rename the episode's cameras; two cameras may not end up with one name.
    pub(crate) fn apply(&self, label: &str, source: &mut SourceEpisode) -> anyhow::Result<()> {
        if self.0.is_empty() {
            return Ok(());
        }
        let mut renamed = BTreeMap::new();
        for (name, track) in std::mem::take(&mut source.cameras) {
            let new = self.0.iter().find(|(old, _)| *old == name).map_or(name.clone(), |(_, new)| new.clone());
            if renamed.insert(new.clone(), track).is_some() {
                anyhow::bail!("{label}: renaming camera {name} to {new} gives two cameras that name");
            }
        }
        source.cameras = renamed;
        Ok(())
    }
}

/// The fps and the cameras of one episode.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct EpisodeShape {
    pub fps: u32,
    pub cameras: Vec<CameraShape>,
}

impl EpisodeShape {
    /// `rate_hz` is the episode's recorded control rate (0 where the file does not say; then
    /// `fallback_fps`). Every frame of a camera must have its first frame's size.
    pub(crate) fn of(label: &str, source: &SourceEpisode, rate_hz: f64, fallback_fps: u32) -> anyhow::Result<Self> {
        let fps = if rate_hz > 0.0 {
            if (rate_hz - rate_hz.round()).abs() > 1e-6 || rate_hz > f64::from(u16::MAX) {
                anyhow::bail!("{label}: recorded at {rate_hz} Hz, which LeRobot's integer fps cannot hold");
            }
            rate_hz.round() as u32
        } else {
            fallback_fps
        };
        let mut cameras = Vec::new();
        for (name, track) in &source.cameras {
            let (width, height) = track
                .jpeg
                .first()
                .and_then(|j| jpeg_size(j))
                .ok_or_else(|| anyhow::anyhow!("{label}: camera {name} has no readable JPEG"))?;
            if let Some((w, h)) = track.jpeg.iter().find_map(|j| jpeg_size(j).filter(|&s| s != (width, height))) {
                anyhow::bail!("{label}: camera {name} has a {w}x{h} frame among {width}x{height} ones");
            }
            cameras.push(CameraShape { name: name.clone(), width, height });
        }
        Ok(EpisodeShape { fps, cameras })
    }

    /// Why `other` cannot join a dataset of this shape, naming both sides; `None` if it can.
    pub(crate) fn mismatch(&self, first: &str, other: &EpisodeShape, label: &str) -> Option<String> {
        let names = |s: &EpisodeShape| s.cameras.iter().map(|c| c.name.clone()).collect::<Vec<_>>();
        if other.fps != self.fps {
            return Some(format!(
                "{label} was recorded at {} fps, {first} at {} fps: export them as separate datasets",
                other.fps, self.fps
            ));
        }
        if names(other) != names(self) {
            return Some(format!(
                "{label} has cameras {:?}, {first} has {:?}: map one set onto the other with \
                 --rename-camera OLD=NEW, or leave such episodes out with --skip-mismatched",
                names(other),
                names(self)
            ));
        }
        let differs = self.cameras.iter().zip(&other.cameras).find(|(a, b)| a != b);
        differs.map(|(a, b)| {
            format!(
                "{label} has camera {} at {}x{}, {first} at {}x{}: export them as separate datasets",
                b.name, b.width, b.height, a.width, a.height
            )
        })
    }
}

/// An episode left out by `--skip-mismatched`, and why.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SkippedEpisode {
    pub file: PathBuf,
    pub why: String,
}

/// Recordings seen so far, by content hash: the same file from two folders (a session given
/// twice, or copied to another station) would be counted twice.
#[derive(Default)]
pub(crate) struct SeenRecordings(HashMap<String, String>);

impl SeenRecordings {
    pub(crate) fn check(&mut self, sha256: &str, label: &str) -> anyhow::Result<()> {
        if let Some(earlier) = self.0.get(sha256) {
            anyhow::bail!("{label} is the same recording as {earlier} (sha256 {sha256}): it would be counted twice");
        }
        self.0.insert(sha256.to_string(), label.to_string());
        Ok(())
    }
}

/// The session folders' names, for the report.
pub(crate) fn session_names(episodes: &[PlannedEpisode]) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for e in episodes {
        if !names.contains(&e.session) {
            names.push(e.session.clone());
        }
    }
    names
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn shape(fps: u32, cams: &[(&str, u32)]) -> EpisodeShape {
        EpisodeShape {
            fps,
            cameras: cams.iter().map(|(n, w)| CameraShape { name: n.to_string(), width: *w, height: 224 }).collect(),
        }
    }

    #[test]
    fn mismatches_name_both_sides() {
        let a = shape(30, &[("head", 224), ("wrist", 224)]);
        assert_eq!(a.mismatch("A", &a.clone(), "B"), None);
        let names = a.mismatch("A", &shape(30, &[("top", 224), ("wrist", 224)]), "B").unwrap();
        assert!(
            names.contains("\"top\"") && names.contains("\"head\"") && names.contains("--rename-camera"),
            "{names}"
        );
        let fps = a.mismatch("A", &shape(50, &[("head", 224), ("wrist", 224)]), "B").unwrap();
        assert!(fps.contains("50 fps") && fps.contains("30 fps"), "{fps}");
        let size = a.mismatch("A", &shape(30, &[("head", 320), ("wrist", 224)]), "B").unwrap();
        assert!(size.contains("320x224") && size.contains("224x224"), "{size}");
    }

    #[test]
    fn renames_parse_and_a_recording_counts_once() {
        let r: CameraRenames = "top=head".parse().unwrap();
        assert_eq!(r.0, vec![("top".to_string(), "head".to_string())]);
        assert!("top".parse::<CameraRenames>().is_err());
        assert!("a=b/c".parse::<CameraRenames>().is_err());
        let mut seen = SeenRecordings::default();
        seen.check("ab", "episode 0 of A").unwrap();
        let err = seen.check("ab", "episode 0 of B").unwrap_err().to_string();
        assert!(err.contains("episode 0 of A") && err.contains("episode 0 of B") && err.contains("twice"), "{err}");
    }
}
