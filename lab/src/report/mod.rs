//! The results page (`docs/results.md`): Table 1, the Figure 2 ablation PNG, the Figure 3
//! interpolation PNG when a sweep exists, the discussion against the paper, provenance and
//! compute, built from run directories only. Every number in the page is read from a run's
//! files; nothing is typed by hand. One function per section, in page order.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use crate::error::{Context as _, Result};
use crate::grid::Grid;
use crate::method::Method;
use crate::scan::{FoundRun, scan, scan_all};

mod ablation;
mod cells;
mod compute;
mod discussion;
mod figure3;
mod page;
mod protocol;
mod runs;
mod table1;
#[cfg(test)]
mod tests;

use cells::Cells;

/// Builds the page into `out` (and its PNGs and `table1.json` into `<stem>/` beside it) from
/// the run directories under `runs_dirs` (a cell found in an earlier one supplies it:
/// [`scan_all`]), with a status table per grid of `grids`;
/// `datasets_dir` tells `no data` from `not run`. The run directories under `rerun_dir`, when
/// given, are cells of this page trained again (by later trainers): the Compute section sets
/// their training CPU against this page's; nothing else reads them. Returns the page.
pub fn build(
    runs_dirs: &[&Path],
    out: &Path,
    grids: &[Grid],
    datasets_dir: &Path,
    rerun_dir: Option<&Path>,
) -> Result<String> {
    if runs_dirs.is_empty() {
        return Err(crate::error::LabError::msg(
            "the report needs at least one runs directory",
        ));
    }
    let runs = scan_all(runs_dirs)?;
    let rerun = rerun_dir.map(scan).transpose()?;
    let fig_dir = page::fig_dir(out);
    std::fs::create_dir_all(&fig_dir)
        .with_context(|| format!("cannot create {}", fig_dir.display()))?;
    let cells = Cells::of(&runs);
    let settings = offdyn_envs::table1_names();

    let mut p = String::new();
    let w = &mut p;
    protocol::header(w, runs_dirs, &runs)?;
    protocol::protocol(w, &runs)?;
    let target_data = table1::table1(w, &runs, &settings, &cells, datasets_dir, &fig_dir)?;
    table1::against_the_claim(w, &settings, &cells, &target_data)?;
    discussion_section(w, &runs, &settings, &cells)?;
    ablation::ablation(w, &settings, &cells, &fig_dir)?;
    figure3::figure3(w, runs_dirs, &fig_dir)?;
    compute::compute(w, &runs, rerun.as_deref())?;
    runs::grids(w, grids, runs_dirs)?;
    runs::runs(w, &runs)?;

    offdyn_models::io::write_atomic(out, p.as_bytes())
        .with_context(|| format!("cannot write {}", out.display()))?;
    Ok(p)
}

/// Where the runs agree and disagree with the paper, and the method's training windows
/// against its target context (one run per setting).
fn discussion_section(
    w: &mut String,
    runs: &[FoundRun],
    settings: &[&str],
    c: &Cells,
) -> Result<()> {
    let (cells, cells_w0) = (&c.at_w, &c.w0);
    discussion::write(w, settings, cells, cells_w0)?;
    // The method's training windows against its target context, one run per setting.
    let mut ranges: BTreeMap<String, serde_json::Value> = BTreeMap::new();
    for r in runs {
        if let (Some(s), Some(cr)) = (&r.summary, &r.context_ranges)
            && s.key.method == Method::Ours
        {
            ranges
                .entry(s.key.setting.clone())
                .or_insert_with(|| cr.clone());
        }
    }
    writeln!(w)?;
    discussion::write_context_ranges(w, settings, &ranges)?;

    Ok(())
}
