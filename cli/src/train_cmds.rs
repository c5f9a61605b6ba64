//! `offdyn train` (Algorithm 1 of the paper for one setting: classifier, inverse model,
//! conditional denoiser) and `offdyn train-diffuser` (the value-guided Diffuser baseline,
//! Janner et al. 2022, on source, on target, or source then fine-tuned on target); both
//! resumable, ending in a bundle the server loads.

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use clap::Args;
use offdyn_models::diffuser::{DiffuserMode, DiffuserOverrides, DiffuserTrainConfig, run_diffuser};
use offdyn_models::train::{RunOptions, TrainConfig, TrainOverrides, run_algorithm1_with};
use offdyn_models::{Backend, ContextSet, ModelError, Preset};
use serde::Serialize;

/// What `offdyn train --help` says about the command.
pub const TRAIN_ABOUT: &str = "Run Algorithm 1 end to end for one off-dynamics setting: fit the \
dynamics classifier on source and target transitions, fit the target inverse-dynamics model, \
compute the contexts y = [return, dynamics score, inverse context] of every training window, \
then train the conditional U-Net with context dropout on stratified 1:1 batches.\n\n\
Every stage checkpoints atomically into the run directory; running the same command again \
resumes where it stopped. The run directory ends up with config.json, provenance.json, \
metrics.jsonl, loss PNGs, summary.json and bundle/ (what offdyn-server loads).\n\n\
Either give --config FILE (a JSON TrainConfig; unknown fields are refused) or the flags below, \
which start from the preset's defaults.";

/// Flags of `offdyn train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// JSON TrainConfig file; when given, the other flags must be absent.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["env", "source", "target", "preset", "context_set", "seed", "denoiser_steps", "context_steps"])]
    config: Option<PathBuf>,
    /// Target env variant (e.g. halfcheetah-total-mass, or a variant of the --variants file);
    /// must match the datasets' metadata.
    #[arg(long, required_unless_present = "config")]
    env: Option<String>,
    /// A variants file (JSON, the schema of envs/variants.json, docs/variants.md) whose
    /// variants the env may be, on top of the built-in ones. Loaded and validated in full, and
    /// the env resolved in it, before anything is read or written.
    #[arg(long, value_name = "FILE")]
    variants: Option<PathBuf>,
    /// Source dataset (D4RL-layout HDF5).
    #[arg(long, value_name = "H5", required_unless_present = "config")]
    source: Option<PathBuf>,
    /// Target dataset (D4RL-layout HDF5).
    #[arg(long, value_name = "H5", required_unless_present = "config")]
    target: Option<PathBuf>,
    /// Run directory (created; reused to resume).
    #[arg(long, value_name = "DIR", required_unless_present = "config")]
    run_dir: Option<PathBuf>,
    /// Network and budget preset [default: cpu].
    #[arg(long, value_enum)]
    preset: Option<Preset>,
    /// Context set (ablation).
    #[arg(long, value_enum)]
    context_set: Option<ContextSet>,
    /// Seed of initialisation, batches, noise and dropout.
    #[arg(long)]
    seed: Option<u64>,
    /// Override the denoiser's number of updates.
    #[arg(long)]
    denoiser_steps: Option<usize>,
    /// Override the classifier's and inverse model's number of updates: exactly N each (the
    /// cpu preset's classifier otherwise fits on past its 3,000 until its AUC reaches 0.99).
    #[arg(long)]
    context_steps: Option<usize>,
    /// burn backend to train on: flex (the default, pure-Rust CPU; the fastest measured here,
    /// docs/performance.md "Backends"), tch / tch-cuda:N (LibTorch; a build with
    /// `--features tch`) or wgpu / wgpu:N / wgpu-cpu (CubeCL on Vulkan, the GPU backend;
    /// `--features wgpu`). Recorded in
    /// provenance.json; not part of the config, so a run may resume on another backend.
    #[arg(long, env = "OFFDYN_BACKEND", default_value = "flex")]
    backend: Backend,
    /// Write the resolved config to stdout and exit without training.
    #[arg(long)]
    print_config: bool,
}

/// Run `offdyn train`.
pub fn run_train(a: TrainArgs) -> anyhow::Result<()> {
    let cfg = match &a.config {
        Some(path) => {
            let mut cfg = TrainConfig::from_json_file(path)?;
            if let Some(dir) = &a.run_dir {
                cfg.run_dir = dir.clone();
            }
            cfg
        }
        None => {
            let (Some(env), Some(source), Some(target), Some(run_dir)) =
                (&a.env, &a.source, &a.target, &a.run_dir)
            else {
                anyhow::bail!(
                    "--env, --source, --target and --run-dir are required without --config"
                );
            };
            let preset = a.preset.unwrap_or(Preset::Cpu);
            TrainConfig::new(env, source.clone(), target.clone(), run_dir.clone(), preset)
                .with_overrides(&TrainOverrides {
                    context_set: a.context_set,
                    seed: a.seed,
                    denoiser_steps: a.denoiser_steps,
                    context_steps: a.context_steps,
                })?
        }
    };
    if let Some(file) = &a.variants {
        offdyn_lab::variants::trainable_in(&cfg.env, file).context("--env")?;
    }
    train(
        &cfg,
        &cfg.run_dir,
        a.print_config,
        a.backend,
        None,
        run_algorithm1_with,
    )
}

