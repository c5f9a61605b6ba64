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

use std::fs;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::grad_clipping::GradientClippingConfig;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Device, Tensor};
use indicatif::{ProgressBar, ProgressStyle};
use offdyn_data::{
    Dataset, Normalizer, StratifiedSampler, WindowIndex, window_index, window_returns,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::ModelError;
use crate::backend::Backend;
use crate::bundle::{
    PlannerParts, default_manifest, sha256_file, write_atomic, write_bundle, write_json_atomic,
};
use crate::context::{
    ContextModels, ContextSet, ContextStats, DEFAULT_EPS, classifier_input, context_mlp_configs,
    dynamics_log_ratio, dynamics_score, inverse_context, inverse_input,
};
use crate::diffusion::{LossBatch, join_trajectory};
use crate::nn::{Mlp, MlpConfig, tensor2, tensor3, to_vec};
use crate::params::{Ema, collect_params, write_params};
use crate::preset::Preset;
use crate::unet::{N_CONTEXTS, TemporalUnet};

/// Settings of one MLP fitting stage (classifier or inverse model).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MlpStageConfig {
    /// Optimizer updates (paper: 200k).
    pub steps: usize,
    /// Batch size (the classifier takes half source, half target).
    pub batch_size: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Hidden widths (paper: `[32, 32]`).
    pub hidden: Vec<usize>,
}

/// Settings of the denoiser stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DenoiserStageConfig {
    /// Optimizer updates (Diffuser: 1e6).
    pub steps: usize,
    /// Batch size, even: half source, half target windows.
    pub batch_size: usize,
    /// Adam learning rate (Diffuser: 2e-4): the peak of `lr_schedule`.
    pub lr: f64,
    /// How the learning rate moves over the run (Diffuser: constant).
    #[serde(default)]
    pub lr_schedule: LrSchedule,
    /// Updates of linear warm-up from 0 to `lr` at the start of `lr_schedule` (0: none).
    #[serde(default)]
    pub lr_warmup: usize,
    /// Gradient clipping by global norm; `None` for none.
    pub grad_clip_norm: Option<f32>,
    /// EMA decay (Diffuser: 0.995).
    pub ema_decay: f32,
    /// First step of the EMA; before it the EMA copies the weights (Diffuser: 2000).
    pub ema_start: usize,
    /// EMA update period in steps (Diffuser: 10).
    pub ema_every: usize,
    /// Probability of dropping each context independently (paper: 0.5).
    pub context_dropout: f32,
    /// Discount of the return context (Decision Diffuser: 0.99).
    pub return_gamma: f32,
    /// Which windows' best return the return context's 1 stands for (configs written before
    /// this field existed: `joint`).
    #[serde(default)]
    pub return_reference: crate::context::ReturnReference,
    /// Updates after which a bundle of the weights so far is written to
    /// `snapshots/<updates>/bundle` (with `snapshot.json`: the process's CPU-seconds then),
    /// strictly increasing and below `steps`: the points of a learning curve from one run.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub snapshots: Vec<usize>,
}

/// The denoiser's learning-rate schedule.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LrSchedule {
    /// `lr` throughout (after the warm-up).
    #[default]
    Constant,
    /// Half a cosine from `lr` after the warm-up down to 0 at the last update.
    Cosine,
}

impl DenoiserStageConfig {
    /// The learning rate of update `step` (0-based) of `steps`: a function of the step alone,
    /// so a resumed run continues on the same schedule.
    pub fn lr_at(&self, step: usize) -> f64 {
        if step < self.lr_warmup {
            return self.lr * (step + 1) as f64 / self.lr_warmup as f64;
        }
        match self.lr_schedule {
            LrSchedule::Constant => self.lr,
            LrSchedule::Cosine => {
                let span = self.steps.saturating_sub(self.lr_warmup).max(1) as f64;
                let t = (step - self.lr_warmup) as f64 / span;
                self.lr * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
            }
        }
    }
}

/// Everything one run of Algorithm 1 needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Env variant name (written to the bundle; checked against datasets' `env` metadata).
    pub env: String,
    /// Source dataset (HDF5, D4RL layout).
    pub source: PathBuf,
    /// Target dataset (HDF5, D4RL layout).
    pub target: PathBuf,
    /// Run directory.
    pub run_dir: PathBuf,
    /// Size preset of the networks.
    pub preset: Preset,
    /// Context set (ablation).
    pub context_set: ContextSet,
    /// Seed of initialisation, batches, noise and dropout.
    pub seed: u64,
    /// Horizon override (default: the preset's).
    #[serde(default)]
    pub horizon: Option<usize>,
    /// Diffusion steps override (default: the preset's).
    #[serde(default)]
    pub diffusion_steps: Option<usize>,
    /// Predict epsilon instead of x0.
    #[serde(default)]
    pub predict_epsilon: bool,
    /// Guidance weight stored as the bundle's default.
    pub guidance: f32,
    /// Dynamics classifier stage.
    pub classifier: MlpStageConfig,
    /// Inverse model stage.
    pub inverse: MlpStageConfig,
    /// Denoiser stage.
    pub denoiser: DenoiserStageConfig,
    /// Steps between log lines.
    pub log_every: usize,
    /// Steps between checkpoints.
    pub checkpoint_every: usize,
}

/// `cpu` preset: denoiser updates, every env (from the learning curves, docs/recipe.md:
/// 330-650 training CPU-s a run at this count in the curves, on one core here).
pub const CPU_DENOISER_STEPS: usize = 30_000;
/// `cpu` preset: the EMA's decay, applied every [`CPU_EMA_EVERY`] updates from
/// [`CPU_EMA_START`]: a time constant of about 1,000 updates, a few percent of the run (an EMA
/// sized to the run; without one the final weights swung from checkpoint to checkpoint).
pub const CPU_EMA_DECAY: f32 = 0.99;
/// `cpu` preset: updates between EMA updates.
pub const CPU_EMA_EVERY: usize = 10;
/// `cpu` preset: the first EMA update.
pub const CPU_EMA_START: usize = 1_000;
/// `cpu` preset: classifier and inverse-model updates each.
pub const CPU_CONTEXT_STEPS: usize = 3_000;

impl TrainConfig {
    /// Defaults of `preset` (paper: Diffuser's and the paper's numbers; cpu: the recipe
    /// measured on this machine, [`CPU_DENOISER_STEPS`] updates at lr 1e-3 with an EMA sized
    /// to the run and the return context scaled to the target data; tiny: for tests).
    pub fn new(
        env: &str,
        source: PathBuf,
        target: PathBuf,
        run_dir: PathBuf,
        preset: Preset,
    ) -> Self {
        let (cls_steps, den_steps, batch, log_every, ckpt) = match preset {
            Preset::Tiny => (40, 30, 8, 5, 10),
            Preset::Cpu => (CPU_CONTEXT_STEPS, CPU_DENOISER_STEPS, 32, 100, 500),
            Preset::Paper => (200_000, 1_000_000, 32, 1_000, 10_000),
        };
        let mlp = MlpStageConfig {
            steps: cls_steps,
            batch_size: if preset == Preset::Tiny { 32 } else { 256 },
            lr: 1e-3,
            hidden: preset.context_hidden(),
        };
        TrainConfig {
            env: env.to_string(),
            source,
            target,
            run_dir,
            preset,
            context_set: ContextSet::RDsId,
            seed: 0,
            horizon: None,
            diffusion_steps: None,
            predict_epsilon: false,
            guidance: 0.9,
            classifier: mlp.clone(),
            inverse: mlp,
            denoiser: DenoiserStageConfig {
                steps: den_steps,
                batch_size: batch,
                // Diffuser's lr 2e-4 and EMA (0.995 every 10 updates, from update 2,000) are sized
                // for 1M updates; at the cpu budget that EMA shipped weights thousands of updates
                // old and the smaller lr had not converged (docs/method-diagnostics.md). The cpu
                // preset's EMA has a time constant of about 1,000 updates instead: with none the
                // final weights swung from checkpoint to checkpoint, and this one took the paired
                // runs of docs/recipe.md from 42.8 to 78.5 (hopper) and 16.3 / 20.9 to 64.8 / 58.6
                // (walker2d) at 30,000 updates.
                lr: if preset == Preset::Paper { 2e-4 } else { 1e-3 },
                lr_schedule: LrSchedule::Constant,
                lr_warmup: 0,
                grad_clip_norm: Some(1.0),
                ema_decay: match preset {
                    Preset::Paper => 0.995,
                    Preset::Cpu => CPU_EMA_DECAY,
                    Preset::Tiny => 0.995,
                },
                ema_start: match preset {
                    Preset::Paper => 2_000,
                    Preset::Cpu => CPU_EMA_START,
                    Preset::Tiny => den_steps / 10,
                },
                ema_every: if preset == Preset::Cpu {
                    CPU_EMA_EVERY
                } else {
                    10
                },
                context_dropout: 0.5,
                return_gamma: 0.99,
                return_reference: crate::context::ReturnReference::Target,
                snapshots: Vec::new(),
            },
            log_every,
            checkpoint_every: ckpt,
        }
    }

