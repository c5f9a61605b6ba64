//! burn networks and the method: temporal U-Net, diffusion, context models (Eq. 4, Eq. 5),
//! Algorithm 1 training, and the model bundle.
//!
//! Map: [`unet`] (the denoiser), [`diffusion`] (cosine schedule, Eq. 10 loss, inpainting,
//! classifier-free guided sampler), [`context`] (classifier, inverse model, Eq. 4, Eq. 5,
//! context sets), [`preset`] (model sizes), [`bundle`] (the on-disk model format the server
//! loads), [`sampler`] (the [`Planner`] implementation), [`kernels`] (faster formulations of
//! the U-Net's layers on flex), [`diffuser`] and [`value`] (the value-guided Diffuser baseline).
//! Backend: chosen at run time by `Device` ([`backend`]); burn flex, the pure-Rust CPU
//! backend, by default.
#![deny(missing_docs)]

pub mod autodiff_ops;
pub mod backend;
pub mod bundle;
pub mod context;
pub mod diffuser;
pub mod diffusion;
mod hostmm;
pub mod kernels;
pub mod nn;
pub mod parallel;
pub mod params;
pub mod planner;
pub mod preset;
pub mod sampler;
pub mod train;
pub mod unet;
pub mod value;
mod winograd;

pub use backend::{Backend, WgpuAdapter};
pub use bundle::{Manifest, load_planner, load_planner_on, write_untrained_bundle};
pub use context::ContextSet;
pub use diffusion::{Sampler, SamplerKind};
pub use kernels::Kernels;
pub use planner::{
    ModelInfo, Plan, PlanOptions, PlanRequest, Planner, PlannerKind, STATE_LIMIT_STD, StateBounds,
    TARGET_CONTEXT, WarmStart,
};
pub use preset::Preset;
pub use sampler::DiffusionPlanner;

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
    /// Training stopped at its step budget ([`train::RunDir::step_budget`]) after writing a
    /// checkpoint; rerunning the same config resumes.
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
