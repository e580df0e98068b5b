//! Errors of the codec: every one names the file (when there is one) and the reason.

use std::path::PathBuf;

/// Why a codec could not be trained, saved, loaded or run.
#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    #[error("cannot read {file}: {source}")]
    Read {
        file: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write {file}: {source}")]
    Write {
        file: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: {reason}")]
    BadFile { file: PathBuf, reason: String },
    #[error("{file}: tensor `{name}`: {reason}")]
    BadTensor { file: PathBuf, name: String, reason: String },
    #[error("{file}: the model card does not match the weights: {reason}")]
    Mismatch { file: PathBuf, reason: String },
    #[error("invalid data: {0}")]
    Data(String),
    #[error("invalid input: {0}")]
    Input(String),
    #[error("tensor backend: {0}")]
    Backend(String),
}

impl CodecError {
    pub(crate) fn bad_file(file: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        CodecError::BadFile { file: file.into(), reason: reason.into() }
    }

    pub(crate) fn bad_tensor(file: impl Into<PathBuf>, name: &str, reason: impl Into<String>) -> Self {
        CodecError::BadTensor { file: file.into(), name: name.to_string(), reason: reason.into() }
    }
}
