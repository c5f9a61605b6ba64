//! The run directory: its layout, logging, step budget, and opening a run (the config check and
//! `provenance.json`).

use std::fs;
use std::io::Write as _;
use std::path::Path;
use std::path::PathBuf;
use std::time::Instant;

use indicatif::ProgressBar;
use indicatif::ProgressStyle;
use serde::Serialize;

use super::provenance::git_revision;
use crate::ModelError;
use crate::backend::Backend;
use crate::bundle::write_atomic;
use crate::bundle::write_json_atomic;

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

/// Write raw bytes atomically (re-exported for the CLI's run files).
pub fn write_file_atomic(path: &Path, bytes: &[u8]) -> Result<(), ModelError> {
    write_atomic(path, bytes)
}
