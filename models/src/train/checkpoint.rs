//! Checkpoints of a training stage (model, Adam state, EMA, `state.json`), resuming from them, and
//! the per-step random draws.

use std::fs;
use std::path::Path;

use burn::grad_clipping::GradientClippingConfig;
use burn::module::Module;
use burn::optim::AdamConfig;
use burn::optim::ModuleOptimizer;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use serde::Serialize;

use super::run_dir::RunDir;
use crate::ModelError;
use crate::io::replace_dir_atomic;
use crate::params::write_params;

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

/// Write a stage checkpoint atomically: its files and `state.json` fill a new directory that
/// replaces the stage's (`offdyn_planner::io::replace_dir_atomic`).
pub fn save_checkpoint(
    run: &RunDir,
    stage: &str,
    files: &[(&str, Vec<u8>)],
    state: &StageState,
) -> Result<(), ModelError> {
    let text = serde_json::to_string_pretty(state)
        .map_err(|e| ModelError::Config(format!("cannot serialize stage state: {e}")))?;
    replace_dir_atomic(
        &run.stage_dir(stage),
        |_, e| ModelError::from(e),
        |tmp| {
            for (name, bytes) in files {
                fs::write(tmp.join(name), bytes)?;
            }
            fs::write(tmp.join("state.json"), &text)?;
            Ok(())
        },
    )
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

/// The random draws of training step `step` of a stage seeded `base`: a function of both
/// alone, so that resuming from any checkpoint repeats the uninterrupted run's draws.
pub(super) fn step_rng(base: u64, step: usize) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(base ^ (step as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15))
}
