//! The run directories under a runs directory, as the report and the learning curves read
//! them.

use std::path::{Path, PathBuf};

use crate::error::{Context as _, Result};
use crate::rundir::{
    ERROR_FILE, RUN_FILE, RunErrorFile, RunFile, RunSummary, SUMMARY_FILE, read_json,
};

/// A run directory found under the runs directory.
#[derive(Debug, Clone)]
pub struct FoundRun {
    /// `run.json`.
    pub run: RunFile,
    /// `summary.json`, when finished.
    pub summary: Option<RunSummary>,
    /// `error.json`, when the last attempt failed.
    pub error: Option<String>,
    /// `context_ranges` of `train/summary.json` (conditional planner runs): quantiles of each
    /// context entry over the source and target training windows.
    pub context_ranges: Option<serde_json::Value>,
}

/// Every run directory (holding `run.json`) at depth 1 or 2 under `root`, sorted by path.
pub fn scan(root: &Path) -> Result<Vec<FoundRun>> {
    let mut dirs = Vec::new();
    let read = |d: &Path| -> Result<Vec<PathBuf>> {
        let mut v = Vec::new();
        for e in std::fs::read_dir(d).with_context(|| format!("cannot list {}", d.display()))? {
            let p = e?.path();
            if p.is_dir() {
                v.push(p);
            }
        }
        Ok(v)
    };
    for d in read(root)? {
        if d.join(RUN_FILE).is_file() {
            dirs.push(d);
        } else {
            dirs.extend(read(&d)?.into_iter().filter(|c| c.join(RUN_FILE).is_file()));
        }
    }
    dirs.sort();
    dirs.into_iter()
        .map(|dir| {
            let run: RunFile = read_json(&dir.join(RUN_FILE))?;
            let summary = if dir.join(SUMMARY_FILE).is_file() {
                Some(read_json(&dir.join(SUMMARY_FILE))?)
            } else {
                None
            };
            let error = if summary.is_none() && dir.join(ERROR_FILE).is_file() {
                Some(read_json::<RunErrorFile>(&dir.join(ERROR_FILE))?.error)
            } else {
                None
            };
            let train_summary = dir.join("train").join("summary.json");
            let context_ranges = if train_summary.is_file() {
                read_json::<serde_json::Value>(&train_summary)?
                    .get("context_ranges")
                    .cloned()
            } else {
                None
            };
            Ok(FoundRun {
                run,
                summary,
                error,
                context_ranges,
            })
        })
        .collect()
}

/// The runs of several runs directories, in the order given: [`scan`] of each, where a cell
/// (budget, setting, method, seed) that an earlier directory holds is left out of the later
/// ones, so a directory of cells trained again comes first and supplies them. Within one
/// directory nothing is left out.
pub fn scan_all(roots: &[&Path]) -> Result<Vec<FoundRun>> {
    let mut seen = std::collections::HashSet::new();
    let mut all = Vec::new();
    for root in roots {
        let runs = scan(root)?;
        let cell = |r: &FoundRun| (r.run.spec.budget.name(), r.run.spec.key.dir_name());
        let here: std::collections::HashSet<_> = runs.iter().map(cell).collect();
        all.extend(runs.into_iter().filter(|r| !seen.contains(&cell(r))));
        seen.extend(here);
    }
    Ok(all)
}

/// The first sweep (`points.json` beside `sweep.png`) at depth 0 to 2 under `root`.
pub(crate) fn find_sweep(root: &Path) -> Result<Option<(PathBuf, PathBuf)>> {
    let mut stack = vec![(root.to_path_buf(), 0)];
    while let Some((d, depth)) = stack.pop() {
        let (p, png) = (d.join("points.json"), d.join("sweep.png"));
        if p.is_file() && png.is_file() {
            return Ok(Some((p, png)));
        }
        if depth < 2 {
            for e in
                std::fs::read_dir(&d).with_context(|| format!("cannot list {}", d.display()))?
            {
                let path = e?.path();
                if path.is_dir() {
                    stack.push((path, depth + 1));
                }
            }
        }
    }
    Ok(None)
}
