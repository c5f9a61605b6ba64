//! Where each run of a grid stands (`offdyn experiment list`, the report's grid tables).

use std::path::Path;

use crate::error::Result;
use crate::grid::{Grid, RunKey, missing_data};
use crate::rundir::{
    ERROR_FILE, RUN_FILE, RunErrorFile, RunFile, RunSummary, SUMMARY_FILE, read_json,
};
use crate::spec::resolve;

/// Where a run stands.
#[derive(Debug, Clone, PartialEq)]
pub enum Status {
    /// `summary.json` exists, evaluated under the grid's current protocol.
    Done(Box<RunSummary>),
    /// `summary.json` exists but was evaluated under another protocol than the grid's current
    /// one: rerunning evaluates the trained model again (no training).
    NeedsEval(Box<RunSummary>),
    /// `summary.json` exists under another protocol, and `run.json`'s training config is not
    /// the grid's current one either: it cannot be re-evaluated as a run of this grid and is
    /// left as it is (move the directory away to rerun it).
    Outdated(Box<RunSummary>),
    /// Started (`run.json`) but not finished: rerunning resumes it.
    Interrupted,
    /// The last attempt failed with this error; rerunning retries it.
    Failed(String),
    /// Not started.
    Pending,
    /// A dataset is missing.
    NoData(String),
    /// Another process holds the run directory's lock (`pid N`): it is being run now.
    Running(String),
}

impl Status {
    /// A short label for tables.
    pub fn label(&self) -> String {
        match self {
            Status::Done(s) => format!(
                "done: score {:.1} +- {:.1} ({} episodes)",
                s.normalized_score.mean, s.normalized_score.std, s.normalized_score.n
            ),
            Status::NeedsEval(s) => format!(
                "needs eval: score {:.1} +- {:.1} over {} episodes under an earlier protocol; \
                 rerun evaluates it again without training",
                s.normalized_score.mean, s.normalized_score.std, s.normalized_score.n
            ),
            Status::Outdated(s) => format!(
                "outdated: score {:.1} +- {:.1} over {} episodes, trained and evaluated under an \
                 earlier config; move it away to rerun it",
                s.normalized_score.mean, s.normalized_score.std, s.normalized_score.n
            ),
            Status::Interrupted => "interrupted (rerun resumes it)".into(),
            Status::Failed(e) => format!("failed: {e}"),
            Status::Pending => "pending".into(),
            Status::NoData(m) => format!("no data: {m}"),
            Status::Running(holder) => format!("running ({holder})"),
        }
    }
}

/// The status of `key` in `runs_dir`.
pub fn status(grid: &Grid, key: &RunKey, runs_dir: &Path) -> Result<Status> {
    let dir = runs_dir.join(key.dir_name());
    if let Some(holder) = crate::lock::run_dir_holder(&dir) {
        return Ok(Status::Running(holder));
    }
    if dir.join(SUMMARY_FILE).is_file() {
        let s: RunSummary = read_json(&dir.join(SUMMARY_FILE))?;
        // A run trained under another config than the grid's (a changed preset, say) is
        // outdated even when its evaluation protocol is the current one.
        return Ok(if !same_training(grid, key, &dir)? {
            Status::Outdated(Box::new(s))
        } else if s.eval == grid.budget.eval_for(key.method) {
            Status::Done(Box::new(s))
        } else {
            Status::NeedsEval(Box::new(s))
        });
    }
    if let Some(m) = missing_data(grid, key)? {
        return Ok(Status::NoData(m));
    }
    if dir.join(ERROR_FILE).is_file() {
        let e: RunErrorFile = read_json(&dir.join(ERROR_FILE))?;
        return Ok(Status::Failed(e.error));
    }
    if dir.join(RUN_FILE).is_file() {
        return Ok(Status::Interrupted);
    }
    Ok(Status::Pending)
}

/// Whether `dir/run.json` holds the run the grid resolves for `key`, evaluation aside.
pub(crate) fn same_training(grid: &Grid, key: &RunKey, dir: &Path) -> Result<bool> {
    let path = dir.join(RUN_FILE);
    if !path.is_file() {
        return Ok(false);
    }
    let old: RunFile = read_json(&path)?;
    let spec = resolve(grid, key, dir)?;
    Ok(old.spec.trains_as(&spec, dir))
}
