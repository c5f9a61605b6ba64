//! The grids' status tables, and every run with its score, cost and revision.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use super::cells::W0;
use crate::error::Result;
use crate::grid::Grid;
use crate::scan::FoundRun;
use crate::status::{Status, status};

/// One section per grid: each index with its run and status.
pub(crate) fn grids(w: &mut String, grids: &[Grid], runs_dirs: &[&Path]) -> Result<()> {
    for g in grids {
        writeln!(
            w,
            "\n## Grid `{}` (budget `{}`)\n\n{}\n",
            g.name,
            g.budget.name(),
            g.about
        )?;
        writeln!(w, "| index | run | status |\n|---|---|---|")?;
        for (i, key) in g.runs()?.iter().enumerate() {
            // A grid's runs live in a runs directory itself or in <runs-dir>/<grid name>; the
            // first directory that holds the cell gives its status.
            let mut st = Status::Pending;
            for dir in runs_dirs {
                st = match status(g, key, dir)? {
                    Status::Pending => status(g, key, &dir.join(&g.name))?,
                    s => s,
                };
                if !matches!(st, Status::Pending) {
                    break;
                }
            }
            writeln!(
                w,
                "| {i} | {} | {} |",
                key.dir_name(),
                st.label().replace('|', "/")
            )?;
        }
    }

    Ok(())
}

/// The Runs section: every run found, and the commands that ran them.
pub(crate) fn runs(w: &mut String, runs: &[FoundRun]) -> Result<()> {
    writeln!(w, "\n## Runs\n")?;
    writeln!(
        w,
        "| run | budget | status | score | served as | train wall s / CPU s | eval wall s / CPU s | revision |"
    )?;
    writeln!(w, "|---|---|---|---|---|---|---|---|")?;
    for r in runs {
        let name = r.run.spec.key.dir_name();
        match &r.summary {
            Some(s) => writeln!(
                w,
                "| {name} | {} | done | {:.1} ± {:.1} (n={}){} | {} | {:.0} / {:.0} | {:.0} / {:.0} | {} |",
                s.budget.name(),
                s.normalized_score.mean,
                s.normalized_score.std,
                s.normalized_score.n,
                s.at_guidance(W0).map_or_else(String::new, |g| format!(
                    "; w=0: {:.1} ± {:.1} (n={})",
                    g.normalized_score.mean, g.normalized_score.std, g.normalized_score.n
                )),
                s.served_kind,
                s.compute.train.wall_s,
                s.compute.train.cpu_s,
                s.compute.eval.wall_s,
                s.compute.eval.cpu_s,
                if s.started_revision == s.git_revision {
                    format!("`{}`", short(&s.git_revision))
                } else {
                    format!(
                        "`{}` (finished at `{}`)",
                        short(&s.started_revision),
                        short(&s.git_revision)
                    )
                }
            )?,
            None => writeln!(
                w,
                "| {name} | {} | {} | - | - | - | - | `{}` |",
                r.run.spec.budget.name(),
                match &r.error {
                    Some(e) => format!("failed: {}", e.replace('|', "/").replace('\n', " ")),
                    None => "unfinished".into(),
                },
                short(&r.run.started.git_revision)
            )?,
        }
    }
    writeln!(
        w,
        "\nCommands (as recorded in each run's `run.json` and `summary.json`):\n"
    )?;
    let mut cmds: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for r in runs {
        let c = r
            .summary
            .as_ref()
            .map_or(&r.run.started.command, |s| &s.command);
        cmds.entry(c.clone())
            .or_default()
            .push(r.run.spec.key.dir_name());
    }
    for (c, v) in &cmds {
        writeln!(w, "- `{c}`: {} run(s)", v.len())?;
    }
    writeln!(
        w,
        "\nTraining seeds per run are in the run names (`seed<k>`); each run's full resolved \
         config is its `run.json`."
    )?;

    Ok(())
}

/// A revision as the report prints it: its first 12 characters.
pub(super) fn short(rev: &str) -> &str {
    rev.get(..12).unwrap_or(rev)
}
