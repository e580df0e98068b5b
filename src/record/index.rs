//! The session index `<dir>/<session>/session.json`: one entry per episode number ever handed
//! out, rewritten atomically on every change. Labels go here, never into a closed MCAP file.

use super::RecordError;
use super::fsutil::write_atomic;
use super::meta::{EpisodeKind, Outcome};
use super::writer::{episode_file_name, partial_file_name};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// File name of the index inside a session directory.
pub(crate) const INDEX_FILE: &str = "session.json";
/// Version of the index layout; bumped on an incompatible change.
pub(crate) const INDEX_FORMAT: u32 = 1;

/// Serializes read-modify-write cycles of index files within this process (the recorder thread
/// and `label` may race). Across processes (a `dexloop label` beside a running console) the
/// advisory lock on [`LOCK_FILE`] does the same.
static INDEX_LOCK: Mutex<()> = Mutex::new(());

/// Held (exclusively, `flock`) by whoever rewrites the session index.
pub const LOCK_FILE: &str = "session.json.lock";

/// Where an episode's file stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FileState {
    /// Being written, or the recorder stopped before finishing it (a `.partial` file is left).
    Recording,
    /// Finished cleanly: the `.mcap` is final.
    Complete,
    /// Rebuilt from a `.partial` by `recover`.
    Recovered,
    /// Discarded: the file was deleted.
    Deleted,
}

/// One episode in the index.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeEntry {
    pub index: u32,
    /// File name relative to the session directory (`0003.mcap`).
    pub file: String,
    pub kind: EpisodeKind,
    pub outcome: Outcome,
    pub state: FileState,
    pub dagger_round: u32,
    pub frames: u64,
    pub duration_s: f64,
    pub dropped: u64,
    /// Episode start on the session clock (ns since the Unix epoch for a real clock).
    pub started_ns: u64,
    pub task: String,
    pub prompt: String,
}

/// The whole index of one session.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SessionIndex {
    pub format: u32,
    pub session: String,
    pub rig: String,
    pub episodes: Vec<EpisodeEntry>,
}

impl SessionIndex {
    pub fn new(session: &str, rig: &str) -> Self {
        SessionIndex { format: INDEX_FORMAT, session: session.to_string(), rig: rig.to_string(), episodes: Vec::new() }
    }

    pub fn path(session_dir: &Path) -> PathBuf {
        session_dir.join(INDEX_FILE)
    }

    /// Read the index; `Ok(None)` if the session has none yet.
    pub fn load(session_dir: &Path) -> Result<Option<Self>, RecordError> {
        let path = Self::path(session_dir);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(RecordError::io(&path, "read", e)),
        };
        let index: SessionIndex =
            serde_json::from_str(&text).map_err(|e| RecordError::Index { path: path.clone(), what: e.to_string() })?;
        if index.format != INDEX_FORMAT {
            return Err(RecordError::Index {
                path,
                what: format!("format {} is not the supported format {INDEX_FORMAT}", index.format),
            });
        }
        // Entries name files inside this folder only: export reads them and discard deletes them.
        if let Some(e) = index.episodes.iter().find(|e| !plain_file_name(&e.file)) {
            return Err(RecordError::Index {
                path,
                what: format!(
                    "episode {} names the file {:?}, which is not a plain name inside the session folder",
                    e.index, e.file
                ),
            });
        }
        Ok(Some(index))
    }

    /// Write the index atomically.
    pub fn save(&self, session_dir: &Path) -> Result<(), RecordError> {
        let path = Self::path(session_dir);
        let text = serde_json::to_vec_pretty(self)
            .map_err(|e| RecordError::Index { path: path.clone(), what: format!("cannot serialize: {e}") })?;
        write_atomic(&path, &text)
    }

    pub fn entry(&self, episode: u32) -> Option<&EpisodeEntry> {
        self.episodes.iter().find(|e| e.index == episode)
    }

    pub(crate) fn entry_mut(&mut self, episode: u32) -> Option<&mut EpisodeEntry> {
        self.episodes.iter_mut().find(|e| e.index == episode)
    }

    /// The next unused episode number: after every number in the index and every episode file
    /// in the directory, so a number is never handed out twice, even if the index was lost.
    pub(crate) fn next_episode(&self, session_dir: &Path) -> u32 {
        let from_index = self.episodes.iter().map(|e| e.index + 1).max().unwrap_or(0);
        let from_files = episode_numbers_on_disk(session_dir).into_iter().map(|n| n + 1).max().unwrap_or(0);
        from_index.max(from_files)
    }
}

