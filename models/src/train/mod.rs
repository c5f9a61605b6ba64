//! Algorithm 1: fit the dynamics classifier (Eq. 6) and the target inverse model (Eq. 7),
//! compute the contexts of every training window once, then train the conditional denoiser
//! (Eq. 10) on stratified 1:1 source/target batches with context dropout, Adam, gradient
//! clipping and an EMA of the weights.
//!
//! A run directory holds:
//! - `config.json`: the resolved [`TrainConfig`] (a resumed run must present the same one);
//! - `provenance.json`: dataset paths, SHA-256 hashes and sizes, git revision, command;
//! - `metrics.jsonl`: one JSON object per logged step (`stage`, `step`, `loss`, `elapsed_s`) and
//!   per evaluation (`stage: "eval"`);
//! - `loss_<stage>.png`: loss curves;
//! - `checkpoints/<stage>/`: `model.bpk`, `optim.bpk` (Adam state, burnpack), `ema.bpk`
//!   (denoiser only) and `state.json` (`step`, `done`), each checkpoint written to a temporary
//!   directory and renamed into place;
//! - `bundle/`: the final model bundle ([`crate::bundle`]), EMA weights;
//! - `summary.json`: the stages' final numbers.
//!
//! Resuming: a stage whose checkpoint says `done` is loaded, not retrained; an unfinished stage
//! continues from its last checkpoint with its optimizer state. The batch sampler is re-seeded
//! from `(seed, step)` at a resume, so a resumed run is deterministic but draws different
//! batches than an uninterrupted one. Diffuser's gradient accumulation (2) is not used; a step
//! here is one optimizer update.
//!
//! Files: `config`, `dataset`, `run_dir`, `checkpoint`, `context`, `denoiser`, `provenance`,
//! `eval`, `plot`, `algorithm1`.

mod algorithm1;
mod alloc;
mod checkpoint;
mod config;
mod context;
mod dataset;
mod denoiser;
mod eval;
mod plot;
mod provenance;
mod run_dir;

pub use algorithm1::{
    record_target_dynamics_score, run_algorithm1, run_algorithm1_on, run_algorithm1_with,
};
pub use alloc::keep_freed_memory;
pub(crate) use checkpoint::{LossWindow, resume_progress, save_progress, with_params};
pub use checkpoint::{StageState, adam, load_into, read_state, record_to_bytes, save_checkpoint};
pub(crate) use config::read_json_config;
pub use config::{
    AucStop, CPU_CLASSIFIER_UNTIL_AUC, CPU_CONTEXT_STEPS, CPU_DENOISER_STEPS,
    CPU_DENOISER_STEPS_CHEETAH, CPU_EMA_DECAY, CPU_EMA_EVERY, CPU_EMA_START, CPU_HORIZON_WALKER,
    CPU_UNET_DIM_WIDE, ContextDropout, DenoiserStageConfig, DynamicsReference, LrSchedule,
    MlpStageConfig, ReturnFloor, TrainConfig, TrainOverrides, cpu_denoiser_steps, cpu_horizon,
    cpu_unet_dim,
};
pub use context::{
    DYNAMICS_RANK_KNOTS, TrainedContextModels, TransitionOutputs, WindowContexts, classifier_auc,
    compute_contexts, context_ranges, hash_str, train_context_models, transition_outputs,
    window_row,
};
pub use dataset::{Prepared, check_dataset, fit_normalizers, read_dataset};
pub(crate) use dataset::{dataset_entry, fit_normalizers_over};
pub use denoiser::{DenoiserData, DenoiserResult, train_denoiser};
pub use eval::{auc, context_model_report, generation_check};
pub use plot::plot_stage;
pub use provenance::{git_revision, process_cpu_seconds};
pub(crate) use run_dir::open_run;
pub use run_dir::{RunDir, RunOptions, write_file_atomic};
