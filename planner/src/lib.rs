//! Inference for the planning service: everything a served model needs and nothing that trains
//! one.
//!
//! Map: [`unet`] (the denoiser) and its layers ([`nn`]; [`kernels`]: the host loops, faster
//! formulations on flex and their recorded autodiff forms, shared with training),
//! [`diffusion`] (cosine schedule, inpainting, classifier-free guided DDPM and DDIM, warm
//! starts), [`context`] (the context models and Eq. 4, Eq. 5), [`preset`] (model sizes),
//! [`bundle`] (the on-disk model format and its loader), [`api`] (the [`Planner`] trait and its
//! request, plan and model-info types), [`sampler`] (the [`DiffusionPlanner`]), [`diffuser`]
//! and [`value`] (the value-guided Diffuser's planner), [`policy`] (offline CQL, BCQ and BC
//! policies as served), [`serve`] ([`load_servable`]: any servable model directory),
//! [`normalize`] (per-dimension normalizers), [`io`] (atomic writes, the git revision). Backend: chosen at run time by `Device`
//! ([`backend`]); burn flex, the pure-Rust CPU backend, by default.
//!
//! Training (Algorithm 1, the Diffuser trainer, the offline learners) lives in `offdyn-models`
//! and `offdyn-agents`, which build on this crate and write what it loads.
#![deny(missing_docs)]

pub mod api;
pub mod backend;
pub mod bundle;
pub mod context;
pub mod diffuser;
pub mod diffusion;
mod error;
pub mod io;
pub mod kernels;
pub mod nn;
pub mod normalize;
pub mod policy;
pub mod preset;
pub mod sampler;
pub mod serve;
pub mod unet;
pub mod value;

pub use api::{
    CandidateRule, ModelInfo, Plan, PlanJob, PlanOptions, PlanRequest, Planner, PlannerKind,
    STATE_LIMIT_STD, StateBounds, TARGET_CONTEXT, WarmStart,
};
pub use backend::{Backend, WgpuAdapter};
pub use bundle::{Manifest, write_untrained_bundle};
pub use context::ContextSet;
pub use diffusion::{Sampler, SamplerKind};
pub use error::ModelError;
pub use kernels::Kernels;
pub use normalize::{Normalizer, NormalizerKind};
pub use preset::Preset;
pub use sampler::{DiffusionPlanner, load_planner, load_planner_on};
pub use serve::load_servable;
