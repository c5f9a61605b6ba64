//! The run directory's files (`run.json`, `summary.json`, `compute.json`, `error.json`) and
//! how they are read and written.

use std::path::{Path, PathBuf};

use offdyn_agents::offline::OfflineConfig;
use offdyn_client::stats::Summary;
use offdyn_models::diffuser::DiffuserTrainConfig;
use offdyn_models::train::TrainConfig;
use serde::{Deserialize, Serialize};

use crate::budget::{BudgetName, EvalSpec};
use crate::error::{Context as _, Result};
use crate::grid::RunKey;

/// What a run trains, as resolved from its grid and budget.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "trainer", content = "config")]
pub enum TrainSpec {
    /// Algorithm 1.
    Diffusion(Box<TrainConfig>),
    /// An offline baseline.
    Offline(Box<OfflineConfig>),
    /// The value-guided Diffuser.
    Diffuser(Box<DiffuserTrainConfig>),
}

/// The resolved definition of one run (`run.json`'s `spec`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSpec {
    /// Grid name.
    pub grid: String,
    /// Setting, method, seed.
    pub key: RunKey,
    /// Budget.
    pub budget: BudgetName,
    /// Source dataset.
    pub source: PathBuf,
    /// Target dataset.
    pub target: PathBuf,
    /// Training.
    pub train: TrainSpec,
    /// Evaluation.
    pub eval: EvalSpec,
    /// The grid's variants file, where the setting is one of its variants: the client
    /// evaluates in it. Absent for the built-in settings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub variants: Option<PathBuf>,
}

impl RunSpec {
    /// Whether `self` and `other` train the same model: equal but for the evaluation protocol,
    /// the variants file's path, the run directory's location (an archived copy of a run
    /// is still that run) and the name of the grid that ran it (a cell trained by another grid
    /// with the same key, budget, data and training is the same cell, so a results page may
    /// take it in).
    pub fn same_training_as(&self, other: &RunSpec) -> bool {
        let mut a = self.clone();
        a.grid.clone_from(&other.grid);
        a.eval = other.eval.clone();
        a.variants = other.variants.clone();
        match (&mut a.train, &other.train) {
            (TrainSpec::Diffusion(x), TrainSpec::Diffusion(y)) => x.run_dir = y.run_dir.clone(),
            (TrainSpec::Diffuser(x), TrainSpec::Diffuser(y)) => x.run_dir = y.run_dir.clone(),
            _ => {}
        }
        a == *other
    }

    /// Whether the run of `self`, whose directory is `dir`, trains what `other` trains:
    /// [`RunSpec::same_training_as`], or `other` differs only by a classifier budget set by AUC
    /// (`classifier.until_auc`) that `self` was trained without, at the same `steps`, and the
    /// classifier `self` trained had already reached its goal (`classifier_auc` of
    /// `dir/train/summary.json`). The rule then stops at its first check and trains `self`'s run
    /// update for update, so a preset that adds it leaves those runs valid.
    pub fn trains_as(&self, other: &RunSpec, dir: &Path) -> bool {
        if self.same_training_as(other) {
            return true;
        }
        let (TrainSpec::Diffusion(x), TrainSpec::Diffusion(y)) = (&self.train, &other.train) else {
            return false;
        };
        let (None, Some(stop)) = (&x.classifier.until_auc, &y.classifier.until_auc) else {
            return false;
        };
        if x.classifier.steps != y.classifier.steps {
            return false;
        }
        let auc = std::fs::read(dir.join("train").join("summary.json"))
            .ok()
            .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
            .and_then(|v| v["context_models"]["classifier_auc"].as_f64());
        if !auc.is_some_and(|auc| auc >= stop.auc) {
            return false;
        }
        let mut a = self.clone();
        if let TrainSpec::Diffusion(c) = &mut a.train {
            c.classifier.until_auc = Some(stop.clone());
        }
        a.same_training_as(other)
    }
}

/// Who started a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// The command line.
    pub command: String,
    /// `git rev-parse HEAD`.
    pub git_revision: String,
    /// Seconds since the Unix epoch.
    pub unix: u64,
}

/// `run.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunFile {
    /// Index in the grid when it was started.
    pub index: usize,
    /// The definition (a resumed run must match it).
    pub spec: RunSpec,
    /// The first start.
    pub started: Provenance,
}

/// Wall-clock and CPU seconds of one stage, over its finished calls.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StageCost {
    /// Wall-clock seconds.
    pub wall_s: f64,
    /// CPU seconds of the process (user + system, all threads, in-process server included).
    pub cpu_s: f64,
    /// Calls that finished the stage or part of it.
    pub calls: u32,
}

impl StageCost {
    /// True when nothing was recorded.
    pub fn is_zero(&self) -> bool {
        *self == StageCost::default()
    }

