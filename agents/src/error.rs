//! The error type of this crate.

use std::path::{Path, PathBuf};

pub use offdyn_planner::policy::PolicyError;

/// Everything that can go wrong in training, checkpointing, acting and collecting.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// The errors every learner shares with the served policies ([`PolicyError`]): I/O on a
    /// named file, a malformed checkpoint, policy or provenance file, invalid JSON, and a
    /// configuration value out of range.
    #[error(transparent)]
    Policy(#[from] PolicyError),
    /// An I/O error with no file attached (in-memory buffers).
    #[error(transparent)]
    Buffer(#[from] std::io::Error),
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
        PolicyError::io(path, source).into()
    }
    /// A malformed checkpoint at `path`.
    pub fn checkpoint(path: &Path, why: impl Into<String>) -> Self {
        PolicyError::checkpoint(path, why).into()
    }
}

/// This crate's result type.
pub type Result<T, E = AgentError> = std::result::Result<T, E>;
