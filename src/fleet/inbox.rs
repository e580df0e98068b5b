//! The learner host's inbox: every accepted episode message, one file each, exactly as it arrived
//! (signature included), named `<arrival:010>.<station>.<seq>.dxfe`. A file is written whole to a
//! temporary name, synced and renamed, so it is there or not, never torn. The inbox is at once the
//! learner's persisted replay data and its ledger of what it has taken: a message whose station
//! and sequence number are already here is acknowledged again and never applied twice, across
//! restarts too.

use crate::record::fsutil::write_atomic;
use std::collections::HashSet;
use std::path::{Path, PathBuf};

const EXTENSION: &str = "dxfe";

/// One stored message.
pub struct Stored {
    pub station: String,
    pub seq: u64,
    pub bytes: Vec<u8>,
    pub path: PathBuf,
}

/// The folder and what it holds.
pub struct Inbox {
    dir: PathBuf,
    seen: HashSet<(String, u64)>,
    next_arrival: u64,
}

/// Why the inbox cannot be read or written.
#[derive(Debug, thiserror::Error)]
pub enum InboxError {
    #[error("inbox {path}: {why}")]
    Io { path: PathBuf, why: String },
}

fn parse_name(name: &str) -> Option<(u64, String, u64)> {
    let stem = name.strip_suffix(&format!(".{EXTENSION}"))?;
    let mut parts = stem.splitn(3, '.');
    let arrival = parts.next()?.parse().ok()?;
    let station = parts.next()?.to_string();
    let seq = parts.next()?.parse().ok()?;
    Some((arrival, station, seq))
}

impl Inbox {
    /// Open (or create) `dir`, returning what it holds in arrival order.
    pub fn open(dir: &Path) -> Result<(Inbox, Vec<Stored>), InboxError> {
        let io = |why: String| InboxError::Io { path: dir.into(), why };
        std::fs::create_dir_all(dir).map_err(|e| io(format!("creating it: {e}")))?;
        let mut found = Vec::new();
        for entry in std::fs::read_dir(dir).map_err(|e| io(format!("listing it: {e}")))? {
            let path = entry.map_err(|e| io(e.to_string()))?.path();
            let Some((arrival, station, seq)) = path.file_name().and_then(|n| n.to_str()).and_then(parse_name) else {
                continue;
            };
            found.push((arrival, station, seq, path));
        }
        found.sort_by_key(|(arrival, ..)| *arrival);
        let next_arrival = found.last().map_or(0, |(a, ..)| a + 1);
        let mut stored = Vec::with_capacity(found.len());
        let mut seen = HashSet::new();
        for (_, station, seq, path) in found {
            let bytes = std::fs::read(&path).map_err(|e| io(format!("reading {}: {e}", path.display())))?;
            seen.insert((station.clone(), seq));
            stored.push(Stored { station, seq, bytes, path });
        }
        Ok((Inbox { dir: dir.into(), seen, next_arrival }, stored))
    }

    /// Whether `station`'s message `seq` is already here.
    pub fn contains(&self, station: &str, seq: u64) -> bool {
        self.seen.contains(&(station.to_string(), seq))
    }

    pub fn len(&self) -> usize {
        self.seen.len()
    }

    pub fn is_empty(&self) -> bool {
        self.seen.is_empty()
    }

    /// Store a message durably (synced) before it is acknowledged. `station` must be a valid id.
    pub fn store(&mut self, station: &str, seq: u64, bytes: &[u8]) -> Result<PathBuf, InboxError> {
        let path = self.dir.join(format!("{:010}.{station}.{seq}.{EXTENSION}", self.next_arrival));
        write_atomic(&path, bytes).map_err(|e| InboxError::Io { path: path.clone(), why: e.to_string() })?;
        self.next_arrival += 1;
        self.seen.insert((station.to_string(), seq));
        Ok(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stored_messages_come_back_in_arrival_order_and_are_known_after_a_restart() {
        let dir = tempfile::tempdir().unwrap();
        let (mut inbox, stored) = Inbox::open(dir.path()).unwrap();
        assert!(stored.is_empty());
        inbox.store("station-2", 900, b"b").unwrap();
        inbox.store("station-1", 5, b"a").unwrap();
        std::fs::write(dir.path().join("notes.txt"), "not a message").unwrap();
        let (inbox, stored) = Inbox::open(dir.path()).unwrap();
        let order: Vec<_> = stored.iter().map(|s| (s.station.as_str(), s.seq, s.bytes.clone())).collect();
        assert_eq!(order, vec![("station-2", 900, b"b".to_vec()), ("station-1", 5, b"a".to_vec())]);
        assert!(inbox.contains("station-1", 5) && !inbox.contains("station-1", 6));
        assert_eq!(inbox.len(), 2);
    }
}