    /// Read a config from JSON (unknown fields refused) and validate it.
    pub fn from_json_file(path: &Path) -> Result<Self, ModelError> {
        read_json_config(path, Self::validate)
    }

    /// The horizon this run uses.
    pub fn horizon(&self) -> usize {
        self.horizon
            .unwrap_or_else(|| self.preset.horizon(&self.env))
    }

    /// Check every value before any training starts.
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |m: String| Err(ModelError::Config(m));
        if self.env.trim().is_empty() {
            return bad("env must not be empty".into());
        }
        if self.horizon == Some(0) {
            return bad("horizon must be positive, got 0".into());
        }
        if self.diffusion_steps == Some(0) {
            return bad("diffusion_steps must be positive, got 0".into());
        }
        if !self.guidance.is_finite() {
            return bad(format!("guidance must be finite, got {}", self.guidance));
        }
        for (name, s) in [("classifier", &self.classifier), ("inverse", &self.inverse)] {
            if s.steps == 0 || s.batch_size < 2 {
                return bad(format!(
                    "{name}: steps ({}) must be positive and batch_size ({}) at least 2",
                    s.steps, s.batch_size
                ));
            }
            if !(s.lr.is_finite() && s.lr > 0.0) {
                return bad(format!("{name}.lr must be positive, got {}", s.lr));
            }
            if s.hidden.is_empty() || s.hidden.contains(&0) {
                return bad(format!(
                    "{name}.hidden must be non-empty and positive, got {:?}",
                    s.hidden
                ));
            }
        }
        let d = &self.denoiser;
        if d.steps == 0 {
            return bad("denoiser.steps must be positive".into());
        }
        if d.batch_size < 2 || !d.batch_size.is_multiple_of(2) {
            return bad(format!(
                "denoiser.batch_size must be even and at least 2 (half source, half target), got {}",
                d.batch_size
            ));
        }
        if !(d.lr.is_finite() && d.lr > 0.0) {
            return bad(format!("denoiser.lr must be positive, got {}", d.lr));
        }
        if d.lr_warmup >= d.steps.max(1) && d.lr_warmup > 0 {
            return bad(format!(
                "denoiser.lr_warmup must be below denoiser.steps {}, got {}",
                d.steps, d.lr_warmup
            ));
        }
        if !(0.0..=1.0).contains(&d.context_dropout) {
            return bad(format!(
                "denoiser.context_dropout must be in [0, 1], got {}",
                d.context_dropout
            ));
        }
        if !(0.0..=1.0).contains(&d.ema_decay) {
            return bad(format!(
                "denoiser.ema_decay must be in [0, 1], got {}",
                d.ema_decay
            ));
        }
        if d.ema_every == 0 {
            return bad("denoiser.ema_every must be positive".into());
        }
        if let Some(w) = d.snapshots.windows(2).find(|w| w[0] >= w[1]) {
            return bad(format!(
                "denoiser.snapshots must be strictly increasing, got {} then {}",
                w[0], w[1]
            ));
        }
        if let Some(&k) = d.snapshots.iter().find(|&&k| k == 0 || k >= d.steps) {
            return bad(format!(
                "denoiser.snapshots must lie in 1..{} (below denoiser.steps; the final bundle is the last point), got {k}",
                d.steps
            ));
        }
        if !(0.0..=1.0).contains(&d.return_gamma) {
            return bad(format!(
                "denoiser.return_gamma must be in [0, 1], got {}",
                d.return_gamma
            ));
        }
        if let Some(c) = d.grad_clip_norm
            && !(c.is_finite() && c > 0.0)
        {
            return bad(format!("denoiser.grad_clip_norm must be positive, got {c}"));
        }
        if self.log_every == 0 || self.checkpoint_every == 0 {
            return bad("log_every and checkpoint_every must be positive".into());
        }
        // The network shape must accept the horizon.
        let unet = self.preset.unet(&self.env, 2);
        unet.validate(self.horizon())?;
        Ok(())
    }
}

/// Read a JSON config of type `T` from `path` (unknown fields refused by `T`) and check it with
/// `validate`; read and parse errors name the file.
pub(crate) fn read_json_config<T: DeserializeOwned>(
    path: &Path,
    validate: impl FnOnce(&T) -> Result<(), ModelError>,
) -> Result<T, ModelError> {
    let text = fs::read_to_string(path)
        .map_err(|e| ModelError::Config(format!("{}: cannot read: {e}", path.display())))?;
    let cfg: T = serde_json::from_str(&text)
        .map_err(|e| ModelError::Config(format!("{}: {e}", path.display())))?;
    validate(&cfg)?;
    Ok(cfg)
}

/// A dataset prepared for training: transitions normalized, windows indexed.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// The raw dataset.
    pub data: Dataset,
    /// Its padded windows.
    pub windows: WindowIndex,
    /// Normalized observations.
    pub obs: Vec<f32>,
    /// Normalized actions.
    pub act: Vec<f32>,
    /// Normalized next observations.
    pub next_obs: Vec<f32>,
}

impl Prepared {
    /// Normalize `data` with the given normalizers and index its windows.
    pub fn new(data: Dataset, horizon: usize, obs_n: &Normalizer, act_n: &Normalizer) -> Self {
        let windows = window_index(&data, horizon);
        let mut obs = data.observations.clone();
        let mut act = data.actions.clone();
        let mut next_obs = data.next_observations.clone();
        obs_n.normalize(&mut obs);
        obs_n.normalize(&mut next_obs);
        act_n.normalize(&mut act);
        Prepared {
            data,
            windows,
            obs,
            act,
            next_obs,
        }
    }
}

/// A run directory.
#[derive(Debug, Clone)]
pub struct RunDir {
    /// Its path.
    pub path: PathBuf,
    started: Instant,
    quiet: bool,
    budget: std::cell::Cell<Option<usize>>,
}

impl RunDir {
    /// Create (or reopen) the run directory at `path`.
    pub fn create(path: &Path) -> Result<Self, ModelError> {
        fs::create_dir_all(path.join("checkpoints")).map_err(|e| {
            ModelError::Config(format!(
                "cannot create run directory {}: {e}",
                path.display()
            ))
        })?;
        Ok(RunDir {
            path: path.to_path_buf(),
            started: Instant::now(),
            quiet: false,
            budget: std::cell::Cell::new(None),
        })
    }

    /// Stop after `steps` optimizer updates in this process (over all stages): the running
    /// stage writes a checkpoint and training returns [`ModelError::Paused`]. For time-boxed
    /// runs and resume tests.
    pub fn step_budget(self, steps: usize) -> Self {
        self.budget.set(Some(steps));
        self
    }

    /// Consume one step of the budget; false when it is spent.
    pub fn take_step(&self) -> bool {
        match self.budget.get() {
            None => true,
            Some(0) => false,
            Some(n) => {
                self.budget.set(Some(n - 1));
                true
            }
        }
    }

    /// Hide progress bars (tests).
    pub fn quiet(mut self) -> Self {
        self.quiet = true;
        self
    }

    /// Append one JSON object to `metrics.jsonl`.
    pub fn log(&self, mut value: serde_json::Value) -> Result<(), ModelError> {
        if let Some(o) = value.as_object_mut() {
            o.insert(
                "elapsed_s".into(),
                self.started.elapsed().as_secs_f64().into(),
            );
        }
        let path = self.path.join("metrics.jsonl");
        let mut f = fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)?;
        writeln!(f, "{value}")?;
        Ok(())
    }

    /// A progress bar for `stage` (hidden when [`RunDir::quiet`]), positioned at `start`.
    pub fn progress(&self, stage: &str, total: usize, start: usize) -> ProgressBar {
        let bar = if self.quiet {
            ProgressBar::hidden()
        } else {
            ProgressBar::new(total as u64)
        };
        if let Ok(style) = ProgressStyle::with_template(
            "{prefix:>10} [{elapsed_precise}] {bar:30} {pos}/{len} {per_sec} eta {eta} {msg}",
        ) {
            bar.set_style(style);
        }
        bar.set_prefix(stage.to_string());
        bar.set_position(start as u64);
        bar
    }

    /// Log `loss` of `stage` at `step` to `metrics.jsonl` and on `bar`.
    pub fn log_loss(
        &self,
        bar: &ProgressBar,
        stage: &str,
        step: usize,
        loss: f32,
    ) -> Result<(), ModelError> {
        self.log(serde_json::json!({"stage": stage, "step": step, "loss": loss}))?;
        bar.set_message(format!("loss {loss:.4}"));
        Ok(())
    }

    /// `checkpoints/<stage>/` of this run.
    pub fn stage_dir(&self, stage: &str) -> PathBuf {
        self.path.join("checkpoints").join(stage)
    }
}

