//! burn networks and the method: temporal U-Net, diffusion, context models (Eq. 4, Eq. 5),
//! Algorithm 1 training, and the model bundle.
#![deny(missing_docs)]

pub mod planner;

pub use planner::{ModelInfo, Plan, PlanRequest, Planner, PlannerKind, TARGET_CONTEXT};

/// Errors of the models crate.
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
    /// I/O failure.
    #[error(transparent)]
    Io(#[from] std::io::Error),
}
