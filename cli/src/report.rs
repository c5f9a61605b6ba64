//! `offdyn report`: the results page (`offdyn_lab::report`) from run directories.

use std::path::PathBuf;

use clap::Args;
use offdyn_lab::Grid;

/// What `offdyn report --help` says about the command.
pub const ABOUT: &str = "Build the results page from run directories written by `offdyn experiment`: \
Table 1 (mean ± std normalized score per setting and method, the average row), the Figure 2 \
context ablation (PNG beside the page), the Figure 3 mass interpolation (PNG, when a sweep's \
points.json and sweep.png are found under the runs directory), the command, budget, seeds and \
revision of every run, and CPU-hours per method. Cells without a finished run say `not run`.";

/// Flags of `offdyn report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// Directory of the run directories (searched two levels deep for run.json). Given more
    /// than once, a cell (budget, setting, method, training seed) is read from the first
    /// directory that holds it and left out of the later ones: put cells trained again first.
    #[arg(long, value_name = "DIR", required = true)]
    runs_dir: Vec<PathBuf>,
    /// The page to write; its PNGs go to `<stem>/` beside it (docs/results/ for docs/results.md).
    #[arg(long, value_name = "FILE", default_value = "docs/results.md")]
    out: PathBuf,
    /// Grid files whose runs should be listed with their status (pending ones included).
    #[arg(long, value_name = "FILE")]
    grid: Vec<PathBuf>,
    /// Dataset directory, to tell `no data` from `not run` in the table.
    #[arg(long, value_name = "DIR", default_value = "runs/datasets")]
    datasets_dir: PathBuf,
    /// Runs directory of some of the page's cells trained again (by later revisions of the
    /// trainers, the same budget): the Compute section sets their training CPU against the
    /// page's. Only their cost is read.
    #[arg(long, value_name = "DIR")]
    rerun_dir: Option<PathBuf>,
}

/// Run `offdyn report`.
pub fn run(a: ReportArgs) -> anyhow::Result<()> {
    let grids = a
        .grid
        .iter()
        .map(|g| Grid::load(g))
        .collect::<offdyn_lab::Result<Vec<_>>>()?;
    let runs_dirs: Vec<&std::path::Path> = a.runs_dir.iter().map(PathBuf::as_path).collect();
    let page = offdyn_lab::report::build(
        &runs_dirs,
        &a.out,
        &grids,
        &a.datasets_dir,
        a.rerun_dir.as_deref(),
    )?;
    println!("wrote {} ({} bytes)", a.out.display(), page.len());
    Ok(())
}