/// Checkpoint bookkeeping of one stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageState {
    /// Optimizer updates done.
    pub step: usize,
    /// Whether the stage finished.
    pub done: bool,
}

/// A module's record as burnpack bytes (a checkpoint file's contents).
pub fn record_to_bytes<M: Module>(m: M) -> Result<Vec<u8>, ModelError> {
    m.into_record()
        .into_bytes()
        .map(|b| b.to_vec())
        .map_err(|e| ModelError::Config(format!("cannot serialize a checkpoint: {e}")))
}

/// Load the checkpoint file at `path` (from [`record_to_bytes`]) into `m`.
pub fn load_into<M: Module>(path: &Path, m: M) -> Result<M, ModelError> {
    let bytes = fs::read(path).map_err(|e| ModelError::Bundle {
        path: path.display().to_string(),
        message: format!("cannot read checkpoint: {e}"),
    })?;
    let rec =
        ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes)).map_err(|e| ModelError::Bundle {
            path: path.display().to_string(),
            message: format!("unreadable checkpoint: {e}"),
        })?;
    m.try_load_record(rec).map_err(|e| ModelError::Bundle {
        path: path.display().to_string(),
        message: format!("checkpoint does not fit the model: {e}"),
    })
}

/// Write a stage checkpoint atomically: files into `checkpoints/.<stage>.tmp`, then rename.
pub fn save_checkpoint(
    run: &RunDir,
    stage: &str,
    files: &[(&str, Vec<u8>)],
    state: &StageState,
) -> Result<(), ModelError> {
    let dir = run.stage_dir(stage);
    let tmp = run.path.join("checkpoints").join(format!(".{stage}.tmp"));
    let old = run.path.join("checkpoints").join(format!(".{stage}.old"));
    let _ = fs::remove_dir_all(&tmp);
    fs::create_dir_all(&tmp)?;
    for (name, bytes) in files {
        fs::write(tmp.join(name), bytes)?;
    }
    let text = serde_json::to_string_pretty(state)
        .map_err(|e| ModelError::Config(format!("cannot serialize stage state: {e}")))?;
    fs::write(tmp.join("state.json"), text)?;
    let _ = fs::remove_dir_all(&old);
    if dir.exists() {
        fs::rename(&dir, &old)?;
    }
    fs::rename(&tmp, &dir)?;
    let _ = fs::remove_dir_all(&old);
    Ok(())
}

/// The optimizer state as burnpack bytes (`optim.bpk`).
pub(crate) fn optim_bytes(optim: &ModuleOptimizer) -> Result<Vec<u8>, ModelError> {
    optim
        .into_bytes()
        .map(|b| b.to_vec())
        .map_err(|e| ModelError::Config(format!("{e}")))
}

/// Checkpoint the unfinished `stage` at `step`: `model.bpk`, `optim.bpk` and the `extra` files.
pub(crate) fn save_progress<M: Module>(
    run: &RunDir,
    stage: &str,
    step: usize,
    model: &M,
    optim: &ModuleOptimizer,
    extra: Vec<(&str, Vec<u8>)>,
) -> Result<(), ModelError> {
    let mut files = vec![
        ("model.bpk", record_to_bytes(model.clone())?),
        ("optim.bpk", optim_bytes(optim)?),
    ];
    files.extend(extra);
    save_checkpoint(run, stage, &files, &StageState { step, done: false })
}

/// Continue the unfinished `stage` from its checkpoint at `step`: its `model.bpk` into `model`
/// and its `optim.bpk` into `optim`.
pub(crate) fn resume_progress<M: Module>(
    run: &RunDir,
    stage: &str,
    step: usize,
    model: M,
    optim: ModuleOptimizer,
) -> Result<(M, ModuleOptimizer), ModelError> {
    let dir = run.stage_dir(stage);
    let model = load_into(&dir.join("model.bpk"), model)?;
    let bytes = fs::read(dir.join("optim.bpk"))?;
    let optim = optim
        .from_bytes(Bytes::from_bytes_vec(bytes))
        .map_err(|e| ModelError::Config(format!("{stage}: cannot restore the optimizer: {e}")))?;
    tracing::info!(stage, step, "resuming");
    Ok((model, optim))
}

/// `values` (from [`collect_params`]) written into `module`; `what` names the module in the
/// error when they do not fit.
pub(crate) fn with_params<M: Module>(
    module: M,
    values: &[Vec<f32>],
    what: &str,
) -> Result<M, ModelError> {
    let (m, ok) = write_params(module, values);
    if ok {
        Ok(m)
    } else {
        Err(ModelError::Config(format!(
            "internal: {what} parameter layout mismatch"
        )))
    }
}

/// The losses of a stage's last `len` steps, and its first: what its log lines and its
/// summary report.
pub(crate) struct LossWindow {
    /// The first loss of this process (NaN before any step).
    pub first: f32,
    recent: Vec<f32>,
    len: usize,
}

impl LossWindow {
    /// An empty window over `len` steps.
    pub fn new(len: usize) -> Self {
        LossWindow {
            first: f32::NAN,
            recent: Vec::new(),
            len,
        }
    }

    /// Record the loss of one step.
    pub fn push(&mut self, loss: f32) {
        if self.first.is_nan() {
            self.first = loss;
        }
        self.recent.push(loss);
        if self.recent.len() > self.len {
            self.recent.remove(0);
        }
    }

    /// Mean loss over the window (NaN when empty).
    pub fn mean(&self) -> f32 {
        if self.recent.is_empty() {
            f32::NAN
        } else {
            self.recent.iter().sum::<f32>() / self.recent.len() as f32
        }
    }
}

/// The checkpoint state of `stage`, `None` when it has none yet.
pub fn read_state(run: &RunDir, stage: &str) -> Result<Option<StageState>, ModelError> {
    let p = run.stage_dir(stage).join("state.json");
    if !p.exists() {
        return Ok(None);
    }
    let text = fs::read_to_string(&p)?;
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| ModelError::Bundle {
            path: p.display().to_string(),
            message: format!("invalid stage state: {e}"),
        })
}

/// Adam with optional gradient clipping by global norm.
pub fn adam(lr_clip: Option<f32>) -> ModuleOptimizer {
    AdamConfig::new()
        .with_grad_clipping(lr_clip.map(GradientClippingConfig::Norm))
        .init()
}

/// Copy a trained (autodiff) MLP into a fresh MLP on `device`.
fn plain_mlp(trained: &Mlp, cfg: &MlpConfig, device: &Device) -> Result<Mlp, ModelError> {
    with_params(cfg.init(device), &collect_params(trained), "MLP")
}

/// Numerically stable binary cross-entropy on logits: `softplus(z) - y z`.
fn bce_with_logits(z: Tensor<2>, y: Tensor<2>) -> Tensor<1> {
    let softplus = z.clone().clamp_min(0.0) + (z.clone().abs().neg().exp()).log1p();
    (softplus - z * y).mean()
}

/// What fitting one MLP stage needs to draw batches.
enum MlpTask<'a> {
    Classifier {
        source: &'a Prepared,
        target: &'a Prepared,
    },
    Inverse {
        target: &'a Prepared,
    },
}

fn gather_rows(src: &[f32], dim: usize, idx: &[usize], out: &mut Vec<f32>) {
    for &i in idx {
        out.extend_from_slice(&src[i * dim..(i + 1) * dim]);
    }
}

