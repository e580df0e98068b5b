//! The one error type of the recording module. Every variant names the file (or directory) it is
//! about and says what was wrong, so a message reaches the operator or the engineer unchanged.

use std::path::PathBuf;

/// A recording, reading, recovery or index problem.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// An operating-system call on a file or directory failed.
    #[error("{path}: cannot {action}: {source}")]
    Io {
        path: PathBuf,
        /// What we were doing, e.g. "create", "write", "rename to 0003.mcap", "sync".
        action: String,
        #[source]
        source: std::io::Error,
    },
    /// The file has no bytes at all.
    #[error("{path}: file is empty (0 bytes), not an MCAP recording")]
    Empty { path: PathBuf },
    /// The file does not start with the MCAP magic bytes.
    #[error("{path}: not an MCAP file (bad magic bytes at the start)")]
    NotMcap { path: PathBuf },
    /// The file ends in the middle of a record or before its footer.
    #[error("{path}: truncated at byte {offset}: {what}")]
    Truncated { path: PathBuf, offset: u64, what: String },
    /// A record is malformed or fails its CRC.
    #[error("{path}: corrupt at byte {offset}: {what}")]
    Corrupt { path: PathBuf, offset: u64, what: String },
    /// A message does not decode as its topic's schema.
    #[error("{path}: message {sequence} on {topic} does not match its schema: {what}")]
    BadMessage { path: PathBuf, topic: String, sequence: u32, what: String },
    /// The messages decode but do not fit together (e.g. a frame without its command).
    #[error("{path}: inconsistent recording: {what}")]
    Inconsistent { path: PathBuf, what: String },
    /// Episode metadata is missing or malformed.
    #[error("{path}: episode metadata: {what}")]
    Metadata { path: PathBuf, what: String },
    /// The session index is malformed.
    #[error("{path}: session index: {what}")]
    Index { path: PathBuf, what: String },
    /// The session index has no entry for this episode.
    #[error("{session_dir}: session index has no episode {episode}")]
    NoSuchEpisode { session_dir: PathBuf, episode: u32 },
    /// A label or operation that does not apply to this episode.
    #[error("{session_dir}: episode {episode}: {what}")]
    Refused { session_dir: PathBuf, episode: u32, what: String },
    /// A name that cannot be used as a file or directory name.
    #[error("invalid {what} name {name:?}: {reason}")]
    InvalidName { what: &'static str, name: String, reason: &'static str },
    /// A destination that must not be overwritten already exists.
    #[error("{path}: already exists, refusing to overwrite it")]
    AlreadyExists { path: PathBuf },
    /// The MCAP library refused a write.
    #[error("{path}: MCAP write failed: {source}")]
    Mcap {
        path: PathBuf,
        #[source]
        source: mcap::McapError,
    },
    /// `begin_episode` while an episode is open.
    #[error("session {session}: episode {episode} is still open; end it first")]
    EpisodeOpen { session: String, episode: u32 },
    /// `end_episode` with no open episode.
    #[error("session {session}: no episode is open")]
    NoEpisodeOpen { session: String },
    /// The recorder thread is gone (it panicked or was shut down).
    #[error("session {session}: the recorder thread has stopped")]
    RecorderStopped { session: String },
}

impl RecordError {
    /// Shorthand for [`RecordError::Io`].
    pub fn io(path: impl Into<PathBuf>, action: impl Into<String>, source: std::io::Error) -> Self {
        RecordError::Io { path: path.into(), action: action.into(), source }
    }

    /// Shorthand for [`RecordError::Mcap`].
    pub fn mcap(path: impl Into<PathBuf>, source: mcap::McapError) -> Self {
        RecordError::Mcap { path: path.into(), source }
    }
}
