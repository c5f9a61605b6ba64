//! `offdyn train-diffuser`: the value-guided Diffuser baseline (Janner et al. 2022) on source,
//! on target, or source then fine-tuned on target; resumable, ending in a bundle the server
//! loads (`manifest.json` with `"kind": "value_guided_diffuser"`).

use std::path::PathBuf;

use anyhow::Context as _;
use clap::{Args, ValueEnum};
use offdyn_models::Backend;
use offdyn_models::Preset;
use offdyn_models::diffuser::{DiffuserMode, DiffuserTrainConfig, run_diffuser};
use offdyn_models::train::RunOptions;

use crate::train_cmds::PresetArg;

/// What the Diffuser trains on.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum ModeArg {
    /// Source data only (Table 1's Diffuser-Source).
    Source,
    /// Target data only (Diffuser-Target).
    Target,
    /// Source pre-training, then target fine-tuning (Diffuser-FT).
    Finetune,
}

impl From<ModeArg> for DiffuserMode {
    fn from(m: ModeArg) -> Self {
        match m {
            ModeArg::Source => DiffuserMode::Source,
            ModeArg::Target => DiffuserMode::Target,
            ModeArg::Finetune => DiffuserMode::Finetune,
        }
    }
}

/// Flags of `offdyn train-diffuser`.
#[derive(Debug, Args)]
#[command(
    long_about = "Train the value-guided Diffuser baseline (Janner et al. 2022): an \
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
paper: Diffuser's hyperparameters)."
)]
pub struct TrainDiffuserArgs {
    /// JSON DiffuserTrainConfig file; when given, the other flags must be absent.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["env", "mode", "source", "target", "preset", "seed", "steps", "value_steps", "finetune_steps", "candidates"])]
    config: Option<PathBuf>,
    /// Target env variant (e.g. halfcheetah-total-mass); must match the datasets' metadata.
    #[arg(long, required_unless_present = "config")]
    env: Option<String>,
    /// What to train on.
    #[arg(long, value_enum, required_unless_present = "config")]
    mode: Option<ModeArg>,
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
    preset: Option<PresetArg>,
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

fn resolve(a: &TrainDiffuserArgs) -> anyhow::Result<DiffuserTrainConfig> {
    if let Some(path) = &a.config {
        let mut cfg = DiffuserTrainConfig::from_json_file(path)?;
        if let Some(dir) = &a.run_dir {
            cfg.run_dir = dir.clone();
        }
        return Ok(cfg);
    }
    let (Some(env), Some(mode), Some(run_dir)) = (&a.env, a.mode, &a.run_dir) else {
        anyhow::bail!("--env, --mode and --run-dir are required without --config");
    };
    let preset: Preset = a.preset.unwrap_or(PresetArg::Cpu).into();
    let mut cfg = DiffuserTrainConfig::new(
        env,
        mode.into(),
        a.source.clone(),
        a.target.clone(),
        run_dir.clone(),
        preset,
    );
    if let Some(s) = a.seed {
        cfg.seed = s;
    }
    if let Some(n) = a.steps {
        cfg.denoiser.steps = n;
    }
    if let Some(n) = a.value_steps {
        cfg.value.steps = n;
    }
    if let Some(n) = a.finetune_steps {
        cfg.denoiser.finetune_steps = n;
        cfg.value.finetune_steps = n;
    }
    if let Some(n) = a.candidates {
        cfg.guide.candidates = n;
    }
    cfg.validate()?;
    Ok(cfg)
}

/// Run `offdyn train-diffuser`.
pub fn run(a: TrainDiffuserArgs) -> anyhow::Result<()> {
    let cfg = resolve(&a)?;
    if a.print_config {
        println!("{}", serde_json::to_string_pretty(&cfg)?);
        return Ok(());
    }
    // A backend this build lacks is refused before anything is read or written.
    a.backend.device().context("--backend")?;
    let opts = RunOptions {
        quiet: false,
        step_budget: a.step_budget,
        backend: a.backend,
    };
    let _lock = offdyn_lab::lock::lock_run_dir(&cfg.run_dir)?;
    let bundle = run_diffuser(&cfg, opts)
        .with_context(|| format!("training run {}", cfg.run_dir.display()))?;
    println!("bundle:  {}", bundle.display());
    println!("summary: {}", cfg.run_dir.join("summary.json").display());
    Ok(())
}
