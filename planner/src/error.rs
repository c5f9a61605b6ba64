//! The crate's error type.

/// Errors of loading and running a model (and, through `offdyn-models`, of training one).
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A bundle or checkpoint could not be read or did not match its manifest.
    #[error("bundle {path}: {message}")]
    Bundle {
        /// The file or directory involved.
        path: String,
        /// What was wrong.
        message: String,
    },
    /// A configuration value was invalid.
    #[error("invalid config: {0}")]
    Config(String),
    /// A request could not be served (shape or value out of range).
    #[error("invalid request: {0}")]
    Request(String),
    /// Training stopped at its step budget (`offdyn_models::train::RunDir::step_budget`) after
    /// writing a checkpoint; rerunning the same config resumes.
    #[error("training paused in stage {stage} at step {step}; rerun the same config to resume")]
    Paused {
        /// The stage that was running.
        stage: String,
        /// Its last checkpointed step.
        step: usize,
    },
    /// I/O failure.
    #[error(transparent)]
    Io(#[from] std::io::Error),
}
