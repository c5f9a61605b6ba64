//! The error type of this crate.

use std::path::{Path, PathBuf};

/// Everything that can go wrong in training, checkpointing, acting and collecting.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// An I/O error with no file attached (in-memory buffers).
    #[error(transparent)]
    Buffer(#[from] std::io::Error),
    /// A checkpoint, policy or provenance file is malformed or does not fit.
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
    /// A configuration value is out of range.
    #[error("invalid config: {field} = {value}: {why}")]
    Config {
        /// The field name.
        field: &'static str,
        /// Its value, as given.
        value: String,
        /// The accepted range.
        why: &'static str,
    },
    /// The environment failed.
    #[error("environment: {0}")]
    Env(String),
    /// The dataset layer failed.
    #[error("dataset: {0}")]
    Data(String),
    /// A plot could not be drawn.
    #[error("plot {path}: {why}")]
    Plot {
        /// The PNG being drawn.
        path: PathBuf,
        /// What failed.
        why: String,
    },
}

impl AgentError {
    /// An I/O error on `path`.
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }
    /// A malformed checkpoint at `path`.
    pub fn checkpoint(path: &Path, why: impl Into<String>) -> Self {
        Self::Checkpoint {
            path: path.to_path_buf(),
            why: why.into(),
        }
    }
}

impl From<offdyn_planner::policy::PolicyError> for AgentError {
    fn from(e: offdyn_planner::policy::PolicyError) -> Self {
        use offdyn_planner::policy::PolicyError as P;
        match e {
            P::Io { path, source } => Self::Io { path, source },
            P::Checkpoint { path, why } => Self::Checkpoint { path, why },
            P::Json { path, source } => Self::Json { path, source },
            P::Config { field, value, why } => Self::Config { field, value, why },
        }
    }
}

/// This crate's result type.
pub type Result<T, E = AgentError> = std::result::Result<T, E>;
