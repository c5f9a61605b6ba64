//! offdyn's experiments: the paper's experiments as grids of runs (setting x method x seed)
//! under a named budget, each run trained, served by the planning service and evaluated by
//! the same client into one run directory; where every run stands; the learning curves; and
//! the results page.
//!
//! - [`grid`]: the grid file and its runs in index order; [`method`]: the method registry;
//!   [`budget`]: the named budgets (training configs and evaluation protocols);
//! - [`rundir`]: the run directory's files; [`run`]: running one run; [`status`]: where a run
//!   stands; [`lock`]: one writer per run directory;
//! - [`report`]: `docs/results.md`; [`curves`]: learning curves; [`sweep`]: Figure 3;
//! - [`datasets`]: collecting the datasets and the table of a data directory; [`variants`]: a
//!   user's variants file as grid settings and training envs.
//!
//! # Grid file (`experiments/<name>.json`)
//! ```json
//! { "name": "cpu-main", "about": "...", "budget": "cpu", "datasets_dir": "runs/datasets",
//!   "blocks": [ { "settings": ["hopper-leg-size"], "methods": ["ours", "bcq-ft"], "seeds": [0] } ] }
//! ```
//! Each block is a cross product `settings x methods x seeds`; the grid is the blocks'
//! runs, ordered by seed first (so seed 0 of everything comes before seed 1), then block,
//! setting and method, with duplicates dropped. A run's index is its position in that order.
//!
//! # Methods
//! `ours` (alias `r+ds+id`: Algorithm 1 with the context set r+ds+id), the ablations `r`,
//! `r+oh`, `r+ds`, `r+ds+ia` (the same trainer, another context set), and the baselines
//! `cql-ft`, `bcq-ft` (source pre-training, target fine-tuning) and `cql-dara`, `bcq-dara`
//! (joint training with DARA's reward correction), and the value-guided Diffuser baseline
//! `diffuser-source`, `diffuser-target`, `diffuser-ft` (trained on source, on target, or on
//! source then fine-tuned on target; `offdyn_models::diffuser`).
//!
//! # Run directory (`<runs-dir>/<setting>__<method>__seed<k>/`)
//! - `run.json`: the resolved [`rundir::RunSpec`] (a resumed run must present the same one) and who
//!   started it (command, revision);
//! - `train/`: the trainer's own run directory (checkpoints, logs, plots; `train/bundle/` for
//!   a diffusion planner or a Diffuser, `train/policy/` for a CQL/BCQ policy: what the server
//!   loads);
//! - `eval/`: the client's `episodes.jsonl` and `summary.json` at the bundle's configured
//!   guidance; `eval-w<w>/` the same at each of [`EvalSpec::extra_guidance`] (the conditional
//!   planner only: `eval-w0/` is plain unconditional sampling, w = 0);
//! - `compute.json`: wall-clock and CPU seconds of every finished stage call;
//! - `summary.json`: the [`RunSummary`], written last: its presence means the run is done,
//!   under the evaluation protocol it records (`eval`). When the grid's protocol has changed
//!   since ([`BudgetName::eval_for`]), the run *needs eval*: `run`/`run-index` evaluate its
//!   trained model again under the new protocol (no training), keep the training compute and
//!   replace the summary; a run done under the current protocol is left byte-identical;
//! - `error.json`: the last failure, if any (removed when the run later succeeds).
//!
//! Datasets: `<datasets_dir>/<base>-medium-expert.hdf5` (source) and
//! `<datasets_dir>/<setting>-target.hdf5` (target). A run whose datasets are missing is
//! reported as such and skipped; the grid goes on.

pub mod budget;
pub mod curves;
pub mod datasets;
pub mod error;
pub mod grid;
pub mod lock;
pub mod method;
pub mod provenance;
pub mod report;
pub mod run;
pub mod rundir;
pub mod status;
pub mod sweep;
pub mod variants;

mod scan;
mod spec;

pub use budget::{BudgetName, EvalSpec};
pub use error::{LabError, Result};
pub use grid::{Block, Grid, RunKey};
pub use method::{Method, Trainer};
pub use run::{RunError, run_index};
pub use rundir::{RunSummary, SUMMARY_FILE};
pub use status::{Status, status};