    /// The sum of two records.
    pub fn plus(self, o: StageCost) -> StageCost {
        StageCost {
            wall_s: self.wall_s + o.wall_s,
            cpu_s: self.cpu_s + o.cpu_s,
            calls: self.calls + o.calls,
        }
    }
}

/// `compute.json`: what each stage cost. Time of a call that was killed is not counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Compute {
    /// Training.
    pub train: StageCost,
    /// Serving + evaluation under the protocol of the run's summary.
    pub eval: StageCost,
    /// Evaluations under earlier protocols, replaced by a re-evaluation (not part of
    /// [`Compute::cpu_s`]: the run's cost under its current protocol is train + eval).
    #[serde(default, skip_serializing_if = "StageCost::is_zero")]
    pub superseded_eval: StageCost,
}

impl Compute {
    /// Wall-clock seconds of both stages.
    pub fn wall_s(&self) -> f64 {
        self.train.wall_s + self.eval.wall_s
    }
    /// CPU seconds of both stages.
    pub fn cpu_s(&self) -> f64 {
        self.train.cpu_s + self.eval.cpu_s
    }
}

/// `summary.json` of a finished run: what the report reads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// Grid name.
    pub grid: String,
    /// Index in the grid.
    pub index: usize,
    /// Setting, method, seed.
    pub key: RunKey,
    /// Budget.
    pub budget: BudgetName,
    /// Kind of the served model as `GetModel` reported it (`diffusion_planner`,
    /// `value_guided_diffuser`, `policy`).
    pub served_kind: String,
    /// The directory the server loaded, relative to the run directory.
    pub bundle: PathBuf,
    /// Evaluation protocol.
    pub eval: EvalSpec,
    /// D4RL normalized score over completed episodes.
    pub normalized_score: Summary,
    /// Spread of the per-evaluation-seed mean normalized scores.
    pub normalized_score_over_eval_seeds: Summary,
    /// Returns over completed episodes.
    #[serde(rename = "return")]
    pub episode_return: Summary,
    /// Episodes completed / failed.
    pub episodes_completed: usize,
    /// Episodes that failed.
    pub episodes_failed: usize,
    /// The guidance weight the results above were sampled at: the bundle's configured w, as
    /// `GetModel` reported it. Only for the conditional planner, and absent from summaries
    /// written before it existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub guidance: Option<f32>,
    /// The same bundle, seeds and episodes at each of `eval.extra_guidance` (w = 0: plain
    /// unconditional sampling). Empty for other methods and in older summaries.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub at_extra_guidance: Vec<GuidanceEval>,
    /// What the run cost.
    pub compute: Compute,
    /// The command that finished it.
    pub command: String,
    /// Revision that finished it.
    pub git_revision: String,
    /// Revision that started it.
    pub started_revision: String,
    /// Seconds since the Unix epoch at the end.
    pub finished_unix: u64,
}

/// The conditional planner's evaluation at one guidance weight other than its configured one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GuidanceEval {
    /// The guidance weight w sent as the Plan override.
    pub guidance: f32,
    /// The client's output directory, relative to the run directory.
    pub eval_dir: PathBuf,
    /// D4RL normalized score over completed episodes.
    pub normalized_score: Summary,
    /// Spread of the per-evaluation-seed mean normalized scores.
    pub normalized_score_over_eval_seeds: Summary,
    /// Returns over completed episodes.
    #[serde(rename = "return")]
    pub episode_return: Summary,
    /// Episodes completed.
    pub episodes_completed: usize,
    /// Episodes that failed.
    pub episodes_failed: usize,
}

impl RunSummary {
    /// The result at guidance `w` among [`RunSummary::at_extra_guidance`].
    pub fn at_guidance(&self, w: f32) -> Option<&GuidanceEval> {
        self.at_extra_guidance.iter().find(|g| g.guidance == w)
    }
}

/// The client's output directory for guidance `w` (`eval-w0`, `eval-w0.5`).
pub fn guidance_eval_dir(w: f32) -> String {
    format!("eval-w{w}")
}

/// `error.json`: the last failure of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunErrorFile {
    /// The error chain.
    pub error: String,
    /// The command.
    pub command: String,
    /// Seconds since the Unix epoch.
    pub unix: u64,
}

/// Run directory file names.
pub const RUN_FILE: &str = "run.json";
/// See [`RunSummary`].
pub const SUMMARY_FILE: &str = "summary.json";
/// See [`RunErrorFile`].
pub const ERROR_FILE: &str = "error.json";
/// See [`Compute`].
pub const COMPUTE_FILE: &str = "compute.json";

/// Writes `value` as pretty JSON to `path` through a temporary file and a rename.
pub fn write_json_atomic<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    offdyn_models::io::write_json_atomic(path, value)
        .with_context(|| format!("cannot write {}", path.display()))
}

/// Reads a JSON file, naming it in the error.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: invalid", path.display()))
}

/// CPU seconds of this process so far (user + system, all threads).
pub use offdyn_models::train::process_cpu_seconds;
