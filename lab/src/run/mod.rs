//! Running one run: train (resuming from checkpoints), serve in-process, evaluate, record.

use std::path::{Path, PathBuf};
use std::time::Instant;

use offdyn_agents::offline::train_offline;
use offdyn_models::diffuser::run_diffuser;
use offdyn_models::train::{RunOptions, record_target_dynamics_score, run_algorithm1};

use crate::error::{Context as _, LabError, Result, bail};
use crate::grid::{Grid, missing_data};
use crate::lock::lock_run_dir;
use crate::provenance::{command_line, git_revision, unix_now};
use crate::rundir::{
    COMPUTE_FILE, Compute, ERROR_FILE, GuidanceEval, Provenance, RUN_FILE, RunErrorFile, RunFile,
    RunSpec, RunSummary, SUMMARY_FILE, StageCost, TrainSpec, guidance_eval_dir,
    process_cpu_seconds, read_json, write_json_atomic,
};
use crate::spec::resolve;
use crate::status::same_training;

mod evaluate;
#[cfg(test)]
mod tests;

pub use evaluate::evaluate;

/// Why a run did not produce a result.
#[derive(Debug)]
pub enum RunError {
    /// A dataset is missing.
    NoData(String),
    /// Training or evaluation failed.
    Failed(LabError),
}

impl std::fmt::Display for RunError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RunError::NoData(m) => write!(f, "no data: {m}"),
            RunError::Failed(e) => f.write_str(&e.chain()),
        }
    }
}

impl std::error::Error for RunError {}

/// Runs (or resumes, or skips when finished) run `index` of `grid` in `runs_dir`. A run
/// finished under another evaluation protocol than the grid's current one is evaluated again
/// from its trained model (no training); one finished under the current protocol is returned
/// as it is, its files untouched.
pub fn run_index(grid: &Grid, index: usize, runs_dir: &Path) -> Result<RunSummary, RunError> {
    let runs = grid.runs().map_err(RunError::Failed)?;
    let key = runs.get(index).ok_or_else(|| {
        RunError::Failed(LabError::msg(format!(
            "index {index} is out of range: grid `{}` has {} runs (0..{})",
            grid.name,
            runs.len(),
            runs.len()
        )))
    })?;
    let dir = runs_dir.join(key.dir_name());
    let spec = resolve(grid, key, &dir).map_err(RunError::Failed)?;
    // The read-only decisions come first, so a finished, outdated or data-less run's files
    // (the lock file included) stay untouched; they are made again under the lock, since
    // another process may have finished the run in between.
    let decide = || -> Result<Result<Option<RunSummary>, RunSummary>, RunError> {
        if !dir.join(SUMMARY_FILE).is_file() {
            return Ok(Ok(None));
        }
        let s: RunSummary = read_json(&dir.join(SUMMARY_FILE)).map_err(RunError::Failed)?;
        if !same_training(grid, key, &dir).map_err(RunError::Failed)? {
            return Err(RunError::Failed(LabError::msg(format!(
                "{} was trained under an earlier config than the grid's; it is left as it is \
                 (move it away to rerun it)",
                dir.display()
            ))));
        }
        if s.eval == spec.eval {
            return Ok(Err(s));
        }
        Ok(Ok(Some(s)))
    };
    if let Err(done) = decide()? {
        return Ok(done);
    }
    if let Some(m) = missing_data(grid, key).map_err(RunError::Failed)? {
        return Err(RunError::NoData(m));
    }
    // Held until this run is written; a failure to take it is not recorded in the directory.
    let _lock = lock_run_dir(&dir).map_err(RunError::Failed)?;
    let stale = match decide()? {
        Err(done) => return Ok(done),
        Ok(stale) => stale,
    };
    if stale.is_some() {
        tracing::info!(run = %key.dir_name(), "evaluated under an earlier protocol; evaluating again");
    }
    match execute(&spec, index, &dir, stale.as_ref()) {
        Ok(s) => {
            let _ = std::fs::remove_file(dir.join(ERROR_FILE));
            Ok(s)
        }
        Err(e) => {
            let file = RunErrorFile {
                error: e.chain(),
                command: command_line(),
                unix: unix_now(),
            };
            if dir.is_dir()
                && let Err(w) = write_json_atomic(&dir.join(ERROR_FILE), &file)
            {
                tracing::warn!(error = %w, "cannot record the failure");
            }
            Err(RunError::Failed(e))
        }
    }
}

