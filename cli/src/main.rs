//! The offdyn command line: the offline pipeline (collect, train, evaluate, report), and the
//! experiment grids of the paper (`experiment`) with their results page (`report`).
//!
//! Argument definitions and dispatch: every subcommand parses its flags, calls the library
//! (`offdyn-lab` for the experiments, datasets, curves and report; `offdyn-agents` and
//! `offdyn-models` for training) and prints what it returned. Add a subcommand as a variant of
//! [`Command`] plus a `run_*` function in its own module.

mod data_cmds;
mod experiment;
mod report;
mod sac_cmds;
mod train_cmds;

use clap::{Parser, Subcommand};

/// offdyn: off-dynamics conditional diffusion planners, offline pipeline.
#[derive(Debug, Parser)]
#[command(name = "offdyn", version, about, long_about = None)]
struct Cli {
    /// Log filter (tracing `EnvFilter` syntax), e.g. `info` or `offdyn_agents=debug`.
    #[arg(long, global = true, env = "OFFDYN_LOG", default_value = "info")]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Train a SAC behaviour policy online in a source environment (resumable).
    TrainSac(sac_cmds::TrainSacArgs),
    /// Pick the medium and expert snapshots of a SAC run and write them under policies/.
    PickPolicies(sac_cmds::PickArgs),
    /// Evaluate a committed policy in any variant (deterministic actions).
    EvalPolicy(sac_cmds::EvalArgs),
    /// Collect offline datasets with the committed behaviour policies.
    Collect(data_cmds::CollectArgs),
    /// Print a table of every dataset under a data directory: returns and the normalized score
    /// over its complete episodes (ended by a fall or the time limit), the behaviour policy's
    /// own score; the run a dataset's size cut off is left out.
    Datasets(data_cmds::DatasetsArgs),
    /// Train the conditional diffusion planner of one setting (Algorithm 1), resumable.
    #[command(long_about = train_cmds::TRAIN_ABOUT)]
    Train(train_cmds::TrainArgs),
    /// Train the value-guided Diffuser baseline on source, target, or source then target (resumable).
    #[command(long_about = train_cmds::TRAIN_DIFFUSER_ABOUT)]
    TrainDiffuser(train_cmds::TrainDiffuserArgs),
    /// Run the paper's experiment grids (setting x method x seed): train, serve, evaluate.
    #[command(long_about = experiment::ABOUT)]
    Experiment(experiment::ExperimentArgs),
    /// Build docs/results.md (Table 1, Figure 2, Figure 3, compute) from run directories.
    #[command(long_about = report::ABOUT)]
    Report(report::ReportArgs),
    /// Draw learning curves (normalized score against training CPU-seconds) from snapshot
    /// curves and the runs of scaled grids.
    #[command(
        long_about = "Draw learning curves: normalized score against training CPU-seconds for each \
setting, one line per method (the mean over training seeds, bars of one standard error), with \
the target data's own score as a dashed line.\n\n\
Reads snapshot curves (OUT/<setting>/<method>/seed<k>/points.json written by \
scripts/curves/ours.sh: one long run evaluated after several update counts) and finished runs \
of experiment grids (--grid-runs, one directory per grid: each run is one point at its \
measured training CPU-seconds). Writes the page, <stem>/<setting>.png and <stem>/curves.json."
    )]
    Curves(offdyn_lab::curves::CurvesOptions),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_new(&cli.log)?)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    // Training and evaluation loops allocate and free the same large buffers every step.
    offdyn_models::train::keep_freed_memory();
    match cli.command {
        Command::TrainSac(a) => sac_cmds::run_train(a),
        Command::PickPolicies(a) => sac_cmds::run_pick(a),
        Command::EvalPolicy(a) => sac_cmds::run_eval(a),
        Command::Collect(a) => data_cmds::run_collect(a),
        Command::Datasets(a) => data_cmds::run_datasets(a),
        Command::Train(a) => train_cmds::run_train(a),
        Command::TrainDiffuser(a) => train_cmds::run_diffuser_train(a),
        Command::Experiment(a) => experiment::run(a),
        Command::Report(a) => report::run(a),
        Command::Curves(o) => Ok(offdyn_lab::curves::write(&o)?),
    }
}