fn fit_mlp(
    run: &RunDir,
    stage: &str,
    task: MlpTask<'_>,
    mcfg: &MlpConfig,
    scfg: &MlpStageConfig,
    cfg: &TrainConfig,
    plain: &Device,
) -> Result<Mlp, ModelError> {
    let device = plain.clone().autodiff();
    let state = read_state(run, stage)?;
    let dir = run.stage_dir(stage);
    if let Some(StageState { done: true, .. }) = state {
        tracing::info!(stage, "loading finished stage from its checkpoint");
        return load_into(&dir.join("model.bpk"), mcfg.init(plain));
    }
    device.seed(cfg.seed ^ hash_str(stage));
    let mut model = mcfg.init(&device);
    let mut optim = adam(Some(1.0));
    let mut start = 0;
    if let Some(s) = state {
        (model, optim) = resume_progress(run, stage, s.step, model, optim)?;
        start = s.step;
    }
    let base = cfg.seed ^ hash_str(stage);
    let bar = run.progress(stage, scfg.steps, start);
    let (o, a) = match &task {
        MlpTask::Classifier { target, .. } | MlpTask::Inverse { target } => {
            (target.data.obs_dim, target.data.act_dim)
        }
    };
    let b = scfg.batch_size;
    for step in start..scfg.steps {
        if !run.take_step() {
            save_progress(run, stage, step, &model, &optim, Vec::new())?;
            bar.finish_and_clear();
            return Err(ModelError::Paused {
                stage: stage.to_string(),
                step,
            });
        }
        // The draws of a step depend on (seed, stage, step) only, so a resumed run repeats
        // the uninterrupted one exactly.
        let mut rng = step_rng(base, step);
        let loss = match &task {
            MlpTask::Classifier { source, target } => {
                // Balanced: half source (label 0), half target (label 1).
                let half = b / 2;
                let si: Vec<usize> = (0..half)
                    .map(|_| rng.random_range(0..source.data.len()))
                    .collect();
                let ti: Vec<usize> = (0..b - half)
                    .map(|_| rng.random_range(0..target.data.len()))
                    .collect();
                let (mut s, mut ac, mut s2) = (Vec::new(), Vec::new(), Vec::new());
                for (p, idx) in [(source, &si), (target, &ti)] {
                    gather_rows(&p.obs, o, idx, &mut s);
                    gather_rows(&p.act, a, idx, &mut ac);
                    gather_rows(&p.next_obs, o, idx, &mut s2);
                }
                let x = tensor2(
                    classifier_input(&s, &ac, &s2, o, a),
                    [b, 2 * o + a],
                    &device,
                );
                let y: Vec<f32> = (0..b).map(|i| if i < half { 0.0 } else { 1.0 }).collect();
                let y = tensor2(y, [b, 1], &device);
                // Eq. 6: binary cross-entropy of the dynamics classifier.
                bce_with_logits(model.forward(x), y)
            }
            MlpTask::Inverse { target } => {
                let ti: Vec<usize> = (0..b)
                    .map(|_| rng.random_range(0..target.data.len()))
                    .collect();
                let (mut s, mut ac, mut s2) = (Vec::new(), Vec::new(), Vec::new());
                gather_rows(&target.obs, o, &ti, &mut s);
                gather_rows(&target.act, a, &ti, &mut ac);
                gather_rows(&target.next_obs, o, &ti, &mut s2);
                let x = tensor2(inverse_input(&s, &s2, o), [b, 2 * o], &device);
                let y = tensor2(ac, [b, a], &device);
                // Eq. 7: mean-squared error of the target inverse dynamics model.
                (model.forward(x) - y).powi_scalar(2).mean()
            }
        };
        let done = step + 1;
        if done.is_multiple_of(cfg.log_every) || done == scfg.steps {
            let l = to_vec(loss.clone())?.first().copied().unwrap_or(f32::NAN);
            run.log_loss(&bar, stage, done, l)?;
        }
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(scfg.lr, model, grads);
        bar.inc(1);
        if done.is_multiple_of(cfg.checkpoint_every) && done < scfg.steps {
            save_progress(run, stage, done, &model, &optim, Vec::new())?;
        }
    }
    bar.finish_and_clear();
    let out = plain_mlp(&model, mcfg, plain)?;
    save_checkpoint(
        run,
        stage,
        &[(
            "model.bpk",
            record_to_bytes(plain_mlp(&model, mcfg, plain)?)?,
        )],
        &StageState {
            step: scfg.steps,
            done: true,
        },
    )?;
    plot_stage(run, stage);
    Ok(out)
}

/// A stable per-stage seed offset (FNV-1a of `s`).
pub fn hash_str(s: &str) -> u64 {
    // FNV-1a: a stable per-stage seed offset.
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
    })
}

/// Algorithm 1, lines 3-5: fit the dynamics classifier over source ∪ target (balanced batches)
/// and the inverse model over target. Resumable per stage.
pub fn train_context_models(
    run: &RunDir,
    cfg: &TrainConfig,
    source: &Prepared,
    target: &Prepared,
    device: &Device,
) -> Result<ContextModels, ModelError> {
    let (o, a) = (target.data.obs_dim, target.data.act_dim);
    let (ccfg, _) = context_mlp_configs(o, a, &cfg.classifier.hidden);
    let (_, icfg) = context_mlp_configs(o, a, &cfg.inverse.hidden);
    let classifier = fit_mlp(
        run,
        "classifier",
        MlpTask::Classifier { source, target },
        &ccfg,
        &cfg.classifier,
        cfg,
        device,
    )?;
    let inverse = fit_mlp(
        run,
        "inverse",
        MlpTask::Inverse { target },
        &icfg,
        &cfg.inverse,
        cfg,
        device,
    )?;
    Ok(ContextModels {
        classifier,
        inverse,
        obs_dim: o,
        act_dim: a,
    })
}

/// Per-transition outputs of the context models over one dataset.
#[derive(Debug, Clone)]
pub struct TransitionOutputs {
    /// Raw classifier probability per transition.
    pub p: Vec<f32>,
    /// Raw inverse-model action per transition (`len * act_dim`, normalized units).
    pub inv: Vec<f32>,
}

/// Run both context models over every transition of `d`, in chunks.
pub fn transition_outputs(
    models: &ContextModels,
    d: &Prepared,
    device: &Device,
) -> Result<TransitionOutputs, ModelError> {
    let (o, a) = (d.data.obs_dim, d.data.act_dim);
    let n = d.data.len();
    let chunk = 4096;
    let mut p = Vec::with_capacity(n);
    let mut inv = Vec::with_capacity(n * a);
    let mut i = 0;
    while i < n {
        let j = (i + chunk).min(n);
        let s = &d.obs[i * o..j * o];
        let s2 = &d.next_obs[i * o..j * o];
        p.extend(models.classifier_probs(s, &d.act[i * a..j * a], s2, device)?);
        inv.extend(models.inverse_actions(s, s2, device)?);
        i = j;
    }
    Ok(TransitionOutputs { p, inv })
}

/// Contexts of every training window, computed once.
#[derive(Debug, Clone)]
pub struct WindowContexts {
    /// Source windows' `[R, c_dyn, c_inv]` (or `[R, -1, 0]` label for `r+oh`).
    pub source: Vec<[f32; N_CONTEXTS]>,
    /// Target windows' contexts (`[R, +1, 0]` for `r+oh`).
    pub target: Vec<[f32; N_CONTEXTS]>,
    /// The fitted statistics.
    pub stats: ContextStats,
}