/// One path component that is a file name: no separator, not `.` or `..`, not absolute.
fn plain_file_name(name: &str) -> bool {
    let path = Path::new(name);
    !name.is_empty() && !name.contains(['/', '\\']) && path.file_name().is_some_and(|f| f == name)
}

/// Episode numbers that have a `.mcap` or `.mcap.partial` file in `session_dir`.
pub(crate) fn episode_numbers_on_disk(session_dir: &Path) -> Vec<u32> {
    let Ok(entries) = std::fs::read_dir(session_dir) else {
        return Vec::new();
    };
    let mut out: Vec<u32> = entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let stem = name.strip_suffix(".mcap.partial").or_else(|| name.strip_suffix(".mcap"))?;
            let n: u32 = stem.parse().ok()?;
            // Only our own naming counts, so `12.mcap` copied in by hand does not shift numbering.
            (name == episode_file_name(n) || name == partial_file_name(n)).then_some(n)
        })
        .collect();
    out.sort_unstable();
    out.dedup();
    out
}

/// Load (or start) the index, apply `change`, save atomically; all under the process-wide lock.
pub(crate) fn update_index<T>(
    session_dir: &Path,
    new_index: impl FnOnce() -> SessionIndex,
    change: impl FnOnce(&mut SessionIndex) -> Result<T, RecordError>,
) -> Result<T, RecordError> {
    let _guard = INDEX_LOCK.lock().unwrap_or_else(|p| p.into_inner());
    let lock_path = session_dir.join(LOCK_FILE);
    let lock = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&lock_path)
        .map_err(|e| RecordError::io(&lock_path, "open the index lock", e))?;
    // Released when `lock` is closed at the end of this call (or when the process dies).
    lock.lock().map_err(|e| RecordError::io(&lock_path, "take the index lock", e))?;
    let mut index = SessionIndex::load(session_dir)?.unwrap_or_else(new_index);
    let out = change(&mut index)?;
    index.save(session_dir)?;
    Ok(out)
}

/// Label a closed episode. Touches only the index, never the MCAP file. Refuses to label an
/// episode that was discarded, and refuses `Outcome::Discarded` as a label (discarding deletes
/// data, so it happens only through the recorder).
pub fn label(session_dir: &Path, episode: u32, outcome: Outcome) -> Result<EpisodeEntry, RecordError> {
    if outcome == Outcome::Discarded {
        return Err(RecordError::Refused {
            session_dir: session_dir.to_path_buf(),
            episode,
            what: "`discarded` is not a label; discard the episode through the recorder".into(),
        });
    }
    if SessionIndex::load(session_dir)?.is_none() {
        return Err(RecordError::Index { path: SessionIndex::path(session_dir), what: "no session index here".into() });
    }
    update_index(
        session_dir,
        || SessionIndex::new("", ""),
        |index| {
            let entry = index
                .entry_mut(episode)
                .ok_or_else(|| RecordError::NoSuchEpisode { session_dir: session_dir.to_path_buf(), episode })?;
            if entry.outcome == Outcome::Discarded {
                return Err(RecordError::Refused {
                    session_dir: session_dir.to_path_buf(),
                    episode,
                    what: "it was discarded".into(),
                });
            }
            entry.outcome = outcome;
            Ok(entry.clone())
        },
    )
}

