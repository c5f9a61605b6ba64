//! The error of loading a served policy and of acting with it.

use std::path::{Path, PathBuf};

/// What can go wrong reading a policy directory, checking its configuration or acting.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// A file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A policy or weight file is malformed or does not fit.
    #[error("checkpoint {path}: {why}")]
    Checkpoint {
        /// The file or directory.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// A JSON file could not be parsed.
    #[error("{path}: invalid JSON: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The parse error.
        #[source]
        source: serde_json::Error,
    },
    /// A configuration value or an acting input is out of range.
    #[error("invalid config: {field} = {value}: {why}")]
    Config {
        /// The field name.
        field: &'static str,
        /// Its value, as given.
        value: String,
        /// The accepted range.
        why: &'static str,
    },
}

impl PolicyError {
    /// An I/O error on `path`.
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }
    /// A malformed policy or weight file at `path`.
    pub fn checkpoint(path: &Path, why: impl Into<String>) -> Self {
        Self::Checkpoint {
            path: path.to_path_buf(),
            why: why.into(),
        }
    }
}

/// Result of the policy module.
pub type Result<T, E = PolicyError> = std::result::Result<T, E>;