/// Fit the context statistics on the training data and compute every window's context
/// (Algorithm 1, lines 10-12, hoisted out of the loop: contexts do not change during training).
pub fn compute_contexts(
    models: &ContextModels,
    cfg: &TrainConfig,
    source: &Prepared,
    target: &Prepared,
    device: &Device,
) -> Result<WindowContexts, ModelError> {
    let a = target.data.act_dim;
    let so = transition_outputs(models, source, device)?;
    let to = transition_outputs(models, target, device)?;
    let mut stats = ContextStats::identity(a);
    stats.eps = DEFAULT_EPS;
    // Min-max of the classifier probability over source ∪ target transitions.
    let (lo, hi) =
        so.p.iter()
            .chain(&to.p)
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &v| {
                (l.min(v), h.max(v))
            });
    stats.classifier_min = lo;
    stats.classifier_max = hi;
    // Per-dimension min-max of inverse outputs over source ∪ target transitions.
    let mut imin = vec![f32::INFINITY; a];
    let mut imax = vec![f32::NEG_INFINITY; a];
    for row in so.inv.chunks_exact(a).chain(to.inv.chunks_exact(a)) {
        for k in 0..a {
            imin[k] = imin[k].min(row[k]);
            imax[k] = imax[k].max(row[k]);
        }
    }
    stats.inverse_min = imin;
    stats.inverse_max = imax;

    // Per-window mean log-ratio (Eq. 4 with kappa = 1) to fit kappa.
    let mean_ratio = |d: &Prepared, out: &TransitionOutputs, st: &ContextStats| -> Vec<f32> {
        (0..d.windows.len())
            .map(|w| {
                let start = d.windows.windows[w].start;
                let n = d.windows.valid_len(w);
                if n == 0 {
                    return 0.0;
                }
                let s: f32 = out.p[start..start + n]
                    .iter()
                    .map(|&p| dynamics_log_ratio(st.p_target(p), st.eps))
                    .sum();
                s / n as f32
            })
            .collect()
    };
    let sr = mean_ratio(source, &so, &stats);
    let tr = mean_ratio(target, &to, &stats);
    let kappa = sr
        .iter()
        .chain(&tr)
        .fold(0.0f32, |m, v| m.max(v.abs()))
        .max(1e-6);
    stats.kappa = kappa;

    // Returns: each dataset's window returns back to raw units, then one [0, 1] scale whose
    // top is the best window over source ∪ target or over target alone (`context::ReturnReference`).
    let gamma = cfg.denoiser.return_gamma;
    let (rs, ss) = window_returns(&source.data, &source.windows, gamma);
    let (rt, st) = window_returns(&target.data, &target.windows, gamma);
    let raw_s: Vec<f32> = rs.iter().map(|&r| ss.unscale(r)).collect();
    let raw_t: Vec<f32> = rt.iter().map(|&r| st.unscale(r)).collect();
    let (rmin, joint_max) = raw_s
        .iter()
        .chain(&raw_t)
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &v| {
            (l.min(v), h.max(v))
        });
    let rmax = match cfg.denoiser.return_reference {
        crate::context::ReturnReference::Joint => joint_max,
        crate::context::ReturnReference::Target => {
            raw_t.iter().fold(f32::NEG_INFINITY, |h, &v| h.max(v))
        }
    };
    stats.return_gamma = gamma;
    stats.return_reference = cfg.denoiser.return_reference;
    stats.return_min = rmin;
    stats.return_max = rmax;
    let scale = |r: f32| crate::context::minmax(r, rmin, rmax);

    let mut inv_max = 0.0f32;
    let mut contexts = |d: &Prepared,
                        out: &TransitionOutputs,
                        raw: &[f32],
                        label: f32|
     -> Vec<[f32; N_CONTEXTS]> {
        (0..d.windows.len())
            .map(|w| {
                let start = d.windows.windows[w].start;
                let n = d.windows.valid_len(w);
                let ret = scale(raw[w]);
                if cfg.context_set == ContextSet::ROh {
                    return [ret, label, 0.0];
                }
                let pt: Vec<f32> = out.p[start..start + n]
                    .iter()
                    .map(|&p| stats.p_target(p))
                    .collect();
                let ds = dynamics_score(&pt, stats.eps, stats.kappa);
                let mut pred = out.inv[start * a..(start + n) * a].to_vec();
                let mut act = d.act[start * a..(start + n) * a].to_vec();
                for r in pred.chunks_exact_mut(a) {
                    stats.inverse_unit(r);
                }
                for r in act.chunks_exact_mut(a) {
                    stats.inverse_unit(r);
                }
                let ic = inverse_context(&pred, &act, a);
                inv_max = inv_max.max(ic);
                [ret, ds, ic]
            })
            .collect()
    };
    let source_ctx = contexts(source, &so, &raw_s, -1.0);
    let target_ctx = contexts(target, &to, &raw_t, 1.0);
    stats.inverse_context_max = inv_max.max(1e-6);
    Ok(WindowContexts {
        source: source_ctx,
        target: target_ctx,
        stats,
    })
}

/// Quantiles (min, 10%, 50%, 90%, max) of each context entry over the source and the target
/// training windows: where the target context `[1, 1, 0]` lies relative to what the denoiser
/// saw (a context outside the training range asks the model to extrapolate).
pub fn context_ranges(contexts: &WindowContexts) -> serde_json::Value {
    let names = ["return", "dynamics_score", "inverse_context"];
    let mut out = serde_json::Map::new();
    for (set, rows) in [("source", &contexts.source), ("target", &contexts.target)] {
        let mut per = serde_json::Map::new();
        for (k, name) in names.iter().enumerate() {
            let mut v: Vec<f32> = rows.iter().map(|r| r[k]).collect();
            v.sort_by(f32::total_cmp);
            let q = |f: f64| -> f32 {
                if v.is_empty() {
                    f32::NAN
                } else {
                    v[((v.len() - 1) as f64 * f).round() as usize]
                }
            };
            per.insert(
                (*name).to_string(),
                serde_json::json!([q(0.0), q(0.1), q(0.5), q(0.9), q(1.0)]),
            );
        }
        out.insert(set.to_string(), serde_json::Value::Object(per));
    }
    serde_json::Value::Object(out)
}

/// Fill one trajectory row `[H, act | obs]` (normalized) for window `w` of `d`.
pub fn window_row(
    d: &Prepared,
    w: usize,
    h: usize,
    obs_n: &Normalizer,
    act_n: &Normalizer,
    out: &mut Vec<f32>,
) {
    let (o, a) = (d.data.obs_dim, d.data.act_dim);
    let mut obs = vec![0.0; h * o];
    let mut act = vec![0.0; h * a];
    d.windows.gather(&d.data, w, &mut obs, &mut act);
    obs_n.normalize(&mut obs);
    act_n.normalize(&mut act);
    join_trajectory(&obs, &act, h, a, o, out);
}

/// Result of the denoiser stage.
#[derive(Debug)]
pub struct DenoiserResult {
    /// The EMA weights on the plain device (what the bundle holds).
    pub ema: TemporalUnet,
    /// Mean loss over the last logged window of steps.
    pub final_loss: f32,
    /// Loss at the first logged step of this process (NaN when resumed finished).
    pub first_loss: f32,
}

