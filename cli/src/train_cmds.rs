//! `offdyn train`: Algorithm 1 of the paper for one setting (classifier, inverse model,
//! conditional denoiser), resumable, ending in a model bundle the server can load.

use std::path::PathBuf;

use anyhow::Context as _;
use clap::{Args, ValueEnum};
use offdyn_models::train::{RunOptions, TrainConfig, run_algorithm1_with};
use offdyn_models::{Backend, ContextSet, Preset};

/// Size preset on the command line.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum PresetArg {
    /// Seconds to train; for tests and smoke runs.
    Tiny,
    /// Small U-Net sized for a 2-core CPU (the default).
    Cpu,
    /// Diffuser's defaults and the paper's step counts (needs a GPU-class budget).
    Paper,
}

impl From<PresetArg> for Preset {
    fn from(p: PresetArg) -> Self {
        match p {
            PresetArg::Tiny => Preset::Tiny,
            PresetArg::Cpu => Preset::Cpu,
            PresetArg::Paper => Preset::Paper,
        }
    }
}

/// Context set (ablations of the paper's Figure 2) on the command line.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum ContextArg {
    /// Return only.
    R,
    /// Return + one-hot source/target label.
    ROh,
    /// Return + dynamics score (Eq. 4).
    RDs,
    /// Return + dynamics score + inverse-dynamics context (Eq. 5): the method.
    RDsId,
    /// Return + dynamics score, inverse action applied after sampling.
    RDsIa,
}

impl From<ContextArg> for ContextSet {
    fn from(c: ContextArg) -> Self {
        match c {
            ContextArg::R => ContextSet::R,
            ContextArg::ROh => ContextSet::ROh,
            ContextArg::RDs => ContextSet::RDs,
            ContextArg::RDsId => ContextSet::RDsId,
            ContextArg::RDsIa => ContextSet::RDsIa,
        }
    }
}

/// Flags of `offdyn train`.
#[derive(Debug, Args)]
#[command(
    long_about = "Run Algorithm 1 end to end for one off-dynamics setting: fit the \
dynamics classifier on source and target transitions, fit the target inverse-dynamics model, \
compute the contexts y = [return, dynamics score, inverse context] of every training window, \
then train the conditional U-Net with context dropout on stratified 1:1 batches.\n\n\
Every stage checkpoints atomically into the run directory; running the same command again \
resumes where it stopped. The run directory ends up with config.json, provenance.json, \
metrics.jsonl, loss PNGs, summary.json and bundle/ (what offdyn-server loads).\n\n\
Either give --config FILE (a JSON TrainConfig; unknown fields are refused) or the flags below, \
which start from the preset's defaults."
)]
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
    /// Network and budget preset.
    #[arg(long, value_enum)]
    preset: Option<PresetArg>,
    /// Context set (ablation).
    #[arg(long, value_enum)]
    context_set: Option<ContextArg>,
    /// Seed of initialisation, batches, noise and dropout.
    #[arg(long)]
    seed: Option<u64>,
    /// Override the denoiser's number of updates.
    #[arg(long)]
    denoiser_steps: Option<usize>,
    /// Override the classifier's and inverse model's number of updates.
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

fn resolve(a: &TrainArgs) -> anyhow::Result<TrainConfig> {
    if let Some(path) = &a.config {
        let mut cfg = TrainConfig::from_json_file(path)?;
        if let Some(dir) = &a.run_dir {
            cfg.run_dir = dir.clone();
        }
        return Ok(cfg);
    }
    let (Some(env), Some(source), Some(target), Some(run_dir)) =
        (&a.env, &a.source, &a.target, &a.run_dir)
    else {
        anyhow::bail!("--env, --source, --target and --run-dir are required without --config");
    };
    let preset: Preset = a.preset.unwrap_or(PresetArg::Cpu).into();
    let mut cfg = TrainConfig::new(env, source.clone(), target.clone(), run_dir.clone(), preset);
    if let Some(c) = a.context_set {
        cfg.context_set = c.into();
    }
    if let Some(s) = a.seed {
        cfg.seed = s;
    }
    if let Some(n) = a.denoiser_steps {
        cfg.denoiser.steps = n;
    }
    if let Some(n) = a.context_steps {
        cfg.classifier.steps = n;
        cfg.inverse.steps = n;
    }
    cfg.validate()?;
    Ok(cfg)
}

/// Run `offdyn train`.
pub fn run_train(a: TrainArgs) -> anyhow::Result<()> {
    let cfg = resolve(&a)?;
    if let Some(file) = &a.variants {
        offdyn_lab::variants::trainable_in(&cfg.env, file).context("--env")?;
    }
    if a.print_config {
        println!("{}", serde_json::to_string_pretty(&cfg)?);
        return Ok(());
    }
    // A backend this build lacks is refused before anything is read or written.
    a.backend.device().context("--backend")?;
    let _lock = offdyn_lab::lock::lock_run_dir(&cfg.run_dir)?;
    let opts = RunOptions {
        backend: a.backend,
        ..RunOptions::default()
    };
    let bundle = run_algorithm1_with(&cfg, opts)
        .with_context(|| format!("training run {}", cfg.run_dir.display()))?;
    let summary = cfg.run_dir.join("summary.json");
    println!("bundle:  {}", bundle.display());
    println!("summary: {}", summary.display());
    Ok(())
}
