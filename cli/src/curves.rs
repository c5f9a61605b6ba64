//! `offdyn curves`: learning curves (`offdyn_lab::curves`) from snapshot curves and the runs
//! of scaled grids.

use std::path::PathBuf;

use clap::Args;

/// Flags of `offdyn curves`.
#[derive(Debug, Args)]
#[command(
    long_about = "Draw learning curves: normalized score against training CPU-seconds for each \
setting, one line per method (the mean over training seeds, bars of one standard error), with \
the target data's own score as a dashed line.\n\n\
Reads snapshot curves (OUT/<setting>/<method>/seed<k>/points.json written by \
scripts/curves/ours.sh: one long run evaluated after several update counts) and finished runs \
of experiment grids (--grid-runs, one directory per grid: each run is one point at its \
measured training CPU-seconds). Writes the page, <stem>/<setting>.png and <stem>/curves.json."
)]
pub struct CurvesArgs {
    /// Directory of snapshot curves (`<setting>/<method>/seed<k>/points.json`).
    #[arg(long, value_name = "DIR")]
    snapshots: Option<PathBuf>,
    /// Run directories of experiment grids, one per grid (repeatable).
    #[arg(long, value_name = "DIR")]
    grid_runs: Vec<PathBuf>,
    /// `table1.json` whose settings' `target_data` draw the reference line.
    #[arg(long, value_name = "FILE", default_value = "docs/results/table1.json")]
    table1: PathBuf,
    /// The page to write; PNGs and curves.json go to `<stem>/` beside it.
    #[arg(long, value_name = "FILE", default_value = "docs/results/curves.md")]
    out: PathBuf,
}

/// Run `offdyn curves`.
pub fn run(a: CurvesArgs) -> anyhow::Result<()> {
    offdyn_lab::curves::write(&offdyn_lab::curves::CurvesOptions {
        snapshots: a.snapshots,
        grid_runs: a.grid_runs,
        table1: a.table1,
        out: a.out,
    })?;
    Ok(())
}