/// What `offdyn train-diffuser --help` says about the command.
pub const TRAIN_DIFFUSER_ABOUT: &str = "Train the value-guided Diffuser baseline (Janner et al. 2022): an \
unconditional temporal U-Net over trajectory windows and a value model (the U-Net's down half \
and a linear head) that predicts a window's discounted return-to-go from noisy windows; at \
planning the value gradient guides every reverse step and the best of the candidate plans by \
predicted value is kept.\n\n\
--mode source trains on the source dataset, --mode target on the target dataset, --mode \
finetune pre-trains on source and then fine-tunes both networks on target for \
--finetune-steps updates (the paper: 10,000).\n\n\
Every stage checkpoints atomically into the run directory; running the same command again \
resumes where it stopped. The run directory ends up with config.json, provenance.json, \
metrics.jsonl, loss PNGs, summary.json and bundle/ (what offdyn-server --model NAME=DIR serves, \
answering with kind VALUE_GUIDED_DIFFUSER; contexts in requests are ignored, the guidance \
weight is the value-gradient scale).\n\n\
Either give --config FILE (a JSON DiffuserTrainConfig; unknown fields are refused) or the flags \
below, which start from the preset's defaults (tiny: tests; cpu: minutes on this machine; \
paper: Diffuser's hyperparameters).";

/// Flags of `offdyn train-diffuser`.
#[derive(Debug, Args)]
pub struct TrainDiffuserArgs {
    /// JSON DiffuserTrainConfig file; when given, the other flags must be absent.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["env", "mode", "source", "target", "preset", "seed", "steps", "value_steps", "finetune_steps", "candidates"])]
    config: Option<PathBuf>,
    /// Target env variant (e.g. halfcheetah-total-mass); must match the datasets' metadata.
    #[arg(long, required_unless_present = "config")]
    env: Option<String>,
    /// What to train on.
    #[arg(long, value_enum, required_unless_present = "config")]
    mode: Option<DiffuserMode>,
    /// Source dataset (D4RL-layout HDF5); needed by source and finetune.
    #[arg(long, value_name = "H5")]
    source: Option<PathBuf>,
    /// Target dataset (D4RL-layout HDF5); needed by target and finetune.
    #[arg(long, value_name = "H5")]
    target: Option<PathBuf>,
    /// Run directory (created; reused to resume).
    #[arg(long, value_name = "DIR", required_unless_present = "config")]
    run_dir: Option<PathBuf>,
    /// Network and budget preset [default: cpu].
    #[arg(long, value_enum)]
    preset: Option<Preset>,
    /// Seed of initialisation, batches and noise.
    #[arg(long)]
    seed: Option<u64>,
    /// Override the denoiser's (pre-)training updates.
    #[arg(long)]
    steps: Option<usize>,
    /// Override the value model's (pre-)training updates.
    #[arg(long)]
    value_steps: Option<usize>,
    /// Override the fine-tuning updates of both networks (finetune mode).
    #[arg(long)]
    finetune_steps: Option<usize>,
    /// Override the default number of candidate plans per request written into the bundle.
    #[arg(long)]
    candidates: Option<usize>,
    /// Stop after this many updates in this process (a checkpoint is written; rerun resumes).
    #[arg(long)]
    step_budget: Option<usize>,
    /// burn backend to train on: flex (the default, pure-Rust CPU), tch / tch-cuda:N
    /// (LibTorch; a build with `--features tch`) or wgpu / wgpu:N / wgpu-cpu (`--features wgpu`).
    #[arg(long, env = "OFFDYN_BACKEND", default_value = "flex")]
    backend: Backend,
    /// Write the resolved config to stdout and exit without training.
    #[arg(long)]
    print_config: bool,
}

/// Run `offdyn train-diffuser`.
pub fn run_diffuser_train(a: TrainDiffuserArgs) -> anyhow::Result<()> {
    let cfg = match &a.config {
        Some(path) => {
            let mut cfg = DiffuserTrainConfig::from_json_file(path)?;
            if let Some(dir) = &a.run_dir {
                cfg.run_dir = dir.clone();
            }
            cfg
        }
        None => {
            let (Some(env), Some(mode), Some(run_dir)) = (&a.env, a.mode, &a.run_dir) else {
                anyhow::bail!("--env, --mode and --run-dir are required without --config");
            };
            let (source, target) = (a.source.clone(), a.target.clone());
            let preset = a.preset.unwrap_or(Preset::Cpu);
            DiffuserTrainConfig::new(env, mode, source, target, run_dir.clone(), preset)
                .with_overrides(&DiffuserOverrides {
                    seed: a.seed,
                    steps: a.steps,
                    value_steps: a.value_steps,
                    finetune_steps: a.finetune_steps,
                    candidates: a.candidates,
                })?
        }
    };
    let budget = a.step_budget;
    train(
        &cfg,
        &cfg.run_dir,
        a.print_config,
        a.backend,
        budget,
        run_diffuser,
    )
}

/// Print the resolved config (`--print-config`), or train it on `backend` holding the run
/// directory's lock and print where the bundle and the summary are.
fn train<C: Serialize>(
    cfg: &C,
    run_dir: &Path,
    print_config: bool,
    backend: Backend,
    step_budget: Option<usize>,
    run: fn(&C, RunOptions) -> Result<PathBuf, ModelError>,
) -> anyhow::Result<()> {
    if print_config {
        println!("{}", serde_json::to_string_pretty(cfg)?);
        return Ok(());
    }
    // A backend this build lacks is refused before anything is read or written.
    backend.device().context("--backend")?;
    let _lock = offdyn_lab::lock::lock_run_dir(run_dir)?;
    let opts = RunOptions {
        quiet: false,
        step_budget,
        backend,
    };
    let bundle = run(cfg, opts).with_context(|| format!("training run {}", run_dir.display()))?;
    println!("bundle:  {}", bundle.display());
    println!("summary: {}", run_dir.join("summary.json").display());
    Ok(())
}