/// Change a closed episode's kind in the index (a policy episode in which the operator took over
/// becomes a correction). Like [`label`], it never touches the MCAP file.
pub fn reclassify(session_dir: &Path, episode: u32, kind: EpisodeKind) -> Result<EpisodeEntry, RecordError> {
    update_index(
        session_dir,
        || SessionIndex::new("", ""),
        |index| {
            let entry = index
                .entry_mut(episode)
                .ok_or_else(|| RecordError::NoSuchEpisode { session_dir: session_dir.to_path_buf(), episode })?;
            entry.kind = kind;
            Ok(entry.clone())
        },
    )
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn entry(index: u32) -> EpisodeEntry {
        EpisodeEntry {
            index,
            file: episode_file_name(index),
            kind: EpisodeKind::Demonstration,
            outcome: Outcome::Unlabelled,
            state: FileState::Complete,
            dagger_round: 0,
            frames: 10,
            duration_s: 0.3,
            dropped: 0,
            started_ns: 0,
            task: "t".into(),
            prompt: "p".into(),
        }
    }

    #[test]
    fn label_rewrites_the_index_and_refuses_bad_requests() {
        let dir = tempfile::tempdir().unwrap();
        let mut index = SessionIndex::new("s", "sim");
        index.episodes.push(entry(0));
        let mut gone = entry(1);
        gone.outcome = Outcome::Discarded;
        gone.state = FileState::Deleted;
        index.episodes.push(gone);
        index.save(dir.path()).unwrap();

        let e = label(dir.path(), 0, Outcome::Success).unwrap();
        assert_eq!(e.outcome, Outcome::Success);
        let back = SessionIndex::load(dir.path()).unwrap().unwrap();
        assert_eq!(back.entry(0).unwrap().outcome, Outcome::Success);

        assert!(matches!(label(dir.path(), 1, Outcome::Failure), Err(RecordError::Refused { .. })));
        assert!(matches!(label(dir.path(), 0, Outcome::Discarded), Err(RecordError::Refused { .. })));
        assert!(matches!(label(dir.path(), 7, Outcome::Failure), Err(RecordError::NoSuchEpisode { episode: 7, .. })));
        // No temporary file is left behind by the atomic rewrite.
        let tmp = std::fs::read_dir(dir.path())
            .unwrap()
            .filter(|e| e.as_ref().unwrap().path().extension() == Some("tmp".as_ref()));
        assert_eq!(tmp.count(), 0);
    }

    #[test]
    fn next_episode_skips_numbers_in_index_and_on_disk() {
        let dir = tempfile::tempdir().unwrap();
        let mut index = SessionIndex::new("s", "sim");
        assert_eq!(index.next_episode(dir.path()), 0);
        index.episodes.push(entry(2));
        assert_eq!(index.next_episode(dir.path()), 3);
        std::fs::write(dir.path().join(partial_file_name(5)), b"").unwrap();
        std::fs::write(dir.path().join("77.mcap"), b"").unwrap();
        assert_eq!(index.next_episode(dir.path()), 6);
    }

    #[test]
    fn an_index_naming_a_file_outside_its_folder_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        for bad in ["../../home/op/.ssh/id_ed25519", "/etc/passwd", "..", "a/0000.mcap", ""] {
            let mut index = SessionIndex::new("s", "sim");
            index.episodes.push(EpisodeEntry { file: bad.into(), ..entry(0) });
            index.save(dir.path()).unwrap();
            let err = SessionIndex::load(dir.path()).unwrap_err().to_string();
            assert!(err.contains("not a plain name") && err.contains("session.json"), "{bad}: {err}");
        }
    }

    #[test]
    fn malformed_index_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join(INDEX_FILE), b"{not json").unwrap();
        let err = SessionIndex::load(dir.path()).unwrap_err();
        assert!(err.to_string().contains("session.json"), "{err}");
        assert!(label(dir.path(), 0, Outcome::Success).is_err());
    }
}