/// Algorithm 1, lines 7-16: train the conditional denoiser on stratified 1:1 batches with
/// context dropout, Adam, gradient clipping and EMA. Resumable. After each update count of
/// `denoiser.snapshots` that this process reaches, `on_snapshot` gets the count and the
/// weights the bundle would hold then (the EMA).
#[allow(clippy::too_many_arguments)]
pub fn train_denoiser(
    run: &RunDir,
    cfg: &TrainConfig,
    manifest: &crate::bundle::Manifest,
    source: &Prepared,
    target: &Prepared,
    contexts: &WindowContexts,
    plain: &Device,
    on_snapshot: &mut dyn FnMut(usize, TemporalUnet) -> Result<(), ModelError>,
) -> Result<DenoiserResult, ModelError> {
    let stage = "denoiser";
    let d = &cfg.denoiser;
    let (o, a, h) = (manifest.obs_dim, manifest.act_dim, manifest.horizon);
    let c = o + a;
    let device = plain.clone().autodiff();
    let dir = run.stage_dir(stage);
    let state = read_state(run, stage)?;
    if let Some(StageState { done: true, .. }) = state {
        let ema = load_into(&dir.join("ema.bpk"), manifest.unet.init(plain))?;
        return Ok(DenoiserResult {
            ema,
            final_loss: f32::NAN,
            first_loss: f32::NAN,
        });
    }
    device.seed(cfg.seed ^ hash_str(stage));
    let mut model = manifest.unet.init(&device);
    let mut optim = adam(d.grad_clip_norm);
    let mut start = 0;
    let mut ema = Ema::new(d.ema_decay, collect_params(&model));
    if let Some(s) = state {
        (model, optim) = resume_progress(run, stage, s.step, model, optim)?;
        let e = load_into(&dir.join("ema.bpk"), manifest.unet.init(plain))?;
        ema = Ema::new(d.ema_decay, collect_params(&e));
        start = s.step;
    }
    let seed = cfg.seed ^ hash_str(stage);
    let mut sampler = StratifiedSampler::new(source.windows.len(), target.windows.len(), seed)
        .map_err(|e| ModelError::Config(format!("denoiser: {e}")))?;
    // Resuming replays the sampler's epoch permutations over the finished steps (index draws
    // only, no compute), and every other draw of a step depends on (seed, step) alone: a run
    // killed at any checkpoint and resumed repeats the uninterrupted run exactly.
    for _ in 0..start {
        sampler.next_batch(d.batch_size / 2);
    }
    let active = manifest.context_set.active();
    let bar = run.progress(stage, d.steps, start);
    let b = d.batch_size;
    let k_steps = manifest.diffusion.n_steps;
    let mut losses = LossWindow::new(cfg.log_every);
    let ema_module = |ema: &Ema| with_params(manifest.unet.init(plain), &ema.values, "U-Net");
    for step in start..d.steps {
        if !run.take_step() {
            let ema_file = ("ema.bpk", record_to_bytes(ema_module(&ema)?)?);
            save_progress(run, stage, step, &model, &optim, vec![ema_file])?;
            bar.finish_and_clear();
            return Err(ModelError::Paused {
                stage: stage.to_string(),
                step,
            });
        }
        // Algorithm 1, line 9: stratified batch.
        let batch = sampler.next_batch(b / 2);
        let mut rng = step_rng(seed.wrapping_add(1), step);
        let mut x0 = Vec::with_capacity(b * h * c);
        let mut ctx = Vec::with_capacity(b * N_CONTEXTS);
        let mut keep = Vec::with_capacity(b * N_CONTEXTS);
        for (p, idx, cs) in [
            (source, &batch.source, &contexts.source),
            (target, &batch.target, &contexts.target),
        ] {
            for &w in idx.iter() {
                window_row(
                    p,
                    w,
                    h,
                    &manifest.obs_normalizer,
                    &manifest.act_normalizer,
                    &mut x0,
                );
                ctx.extend_from_slice(&cs[w]);
                // Context dropout, each context independently.
                for act in active {
                    let kept = act > 0.0 && rng.random::<f32>() >= d.context_dropout;
                    keep.push(if kept { 1.0 } else { 0.0 });
                }
            }
        }
        let steps: Vec<usize> = (0..b).map(|_| rng.random_range(0..k_steps)).collect();
        let noise: Vec<f32> = (0..b * h * c).map(|_| rng.sample(StandardNormal)).collect();
        let lb = LossBatch {
            x0: tensor3(x0, [b, h, c], &device),
            context: tensor2(ctx, [b, N_CONTEXTS], &device),
            keep: tensor2(keep, [b, N_CONTEXTS], &device),
            steps,
            noise: tensor3(noise, [b, h, c], &device),
        };
        // The batch is split across rayon's threads, one part each (crate::parallel).
        let (loss, grads) = crate::parallel::diffusion_grads(
            &model,
            &manifest.diffusion,
            a,
            lb,
            crate::kernels::Kernels::default(),
        )?;
        let done = step + 1;
        losses.push(loss);
        if done.is_multiple_of(cfg.log_every) || done == d.steps {
            run.log_loss(&bar, stage, done, losses.mean())?;
        }
        model = optim.step(d.lr_at(step), model, grads);
        ema.track(&model, done, d.ema_start, d.ema_every);
        bar.inc(1);
        if d.snapshots.contains(&done) {
            let mut snap = ema.clone();
            if done < d.ema_start {
                // As at the end of a run this long: before the EMA starts, the weights.
                snap.reset(collect_params(&model));
            }
            on_snapshot(done, ema_module(&snap)?)?;
        }
        if done.is_multiple_of(cfg.checkpoint_every) && done < d.steps {
            let ema_file = ("ema.bpk", record_to_bytes(ema_module(&ema)?)?);
            save_progress(run, stage, done, &model, &optim, vec![ema_file])?;
        }
    }
    bar.finish_and_clear();
    if d.steps < d.ema_start {
        // EMA never started: the bundle holds the final weights.
        ema.reset(collect_params(&model));
    }
    let ema_m = ema_module(&ema)?;
    save_checkpoint(
        run,
        stage,
        &[("ema.bpk", record_to_bytes(ema_module(&ema)?)?)],
        &StageState {
            step: d.steps,
            done: true,
        },
    )?;
    plot_stage(run, stage);
    Ok(DenoiserResult {
        ema: ema_m,
        final_loss: losses.mean(),
        first_loss: losses.first,
    })
}

/// CPU seconds (user + system) of this process so far, from `/proc/self/stat` (Linux;
/// `USER_HZ` is 100 on every Linux architecture offdyn runs on). `None` elsewhere.
pub fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let after = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = after.split_whitespace().collect();
    let utime: f64 = f.get(11)?.parse().ok()?;
    let stime: f64 = f.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

/// `git rev-parse HEAD`, or `"unknown"`.
pub fn git_revision() -> String {
    std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|| "unknown".into())
}

/// Check a dataset fits the run: dimensions agree with the other dataset and, when its metadata
/// names an env, the env family matches the config's.
pub fn check_dataset(
    path: &Path,
    ds: &Dataset,
    env: &str,
    obs_dim: usize,
    act_dim: usize,
) -> Result<(), ModelError> {
    if ds.obs_dim != obs_dim || ds.act_dim != act_dim {
        return Err(ModelError::Config(format!(
            "dataset {} has obs_dim {} / act_dim {}, expected {obs_dim} / {act_dim}",
            path.display(),
            ds.obs_dim,
            ds.act_dim
        )));
    }
    if ds.is_empty() {
        return Err(ModelError::Config(format!(
            "dataset {} is empty",
            path.display()
        )));
    }
    let family = |s: &str| -> String {
        let s = s.to_ascii_lowercase().replace(['_', ' '], "-");
        for f in ["halfcheetah", "hopper", "walker2d", "ant"] {
            if s.replace('-', "").contains(f) {
                return f.to_string();
            }
        }
        s
    };
    let meta_env = ds
        .metadata
        .get("env")
        .or_else(|| ds.metadata.get("base_env"))
        .and_then(|v| v.as_str());
    if let Some(m) = meta_env
        && family(m) != family(env)
    {
        return Err(ModelError::Config(format!(
            "dataset {} was collected in env `{m}`, but this run is for `{env}`",
            path.display()
        )));
    }
    Ok(())
}

/// Read an HDF5 dataset, naming the file in the error.
pub fn read_dataset(path: &Path) -> Result<Dataset, ModelError> {
    offdyn_data::read_hdf5(path)
        .map_err(|e| ModelError::Config(format!("dataset {}: {e}", path.display())))
}

/// Fit the joint normalizers on source ∪ target transitions.
pub fn fit_normalizers(
    source: &Dataset,
    target: &Dataset,
) -> Result<(Normalizer, Normalizer), ModelError> {
    fit_normalizers_over(&[source, target])
}

/// Fit the observation and action normalizers on the transitions of all `sets` together
/// (dimensions from the first).
pub(crate) fn fit_normalizers_over(
    sets: &[&Dataset],
) -> Result<(Normalizer, Normalizer), ModelError> {
    let (o, a) = sets.first().map_or((0, 0), |d| (d.obs_dim, d.act_dim));
    let obs: Vec<f32> = sets
        .iter()
        .flat_map(|d| d.observations.iter().copied())
        .collect();
    let act: Vec<f32> = sets
        .iter()
        .flat_map(|d| d.actions.iter().copied())
        .collect();
    let on = Normalizer::fit(&obs, o)
        .map_err(|e| ModelError::Config(format!("observation normalizer: {e}")))?;
    let an = Normalizer::fit(&act, a)
        .map_err(|e| ModelError::Config(format!("action normalizer: {e}")))?;
    Ok((on, an))
}

/// The provenance entry of the dataset `data` read from `path`: its path, the file's SHA-256,
/// the content's ([`Dataset::content_sha256`]: equal for equal transitions across machines and
/// HDF5 versions, where the file's bytes need not be), the revision that collected it (from
/// its metadata, when recorded) and its size.
pub(crate) fn dataset_entry(path: &Path, data: &Dataset) -> Result<serde_json::Value, ModelError> {
    Ok(serde_json::json!({
        "path": path.display().to_string(),
        "sha256": sha256_file(path)?,
        "content_sha256": data.content_sha256(),
        "collected_at_revision": data.metadata.get("revision").cloned().unwrap_or(serde_json::Value::Null),
        "transitions": data.len(),
    }))
}

