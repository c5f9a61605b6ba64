//! Training of the method and of the value-guided Diffuser baseline: Algorithm 1 ([`train`]:
//! the context models, the conditional denoiser, checkpoints, provenance, learning curves), the
//! Diffuser trainer ([`diffuser`]), the data-parallel training step ([`parallel`]) and the EMA
//! ([`params`]). Each writes a bundle that `offdyn-planner` loads.
//!
//! The networks, samplers, kernels, bundle format and the [`Planner`] trait live in
//! `offdyn-planner` and are re-exported here under their old paths ([`unet`], [`diffusion`],
//! [`context`], [`preset`], [`bundle`], [`planner`], [`sampler`], [`kernels`], [`nn`],
//! [`value`], [`backend`]), so training code and its callers read them as
//! before. Backend: chosen at run time by `Device` ([`backend`]); burn flex by default.
#![deny(missing_docs)]

pub mod diffuser;
pub mod parallel;
pub mod params;
pub mod train;

pub use offdyn_planner::api as planner;
pub use offdyn_planner::io;
pub use offdyn_planner::{
    backend, bundle, context, diffusion, kernels, nn, preset, sampler, unet, value,
};

pub use offdyn_planner::{
    Backend, CandidateRule, ContextSet, DiffusionPlanner, Kernels, Manifest, ModelError, ModelInfo,
    Plan, PlanJob, PlanOptions, PlanRequest, Planner, PlannerKind, Preset, STATE_LIMIT_STD,
    Sampler, SamplerKind, StateBounds, TARGET_CONTEXT, WarmStart, WgpuAdapter, load_planner,
    load_planner_on, write_untrained_bundle,
};
