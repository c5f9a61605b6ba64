//! `offdyn experiment`: the paper's experiment grids (`offdyn_lab`) on the command line.

use std::path::PathBuf;

use clap::{Args, Subcommand};
use offdyn_lab::sweep::{SweepOptions, sweep};
use offdyn_lab::{Grid, SUMMARY_FILE, run_index, status};

/// What `offdyn experiment --help` says about the command.
pub const ABOUT: &str = "Run the paper's experiments as a grid of runs (setting x method x seed) under a \
named budget. Every run trains its method, serves the result from an in-process planning server \
on a loopback port and evaluates it with the client's evaluation library, so every method goes \
through the same service and the same client. Finished runs are skipped; interrupted ones \
resume from their checkpoints; runs finished under an earlier evaluation protocol (episodes, \
seeds, step cap, the extra guidance weights) are evaluated again from their trained model, \
without training (`list` shows them as `needs eval`). The conditional planner (ours and its \
ablations) is evaluated at its bundle's configured guidance and again at w = 0. The `cpu` \
budget evaluates 3 seeds x 10 episodes, chosen from the measured eval cost (see the report's \
Protocol section). Build the report with `offdyn report`.";

/// `offdyn experiment ...`.
#[derive(Debug, Args)]
pub struct ExperimentArgs {
    #[command(subcommand)]
    command: ExperimentCommand,
}

#[derive(Debug, Subcommand)]
enum ExperimentCommand {
    /// Run every run of a grid in index order, one at a time; a run that cannot run (no data,
    /// unavailable method) or fails is reported and the grid goes on.
    Run(GridArgs),
    /// Run one index of a grid (the Kubernetes Indexed Job's entry point); exits non-zero
    /// when the run cannot run or fails.
    RunIndex(RunIndexArgs),
    /// Print every index of a grid with its run and status (done, needs eval, interrupted,
    /// failed, pending, no data, outdated).
    List(GridArgs),
    /// Figure 3: sweep the finished halfcheetah-total-mass runs of `ours` and `cql-ft` over
    /// total masses 3..14 kg through the planning service (optional; `offdyn report` picks
    /// up its points.json and sweep.png).
    Sweep(SweepOptions),
}

#[derive(Debug, Args)]
struct GridArgs {
    /// Grid file (JSON; see experiments/).
    #[arg(long, value_name = "FILE")]
    grid: PathBuf,
    /// Directory of the run directories [default: runs/experiments/<grid name>].
    #[arg(long, value_name = "DIR")]
    runs_dir: Option<PathBuf>,
}

#[derive(Debug, Args)]
struct RunIndexArgs {
    #[command(flatten)]
    grid: GridArgs,
    /// Index of the run (see `offdyn experiment list`).
    #[arg(long)]
    index: usize,
}

/// Run `offdyn experiment`.
pub fn run(a: ExperimentArgs) -> anyhow::Result<()> {
    match a.command {
        ExperimentCommand::Run(g) => {
            let (grid, dir) = open(&g)?;
            let runs = grid.runs()?;
            let (mut ok, mut not_run) = (0usize, 0usize);
            for (i, key) in runs.iter().enumerate() {
                eprintln!("[{i}/{}] {}", runs.len(), key.dir_name());
                match run_index(&grid, i, &dir) {
                    Ok(s) => {
                        ok += 1;
                        eprintln!(
                            "[{i}] done: normalized score {:.1} +- {:.1}, {:.0} s wall, {:.0} CPU-s",
                            s.normalized_score.mean,
                            s.normalized_score.std,
                            s.compute.wall_s(),
                            s.compute.cpu_s()
                        );
                    }
                    Err(e) => {
                        not_run += 1;
                        eprintln!("[{i}] not run: {e}");
                    }
                }
            }
            println!(
                "grid {}: {ok} of {} runs done, {not_run} not run; runs in {}",
                grid.name,
                runs.len(),
                dir.display()
            );
            Ok(())
        }
        ExperimentCommand::RunIndex(r) => {
            let (grid, dir) = open(&r.grid)?;
            let s = run_index(&grid, r.index, &dir)?;
            println!(
                "{}: normalized score {:.2} +- {:.2} over {} episodes; {:.0} s wall, {:.0} CPU-s; {}",
                s.key.dir_name(),
                s.normalized_score.mean,
                s.normalized_score.std,
                s.normalized_score.n,
                s.compute.wall_s(),
                s.compute.cpu_s(),
                dir.join(s.key.dir_name()).join(SUMMARY_FILE).display()
            );
            Ok(())
        }
        ExperimentCommand::Sweep(opts) => {
            let result = sweep(&opts)?;
            println!(
                "sweep: {} points into {} (points.json, sweep.png)",
                result.points.len(),
                opts.out_dir().display()
            );
            Ok(())
        }
        ExperimentCommand::List(g) => {
            let (grid, dir) = open(&g)?;
            println!(
                "grid {} (budget {}), runs in {}",
                grid.name,
                grid.budget.name(),
                dir.display()
            );
            for (i, key) in grid.runs()?.iter().enumerate() {
                println!(
                    "{i:4}  {:<60} {}",
                    key.dir_name(),
                    status(&grid, key, &dir)?.label()
                );
            }
            Ok(())
        }
    }
}

fn open(g: &GridArgs) -> anyhow::Result<(Grid, PathBuf)> {
    let grid = Grid::load(&g.grid)?;
    let dir = g
        .runs_dir
        .clone()
        .unwrap_or_else(|| grid.default_runs_dir());
    Ok((grid, dir))
}
