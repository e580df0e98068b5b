//! Durable file operations: fsync of a directory after a rename, atomic replacement of a small
//! file, and the check that a name is safe to use as a path component.

use super::RecordError;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::Path;

/// Make a rename or a create inside `dir` durable: the directory entry itself must reach the disk.
pub(crate) fn sync_dir(dir: &Path) -> Result<(), RecordError> {
    let handle = File::open(dir).map_err(|e| RecordError::io(dir, "open directory to sync", e))?;
    handle.sync_all().map_err(|e| RecordError::io(dir, "sync directory", e))
}

/// Replace `path` with `bytes` so that a reader (or a crash) sees either the old or the new
/// content, never a mix: write a temporary file beside it, fsync, rename over, fsync the directory.
/// The temporary name is unique to this process and call, so two writers never share one.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), RecordError> {
    static WRITES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let dir = path.parent().unwrap_or_else(|| Path::new("."));
    let mut tmp_name = path.file_name().unwrap_or_default().to_os_string();
    let n = WRITES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    tmp_name.push(format!(".{}-{n}.tmp", std::process::id()));
    let tmp = dir.join(tmp_name);
    {
        let mut f = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
            .map_err(|e| RecordError::io(&tmp, "create", e))?;
        f.write_all(bytes).map_err(|e| RecordError::io(&tmp, "write", e))?;
        f.sync_all().map_err(|e| RecordError::io(&tmp, "sync", e))?;
    }
    std::fs::rename(&tmp, path).map_err(|e| RecordError::io(&tmp, format!("rename to {}", path.display()), e))?;
    sync_dir(dir)
}

/// Session names become directory names: keep them to one plain path component.
pub(crate) fn validate_name(what: &'static str, name: &str) -> Result<(), RecordError> {
    let reason = if name.is_empty() {
        Some("it is empty")
    } else if name == "." || name == ".." {
        Some("it is a relative directory reference")
    } else if !name.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.')) {
        Some("use only ASCII letters, digits, '-', '_' and '.'")
    } else {
        None
    };
    match reason {
        Some(reason) => Err(RecordError::InvalidName { what, name: name.to_string(), reason }),
        None => Ok(()),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn atomic_write_replaces_and_leaves_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("session.json");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from("session.json")], "no temporary file left");
    }

    #[test]
    fn names_are_single_components() {
        assert!(validate_name("session", "2026-12-13_pour.v2").is_ok());
        for bad in ["", "..", "a/b", "a b", "../x"] {
            assert!(validate_name("session", bad).is_err(), "{bad:?}");
        }
    }
}