/// Trains (unless `train/summary.json` says it is done) and evaluates one run. `stale`: the
/// run's summary under an earlier evaluation protocol, when this call re-evaluates it.
fn execute(
    spec: &RunSpec,
    index: usize,
    dir: &Path,
    stale: Option<&RunSummary>,
) -> Result<RunSummary> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let run_path = dir.join(RUN_FILE);
    let run_file = if run_path.is_file() {
        let mut old: RunFile = read_json(&run_path)?;
        if old.spec != *spec {
            if !old.spec.trains_as(spec, dir) {
                bail!(
                    "{} holds a different run (the grid or budget changed); move it away or \
                     use another --runs-dir",
                    run_path.display()
                );
            }
            // Only the evaluation protocol changed: the trained model stays valid.
            tracing::info!(run = %spec.key.dir_name(), "new evaluation protocol");
            old.spec.eval = spec.eval.clone();
            old.spec.variants = spec.variants.clone();
            write_json_atomic(&run_path, &old)?;
        }
        tracing::info!(run = %spec.key.dir_name(), "resuming");
        old
    } else {
        let f = RunFile {
            index,
            spec: spec.clone(),
            started: Provenance {
                command: command_line(),
                git_revision: git_revision(),
                unix: unix_now(),
            },
        };
        write_json_atomic(&run_path, &f)?;
        f
    };
    let compute_path = dir.join(COMPUTE_FILE);
    let mut compute: Compute = if compute_path.is_file() {
        read_json(&compute_path)?
    } else {
        Compute::default()
    };
    if let Some(old) = stale {
        // The earlier protocol's evaluation is replaced; its cost is kept apart.
        compute.superseded_eval = old.compute.superseded_eval.plus(old.compute.eval);
        compute.eval = StageCost::default();
    }
    let train_dir = dir.join("train");
    let (bundle, done) = match &spec.train {
        TrainSpec::Diffusion(_) | TrainSpec::Diffuser(_) => {
            (train_dir.join("bundle"), train_dir.join("summary.json"))
        }
        TrainSpec::Offline(_) => (train_dir.join("policy"), train_dir.join("summary.json")),
    };

    // Training (each trainer resumes from its own checkpoints).
    if !done.is_file() {
        let (t, c) = (Instant::now(), process_cpu_seconds());
        tracing::info!(run = %spec.key.dir_name(), "training");
        match &spec.train {
            TrainSpec::Diffusion(cfg) => {
                run_algorithm1(cfg).context("Algorithm 1")?;
            }
            TrainSpec::Diffuser(cfg) => {
                run_diffuser(cfg, RunOptions::default()).context("value-guided Diffuser")?;
            }
            TrainSpec::Offline(cfg) => {
                let source = offdyn_data::read_hdf5(&spec.source)
                    .with_context(|| format!("source dataset {}", spec.source.display()))?;
                let target = offdyn_data::read_hdf5(&spec.target)
                    .with_context(|| format!("target dataset {}", spec.target.display()))?;
                let s = train_offline(&train_dir, cfg, &source, &target, None)
                    .with_context(|| format!("offline training ({})", spec.key.method))?;
                if !s.complete {
                    bail!("offline training stopped before its last update");
                }
            }
        }
        compute.train.wall_s += t.elapsed().as_secs_f64();
        compute.train.cpu_s += cpu_since(c);
        compute.train.calls += 1;
        write_json_atomic(&compute_path, &compute)?;
    }

    // Evaluation through the planning service.
    let (t, c) = (Instant::now(), process_cpu_seconds());
    if matches!(spec.train, TrainSpec::Diffusion(_)) && spec.eval.dynamics_score_at_target {
        record_target_dynamics_score(&bundle, &done)
            .context("recording the target windows' median dynamics score")?;
    }
    tracing::info!(run = %spec.key.dir_name(), bundle = %bundle.display(), "evaluating");
    let mut outs = vec![(None, dir.join("eval"))];
    for &w in &spec.eval.extra_guidance {
        outs.push((Some(w), dir.join(guidance_eval_dir(w))));
    }
    let mut evals = evaluate(&bundle, spec, &outs)?;
    let extra: Vec<GuidanceEval> = evals
        .drain(1..)
        .zip(&spec.eval.extra_guidance)
        .map(|(e, &w)| GuidanceEval {
            guidance: w,
            eval_dir: PathBuf::from(guidance_eval_dir(w)),
            normalized_score: e.normalized_score,
            normalized_score_over_eval_seeds: e.normalized_score_over_seeds,
            episode_return: e.episode_return,
            episodes_completed: e.episodes.completed,
            episodes_failed: e.episodes.failed,
        })
        .collect();
    let eval = evals
        .pop()
        .ok_or_else(|| LabError::msg("evaluation returned no result"))?;
    compute.eval.wall_s += t.elapsed().as_secs_f64();
    compute.eval.cpu_s += cpu_since(c);
    compute.eval.calls += 1;
    write_json_atomic(&compute_path, &compute)?;

    let summary = RunSummary {
        grid: spec.grid.clone(),
        index,
        key: spec.key.clone(),
        budget: spec.budget,
        served_kind: eval.model.kind.clone(),
        bundle: bundle
            .strip_prefix(dir)
            .map_or_else(|_| bundle.clone(), Path::to_path_buf),
        eval: spec.eval.clone(),
        normalized_score: eval.normalized_score,
        normalized_score_over_eval_seeds: eval.normalized_score_over_seeds,
        episode_return: eval.episode_return,
        episodes_completed: eval.episodes.completed,
        episodes_failed: eval.episodes.failed,
        guidance: matches!(spec.train, TrainSpec::Diffusion(_))
            .then_some(eval.model.default_guidance),
        at_extra_guidance: extra,
        compute,
        command: command_line(),
        git_revision: git_revision(),
        started_revision: run_file.started.git_revision,
        finished_unix: unix_now(),
    };
    write_json_atomic(&dir.join(SUMMARY_FILE), &summary)?;
    Ok(summary)
}

fn cpu_since(start: Option<f64>) -> f64 {
    match (start, process_cpu_seconds()) {
        (Some(a), Some(b)) => (b - a).max(0.0),
        _ => f64::NAN,
    }
}