/// Classifier accuracy on source and target transitions and inverse-model error on both:
/// the sanity numbers of the context models.
pub fn context_model_report(
    models: &ContextModels,
    source: &Prepared,
    target: &Prepared,
    device: &Device,
) -> Result<serde_json::Value, ModelError> {
    let so = transition_outputs(models, source, device)?;
    let to = transition_outputs(models, target, device)?;
    let acc_s = so.p.iter().filter(|&&p| p < 0.5).count() as f64 / so.p.len().max(1) as f64;
    let acc_t = to.p.iter().filter(|&&p| p >= 0.5).count() as f64 / to.p.len().max(1) as f64;
    let auc = auc(&to.p, &so.p);
    let mse = |out: &TransitionOutputs, d: &Prepared| -> f64 {
        let n = out.inv.len().max(1);
        out.inv
            .iter()
            .zip(&d.act)
            .map(|(p, a)| f64::from((p - a) * (p - a)))
            .sum::<f64>()
            / n as f64
    };
    Ok(serde_json::json!({
        "classifier_accuracy_source": acc_s,
        "classifier_accuracy_target": acc_t,
        "classifier_balanced_accuracy": (acc_s + acc_t) / 2.0,
        "classifier_auc": auc,
        "inverse_mse_target": mse(&to, target),
        "inverse_mse_source": mse(&so, source),
    }))
}

/// Area under the ROC curve of scores `pos` (label 1) against `neg` (label 0), ties counted
/// half (Mann-Whitney U).
pub fn auc(pos: &[f32], neg: &[f32]) -> f64 {
    if pos.is_empty() || neg.is_empty() {
        return f64::NAN;
    }
    let mut all: Vec<(f32, bool)> = pos
        .iter()
        .map(|&p| (p, true))
        .chain(neg.iter().map(|&n| (n, false)))
        .collect();
    all.sort_by(|x, y| x.0.total_cmp(&y.0));
    let mut rank_sum = 0.0f64;
    let mut i = 0;
    while i < all.len() {
        let mut j = i;
        while j + 1 < all.len() && all[j + 1].0 == all[i].0 {
            j += 1;
        }
        let avg = (i + j) as f64 / 2.0 + 1.0;
        rank_sum += avg * all[i..=j].iter().filter(|x| x.1).count() as f64;
        i = j + 1;
    }
    let np = pos.len() as f64;
    let nn = neg.len() as f64;
    (rank_sum - np * (np + 1.0) / 2.0) / (np * nn)
}

/// Open the run directory `run_dir` of a training run with config `cfg` under `opts`: a
/// directory that already holds a `config.json` (read back with `read`) must hold this very
/// config (the run resumes), a new one gets it written. Then write `provenance.json`: the
/// command line, the config, `dataset_info`, `seed`, the git revision and the fields of
/// `extra`. Returns the run directory, the provenance and the revision.
#[allow(clippy::too_many_arguments)]
pub(crate) fn open_run<C: Serialize + PartialEq>(
    run_dir: &Path,
    cfg: &C,
    read: impl FnOnce(&Path) -> Result<C, ModelError>,
    opts: RunOptions,
    seed: u64,
    dataset_info: serde_json::Value,
    extra: serde_json::Value,
) -> Result<(RunDir, serde_json::Value, String), ModelError> {
    let mut run = RunDir::create(run_dir)?;
    if opts.quiet {
        run = run.quiet();
    }
    if let Some(b) = opts.step_budget {
        run = run.step_budget(b);
    }
    let cpath = run.path.join("config.json");
    if cpath.exists() {
        let old = read(&cpath)?;
        if &old != cfg {
            return Err(ModelError::Config(format!(
                "{} holds a different config; use a new run directory or the same config to resume",
                cpath.display()
            )));
        }
    } else {
        write_json_atomic(&cpath, cfg)?;
    }
    let revision = git_revision();
    let mut provenance = serde_json::json!({
        "command": std::env::args().collect::<Vec<_>>().join(" "),
        "config": cfg,
        "datasets": dataset_info,
        "seed": seed,
        "backend": opts.backend,
        "git_revision": revision,
    });
    if let (Some(p), serde_json::Value::Object(e)) = (provenance.as_object_mut(), extra) {
        p.extend(e);
    }
    write_json_atomic(&run.path.join("provenance.json"), &provenance)?;
    Ok((run, provenance, revision))
}

/// Run Algorithm 1 end to end for `cfg` from in-memory datasets; returns the bundle path
/// (`<run_dir>/bundle`). `dataset_info` goes into the provenance.
pub fn run_algorithm1_on(
    cfg: &TrainConfig,
    source: Dataset,
    target: Dataset,
    dataset_info: serde_json::Value,
    opts: RunOptions,
) -> Result<PathBuf, ModelError> {
    cfg.validate()?;
    let (o, a) = (target.obs_dim, target.act_dim);
    check_dataset(&cfg.source, &source, &cfg.env, o, a)?;
    check_dataset(&cfg.target, &target, &cfg.env, o, a)?;
    let (run, provenance, revision) = open_run(
        &cfg.run_dir,
        cfg,
        TrainConfig::from_json_file,
        opts,
        cfg.seed,
        dataset_info,
        serde_json::json!({
            "steps": {"classifier": cfg.classifier.steps, "inverse": cfg.inverse.steps, "denoiser": cfg.denoiser.steps},
            "measured_score": serde_json::Value::Null,
        }),
    )?;

    let plain = opts.backend.device()?;
    let (obs_n, act_n) = fit_normalizers(&source, &target)?;
    let horizon = cfg.horizon();
    let source = Prepared::new(source, horizon, &obs_n, &act_n);
    let target = Prepared::new(target, horizon, &obs_n, &act_n);

    let models = train_context_models(&run, cfg, &source, &target, &plain)?;
    let report = context_model_report(&models, &source, &target, &plain)?;
    run.log(serde_json::json!({"stage": "eval", "context_models": report}))?;
    let contexts = compute_contexts(&models, cfg, &source, &target, &plain)?;

    let mut manifest = default_manifest(&cfg.env, o, a, cfg.preset, cfg.context_set);
    manifest.horizon = horizon;
    if let Some(k) = cfg.diffusion_steps {
        manifest.diffusion.n_steps = k;
        manifest.guidance.steps = k;
    }
    // The served sampler: DDIM over 3 of 20 steps from 20 trained steps on, DDPM below (the
    // closed-loop evidence is in docs/performance.md).
    (manifest.guidance.sampler, manifest.guidance.steps) =
        crate::diffusion::serving_default(manifest.diffusion.n_steps);
    manifest.diffusion.predict_epsilon = cfg.predict_epsilon;
    manifest.guidance.weight = cfg.guidance;
    manifest.obs_normalizer = obs_n;
    manifest.act_normalizer = act_n;
    let (ccfg, _) = context_mlp_configs(o, a, &cfg.classifier.hidden);
    let (_, icfg) = context_mlp_configs(o, a, &cfg.inverse.hidden);
    manifest.context_models.classifier = ccfg;
    manifest.context_models.inverse = icfg;
    manifest.context_models.stats = contexts.stats.clone();
    manifest.provenance = provenance;
    manifest.validate()?;

    let mut parts = PlannerParts {
        manifest: manifest.clone(),
        unet: manifest.unet.init(&plain),
        context: models,
    };
    let resumed_at = read_state(&run, "denoiser")?.map_or(0, |s| s.step);
    let mut write_snapshot = |step: usize, unet: TemporalUnet| -> Result<(), ModelError> {
        // CPU first: writing the snapshot is not training.
        let cpu_s = process_cpu_seconds();
        let dir = run.path.join("snapshots").join(step.to_string());
        parts.unet = unet;
        write_bundle(&dir.join("bundle"), &parts)?;
        write_json_atomic(
            &dir.join("snapshot.json"),
            &serde_json::json!({
                "stage": "denoiser",
                "updates": step,
                "process_cpu_s": cpu_s,
                "resumed_at": resumed_at,
                "git_revision": revision,
            }),
        )
    };
    let res = train_denoiser(
        &run,
        cfg,
        &manifest,
        &source,
        &target,
        &contexts,
        &plain,
        &mut write_snapshot,
    )?;
    let train_cpu_s = process_cpu_seconds();
    let bundle = run.path.join("bundle");
    parts.unet = res.ema;
    write_bundle(&bundle, &parts)?;
    let generation = generation_check(&bundle, &target, cfg.seed, &plain)?;
    run.log(serde_json::json!({"stage": "eval", "generation": generation}))?;
    let summary = serde_json::json!({
        "context_models": report,
        "generation": generation,
        "context_stats": contexts.stats,
        "context_ranges": context_ranges(&contexts),
        "denoiser_first_loss": res.first_loss,
        "denoiser_final_loss": res.final_loss,
        "process_cpu_s": train_cpu_s,
        "resumed_at": resumed_at,
        "bundle": bundle.display().to_string(),
        "git_revision": revision,
    });
    write_json_atomic(&run.path.join("summary.json"), &summary)?;
    Ok(bundle)
}

/// Run Algorithm 1 end to end: read and hash both datasets, fit the classifier and the inverse
/// model, compute the contexts, train the denoiser, write the bundle. Returns the bundle path.
pub fn run_algorithm1(cfg: &TrainConfig) -> Result<PathBuf, ModelError> {
    run_algorithm1_with(cfg, RunOptions::default())
}

/// [`run_algorithm1`] under `opts` (backend, step budget, progress bars).
pub fn run_algorithm1_with(cfg: &TrainConfig, opts: RunOptions) -> Result<PathBuf, ModelError> {
    cfg.validate()?;
    let source = read_dataset(&cfg.source)?;
    let target = read_dataset(&cfg.target)?;
    let info = serde_json::json!({
        "source": dataset_entry(&cfg.source, &source)?,
        "target": dataset_entry(&cfg.target, &target)?,
    });
    run_algorithm1_on(cfg, source, target, info, opts)
}

/// How to run Algorithm 1.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RunOptions {
    /// Hide progress bars.
    pub quiet: bool,
    /// Stop after this many optimizer updates in this process ([`RunDir::step_budget`]).
    pub step_budget: Option<usize>,
    /// The backend every stage trains on (recorded in `provenance.json`). Not part of the
    /// config: a run may resume on another backend.
    pub backend: Backend,
}

/// Draw the loss curve of `stage` from `metrics.jsonl` into `loss_<stage>.png` (best effort:
/// a plotting failure is logged, not fatal).
pub fn plot_stage(run: &RunDir, stage: &str) {
    if let Err(e) = plot_stage_inner(run, stage) {
        tracing::warn!(stage, error = %e, "could not draw the loss curve");
    }
}

fn plot_stage_inner(run: &RunDir, stage: &str) -> Result<(), Box<dyn std::error::Error>> {
    use plotters::prelude::*;
    let text = fs::read_to_string(run.path.join("metrics.jsonl"))?;
    let pts: Vec<(f64, f64)> = text
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["stage"] == stage)
        .filter_map(|v| Some((v["step"].as_f64()?, v["loss"].as_f64()?)))
        .filter(|(_, l)| l.is_finite() && *l > 0.0)
        .collect();
    if pts.is_empty() {
        return Ok(());
    }
    let xmax = pts.iter().map(|p| p.0).fold(1.0, f64::max);
    let ymin = pts.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
    let ymax = pts.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
    let final_path = run.path.join(format!("loss_{stage}.png"));
    let tmp = run.path.join(format!(".loss_{stage}.tmp.png"));
    {
        let root = BitMapBackend::new(&tmp, (800, 480)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(format!("{stage} loss"), ("sans-serif", 24))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..xmax, (ymin * 0.9..ymax * 1.1).log_scale())?;
        chart
            .configure_mesh()
            .x_desc("step")
            .y_desc("loss")
            .draw()?;
        chart.draw_series(LineSeries::new(pts.iter().copied(), &BLUE))?;
        root.present()?;
    }
    fs::rename(&tmp, &final_path)?;
    Ok(())
}

/// Write raw bytes atomically (re-exported for the CLI's run files).
pub fn write_file_atomic(path: &Path, bytes: &[u8]) -> Result<(), ModelError> {
    write_atomic(path, bytes)
}

/// Sanity check of a trained bundle: sample plans from target start states under the target
/// context `[1, 1, 0]` and under `[1, -1, 0]`, and report their mean dynamics score (Eq. 4)
/// under the classifier, planning on `device`. A working planner scores the first higher.
pub fn generation_check(
    bundle: &Path,
    target: &Prepared,
    seed: u64,
    device: &Device,
) -> Result<serde_json::Value, ModelError> {
    let parts = crate::bundle::load_parts(bundle, device)?;
    let planner = crate::sampler::DiffusionPlanner::new("sanity", parts, device.clone());
    let m = planner.manifest();
    let o = m.obs_dim;
    let n = 16.min(target.windows.len()).max(1);
    let stride = (target.windows.len() / n).max(1);
    let mut state0 = Vec::with_capacity(n * o);
    for k in 0..n {
        let start = target.windows.windows[(k * stride).min(target.windows.len() - 1)].start;
        state0.extend_from_slice(&target.obs[start * o..(start + 1) * o]);
    }
    let seeds: Vec<u64> = (0..n as u64).map(|k| seed.wrapping_add(1000 + k)).collect();
    let mut out = serde_json::Map::new();
    for (name, ctx) in [
        ("target_context", [1.0f32, 1.0, 0.0]),
        ("source_context", [1.0, -1.0, 0.0]),
    ] {
        let contexts = vec![ctx; n];
        let s = planner.sample_normalized(
            &state0,
            &contexts,
            &seeds,
            m.guidance.steps,
            m.guidance.weight,
        )?;
        let scores = planner.trajectory_dynamics_scores(&s.trajectories, s.rows)?;
        let mean = scores.iter().sum::<f32>() / scores.len().max(1) as f32;
        out.insert(format!("{name}_mean_dynamics_score"), mean.into());
    }
    out.insert("plans".into(), n.into());
    Ok(serde_json::Value::Object(out))
}

/// The random draws of training step `step` of a stage seeded `base`: a function of both
/// alone, so that resuming from any checkpoint repeats the uninterrupted run's draws.
fn step_rng(base: u64, step: usize) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(base ^ (step as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cosine_schedule_warms_up_peaks_and_decays_to_zero_and_constant_stays() {
        let mut cfg =
            TrainConfig::new("hopper", "s".into(), "t".into(), "r".into(), Preset::Cpu).denoiser;
        cfg.steps = 1000;
        assert_eq!(cfg.lr_at(0), cfg.lr);
        assert_eq!(cfg.lr_at(999), cfg.lr);
        cfg.lr_schedule = LrSchedule::Cosine;
        cfg.lr_warmup = 100;
        assert!((cfg.lr_at(0) - cfg.lr / 100.0).abs() < 1e-12);
        assert!((cfg.lr_at(99) - cfg.lr).abs() < 1e-12);
        assert!((cfg.lr_at(100) - cfg.lr).abs() < 1e-12);
        assert!((cfg.lr_at(550) - cfg.lr / 2.0).abs() < 1e-12);
        assert!(cfg.lr_at(999) < cfg.lr * 1e-4);
        let lrs: Vec<f64> = (100..1000).map(|s| cfg.lr_at(s)).collect();
        assert!(lrs.windows(2).all(|w| w[1] <= w[0]));
        // Configs written before the schedule existed read as constant.
        let mut old = serde_json::to_value(&cfg).unwrap();
        let o = old.as_object_mut().unwrap();
        o.remove("lr_schedule");
        o.remove("lr_warmup");
        let old: DenoiserStageConfig = serde_json::from_value(old).unwrap();
        assert_eq!(old.lr_schedule, LrSchedule::Constant);
        assert_eq!(old.lr_warmup, 0);
        let json = serde_json::to_value(&cfg).unwrap();
        assert_eq!(json["lr_schedule"], "cosine");
        let back: DenoiserStageConfig = serde_json::from_value(json).unwrap();
        assert_eq!(back, cfg);
    }

    #[test]
    fn context_ranges_are_the_quantiles_of_each_entry_per_dataset() {
        // Source: returns 0, 0.1, ..., 1.0 (11 windows); target: one window.
        let source: Vec<[f32; N_CONTEXTS]> = (0..=10)
            .map(|i| [i as f32 / 10.0, -1.0 + i as f32 / 100.0, 0.5])
            .collect();
        let contexts = WindowContexts {
            source,
            target: vec![[0.7, 0.9, 0.02]],
            stats: ContextStats::identity(1),
        };
        let r = context_ranges(&contexts);
        let q = |set: &str, name: &str| -> Vec<f64> {
            r[set][name]
                .as_array()
                .map(|a| a.iter().filter_map(serde_json::Value::as_f64).collect())
                .unwrap_or_default()
        };
        let close = |a: &[f64], b: &[f64]| {
            a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6)
        };
        assert!(close(&q("source", "return"), &[0.0, 0.1, 0.5, 0.9, 1.0]));
        assert!(close(
            &q("source", "dynamics_score"),
            &[-1.0, -0.99, -0.95, -0.91, -0.9]
        ));
        assert!(close(&q("source", "inverse_context"), &[0.5; 5]));
        assert!(close(&q("target", "return"), &[0.7; 5]));
        assert!(close(&q("target", "dynamics_score"), &[0.9; 5]));
    }
}
