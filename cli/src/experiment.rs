//! `offdyn experiment`: the paper's experiments as a grid of runs (setting x method x seed)
//! under a named budget, each run trained, served by the planning service and evaluated by
//! the same client, into one run directory.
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
//! - `run.json`: the resolved [`RunSpec`] (a resumed run must present the same one) and who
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

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context as _, anyhow, bail};
use clap::{Args, Subcommand};
use offdyn_agents::offline::{Algo, Mode, OfflineConfig, train_offline};
use offdyn_client::stats::Summary;
use offdyn_client::{ConnectOptions, EvalConfig, EvalSummary, Pool, prepare, run_eval};
use offdyn_models::diffuser::{DiffuserMode, DiffuserTrainConfig, run_diffuser};
use offdyn_models::train::{RunOptions, TrainConfig, run_algorithm1};
use offdyn_models::{ContextSet, Preset};
use offdyn_server::{ModelSource, RunningServer, ServerConfig};
use serde::{Deserialize, Serialize};

use crate::util::{command_line, git_revision};

// ---------------------------------------------------------------------------------------------
// Methods and budgets.

/// A method of Table 1 or of the Figure 2 ablation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Method {
    /// The paper's method: Algorithm 1 with contexts r+ds+id.
    #[serde(rename = "ours", alias = "r+ds+id")]
    Ours,
    /// Ablation: return context only.
    #[serde(rename = "r")]
    R,
    /// Ablation: return + one-hot source/target label.
    #[serde(rename = "r+oh")]
    ROh,
    /// Ablation: return + dynamics score.
    #[serde(rename = "r+ds")]
    RDs,
    /// Ablation: return + dynamics score, inverse action applied after sampling.
    #[serde(rename = "r+ds+ia")]
    RDsIa,
    /// CQL, source pre-training then target fine-tuning.
    #[serde(rename = "cql-ft")]
    CqlFt,
    /// BCQ, source pre-training then target fine-tuning.
    #[serde(rename = "bcq-ft")]
    BcqFt,
    /// CQL on source ∪ target with DARA's reward correction.
    #[serde(rename = "cql-dara")]
    CqlDara,
    /// BCQ on source ∪ target with DARA's reward correction.
    #[serde(rename = "bcq-dara")]
    BcqDara,
    /// Value-guided Diffuser on source only.
    #[serde(rename = "diffuser-source")]
    DiffuserSource,
    /// Value-guided Diffuser on target only.
    #[serde(rename = "diffuser-target")]
    DiffuserTarget,
    /// Value-guided Diffuser, source pre-training then target fine-tuning.
    #[serde(rename = "diffuser-ft")]
    DiffuserFt,
    /// Behaviour cloning on the target data (a reference row: it imitates the policy that
    /// collected the target data).
    #[serde(rename = "bc-target")]
    BcTarget,
    /// Behaviour cloning on source ∪ target (batches half target, as the planner's).
    #[serde(rename = "bc-all")]
    BcAll,
}

/// What trains a method.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Trainer {
    /// Algorithm 1 with this context set.
    Diffusion(ContextSet),
    /// An offline baseline.
    Offline(Algo, Mode),
    /// The value-guided Diffuser baseline.
    Diffuser(DiffuserMode),
}

impl Method {
    /// The name used in grids, run directories and reports.
    pub fn name(self) -> &'static str {
        match self {
            Method::Ours => "ours",
            Method::R => "r",
            Method::ROh => "r+oh",
            Method::RDs => "r+ds",
            Method::RDsIa => "r+ds+ia",
            Method::CqlFt => "cql-ft",
            Method::BcqFt => "bcq-ft",
            Method::CqlDara => "cql-dara",
            Method::BcqDara => "bcq-dara",
            Method::DiffuserSource => "diffuser-source",
            Method::DiffuserTarget => "diffuser-target",
            Method::DiffuserFt => "diffuser-ft",
            Method::BcTarget => "bc-target",
            Method::BcAll => "bc-all",
        }
    }

    /// How the method is trained.
    pub fn trainer(self) -> Trainer {
        match self {
            Method::Ours => Trainer::Diffusion(ContextSet::RDsId),
            Method::R => Trainer::Diffusion(ContextSet::R),
            Method::ROh => Trainer::Diffusion(ContextSet::ROh),
            Method::RDs => Trainer::Diffusion(ContextSet::RDs),
            Method::RDsIa => Trainer::Diffusion(ContextSet::RDsIa),
            Method::CqlFt => Trainer::Offline(Algo::Cql, Mode::Finetune),
            Method::BcqFt => Trainer::Offline(Algo::Bcq, Mode::Finetune),
            Method::CqlDara => Trainer::Offline(Algo::Cql, Mode::Joint),
            Method::BcqDara => Trainer::Offline(Algo::Bcq, Mode::Joint),
            Method::DiffuserSource => Trainer::Diffuser(DiffuserMode::Source),
            Method::DiffuserTarget => Trainer::Diffuser(DiffuserMode::Target),
            Method::DiffuserFt => Trainer::Diffuser(DiffuserMode::Finetune),
            Method::BcTarget => Trainer::Offline(Algo::Bc, Mode::Target),
            Method::BcAll => Trainer::Offline(Algo::Bc, Mode::Union),
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A named budget: training steps and evaluation size.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BudgetName {
    /// Seconds per run; for tests only (episodes are cut short, scores mean nothing).
    Tiny,
    /// About 3-5 minutes per run on one core of this machine (release build).
    Cpu,
    /// The paper's step counts and 300 evaluation episodes per seed.
    Paper,
}

impl BudgetName {
    /// `tiny`, `cpu` or `paper`.
    pub fn name(self) -> &'static str {
        match self {
            BudgetName::Tiny => "tiny",
            BudgetName::Cpu => "cpu",
            BudgetName::Paper => "paper",
        }
    }
}

/// The evaluation protocol of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalSpec {
    /// Evaluation seeds (each runs `episodes_per_seed` episodes).
    pub seeds: Vec<u64>,
    /// Episodes per evaluation seed.
    pub episodes_per_seed: usize,
    /// Episodes run at once (the server batches their plans).
    pub concurrency: usize,
    /// Episode step cap (1000 = the env's own limit).
    pub max_steps: usize,
    /// Guidance weights the conditional planner is evaluated at as well, besides its bundle's
    /// configured one (same seeds and episodes; results in [`RunSummary::at_extra_guidance`]).
    /// Empty for every other method (and absent from files written before it existed).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub extra_guidance: Vec<f32>,
}

/// Guidance weights the conditional planner (the method and its ablations) is evaluated at
/// next to its configured w: w = 0, plain unconditional sampling, the measure of what the
/// conditioning adds (docs/recipe.md: within about one standard error of w = 0.9 on the
/// headline settings).
pub const EXTRA_GUIDANCE: [f32; 1] = [0.0];

impl BudgetName {
    /// The evaluation protocol of this budget.
    pub fn eval(self) -> EvalSpec {
        match self {
            BudgetName::Tiny => EvalSpec {
                seeds: vec![0],
                episodes_per_seed: 1,
                concurrency: 1,
                max_steps: 5,
                extra_guidance: Vec::new(),
            },
            // Eval cost, measured when the count was 3 seeds x 4 = 12 episodes in the real run
            // directories (runs/experiments/cpu-main, 42 runs at 3 x 2 = 6 episodes, release
            // binary, CPU-s from each summary's `compute`): BCQ, the dearest model-free
            // baseline, spends 2.9-3.0 eval CPU-s per 1000-step halfcheetah episode (it ranks
            // 100 candidates per step) against 100-117 CPU-s of training, so 12 episodes keep
            // its eval at about 23-26% of the run (15 would be 28-31%); the method spends
            // 1.3-1.6 CPU-s per halfcheetah episode against 166-171 CPU-s of training, so 12
            // episodes at each of its two w's are about 17%; CQL 0.05-0.14 CPU-s per episode
            // (about 1%); hopper and walker2d episodes often end early at this budget. The
            // value-guided Diffuser is the exception: 11-15 CPU-s per episode against 54-79
            // CPU-s of training (a cpu-budget probe run at revision 7c8ffff), already more than its training
            // at 6 episodes. The report's Protocol section prints these costs from the runs.
            // 30 episodes (3 seeds x 10): a 12-episode cell carried about +-4 points of
            // standard error (episode std about 15), too coarse to rank the methods; at 30
            // the method's evaluation is still well under its training CPU.
            BudgetName::Cpu => EvalSpec {
                seeds: vec![0, 1, 2],
                episodes_per_seed: 10,
                // As when the costs above were measured.
                concurrency: 6,
                max_steps: offdyn_envs::MAX_EPISODE_STEPS,
                extra_guidance: Vec::new(),
            },
            BudgetName::Paper => EvalSpec {
                seeds: vec![0, 1, 2],
                episodes_per_seed: 300,
                concurrency: 32,
                max_steps: offdyn_envs::MAX_EPISODE_STEPS,
                extra_guidance: Vec::new(),
            },
        }
    }

    /// The evaluation protocol of `method` under this budget: [`BudgetName::eval`], and for
    /// the conditional planner (the method and its ablations) also [`EXTRA_GUIDANCE`].
    pub fn eval_for(self, method: Method) -> EvalSpec {
        let mut e = self.eval();
        if matches!(method.trainer(), Trainer::Diffusion(_)) {
            e.extra_guidance = EXTRA_GUIDANCE.to_vec();
        }
        e
    }

    /// Algorithm 1's config for `setting` with `context_set` under this budget.
    pub fn diffusion_config(
        self,
        setting: &str,
        context_set: ContextSet,
        seed: u64,
        source: &Path,
        target: &Path,
        run_dir: &Path,
    ) -> TrainConfig {
        let preset = match self {
            BudgetName::Tiny => Preset::Tiny,
            BudgetName::Cpu => Preset::Cpu,
            BudgetName::Paper => Preset::Paper,
        };
        let mut cfg = TrainConfig::new(
            setting,
            source.to_path_buf(),
            target.to_path_buf(),
            run_dir.to_path_buf(),
            preset,
        );
        // The cpu budget is the cpu preset's recipe as it stands (TrainConfig::new).
        cfg.context_set = context_set;
        cfg.seed = seed;
        cfg
    }

    /// The value-guided Diffuser's config for `setting` under this budget: the preset's
    /// defaults (`paper`: Diffuser's hyperparameters, 10,000 fine-tuning updates, 64
    /// candidates), with the `cpu` budget's step counts ([`CPU_DIFFUSER_STEPS`]).
    pub fn diffuser_config(
        self,
        setting: &str,
        mode: DiffuserMode,
        seed: u64,
        source: &Path,
        target: &Path,
        run_dir: &Path,
    ) -> DiffuserTrainConfig {
        let preset = match self {
            BudgetName::Tiny => Preset::Tiny,
            BudgetName::Cpu => Preset::Cpu,
            BudgetName::Paper => Preset::Paper,
        };
        let mut cfg = DiffuserTrainConfig::new(
            setting,
            mode,
            Some(source.to_path_buf()),
            Some(target.to_path_buf()),
            run_dir.to_path_buf(),
            preset,
        );
        cfg.seed = seed;
        if self == BudgetName::Cpu {
            let (den, val, ft_den, ft_val) = CPU_DIFFUSER_STEPS;
            cfg.denoiser.steps = den;
            cfg.denoiser.ema_start = den / 4;
            cfg.value.steps = val;
            cfg.denoiser.finetune_steps = ft_den;
            cfg.value.finetune_steps = ft_val;
            cfg.guide.candidates = CPU_DIFFUSER_CANDIDATES;
        }
        cfg
    }

    /// The offline baseline's config for `setting` under this budget.
    pub fn offline_config(self, algo: Algo, mode: Mode, setting: &str, seed: u64) -> OfflineConfig {
        match self {
            BudgetName::Paper => OfflineConfig::paper(algo, mode, setting, seed),
            BudgetName::Cpu => {
                let mut c = OfflineConfig::cpu(algo, mode, setting, seed);
                let (updates, finetune) = match algo {
                    Algo::Cql => CPU_CQL_UPDATES,
                    Algo::Bcq => CPU_BCQ_UPDATES,
                    Algo::Bc => CPU_BC_UPDATES,
                };
                c.updates = updates;
                c.finetune_updates = finetune;
                c.dara.steps = CPU_DARA_STEPS;
                c.log_every = 100;
                c.checkpoint_every = 250;
                c
            }
            BudgetName::Tiny => {
                let mut c = OfflineConfig::cpu(algo, mode, setting, seed);
                c.updates = 4;
                c.finetune_updates = 3;
                c.dara.steps = 5;
                c.log_every = 2;
                c.checkpoint_every = 2;
                c
            }
        }
    }
}

// The `cpu` budget, sized from measured speeds (release build, RAYON_NUM_THREADS=1, nice 5,
// on this 2-core machine while other jobs ran; `log.jsonl` / `metrics.jsonl` of probe runs):
// denoiser 21 ms/update on halfcheetah (horizon 4) and 48 ms/update on hopper (horizon 16);
// classifier + inverse model 3,000 steps each in about 6 s; CQL 2.5 updates/s; BCQ about
// 19 updates/s on one dataset and 10-13 in joint batches; DARA's classifiers 2,000 steps in
// 7.6 s. So one run trains for about 2-4 minutes, plus its evaluation.

/// `cpu` budget: CQL updates (pre-training or joint, fine-tuning).
pub const CPU_CQL_UPDATES: (u64, u64) = (400, 100);
/// `cpu` budget: BCQ updates (pre-training or joint, fine-tuning).
pub const CPU_BCQ_UPDATES: (u64, u64) = (2_000, 500);
/// `cpu` budget: behaviour-cloning updates (batch 256; about 1 ms each, so the budget is
/// set by convergence of the loss, not by time).
pub const CPU_BC_UPDATES: (u64, u64) = (20_000, 0);
/// `cpu` budget: DARA classifier steps.
pub const CPU_DARA_STEPS: u64 = 2_000;
/// `cpu` budget of the value-guided Diffuser: denoiser and value-model (pre-)training
/// updates, then their target fine-tuning updates (`diffuser-ft` only).
pub const CPU_DIFFUSER_STEPS: (usize, usize, usize, usize) = (4_000, 2_000, 1_000, 500);
/// `cpu` budget of the value-guided Diffuser: candidate plans per decision (Diffuser: 64; each
/// candidate is a guided plan with a value-gradient pass per reverse step, so 64 would multiply
/// the evaluation, already the dearest of the grid, about sixteenfold).
pub const CPU_DIFFUSER_CANDIDATES: usize = 4;

// ---------------------------------------------------------------------------------------------
// The grid.

fn default_datasets_dir() -> PathBuf {
    PathBuf::from("runs/datasets")
}

/// One cross product of the grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Block {
    /// Table 1 settings (names of `envs/variants.json`).
    pub settings: Vec<String>,
    /// Methods.
    pub methods: Vec<Method>,
    /// Training seeds.
    pub seeds: Vec<u64>,
}

/// A grid file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Grid {
    /// Name (default run directory: `runs/experiments/<name>`).
    pub name: String,
    /// What the grid is for.
    #[serde(default)]
    pub about: String,
    /// Budget of every run.
    pub budget: BudgetName,
    /// Multiplier of the budget's training updates (the denoiser's, the offline baselines'
    /// pre-training and fine-tuning, the value-guided Diffuser's), e.g. 0.25 or 3: one point of
    /// a learning curve per grid. The classifier, inverse model and DARA keep the budget's
    /// counts. Absent: 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale: Option<f64>,
    /// Where the datasets are (relative to the working directory).
    #[serde(default = "default_datasets_dir")]
    pub datasets_dir: PathBuf,
    /// The cross products.
    pub blocks: Vec<Block>,
}

/// One run of a grid.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunKey {
    /// Table 1 setting.
    pub setting: String,
    /// Method.
    pub method: Method,
    /// Training seed.
    pub seed: u64,
}

impl RunKey {
    /// The run directory's name: `<setting>__<method>__seed<k>`.
    pub fn dir_name(&self) -> String {
        format!("{}__{}__seed{}", self.setting, self.method, self.seed)
    }
}

impl Grid {
    /// Reads and validates a grid file.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read grid {}", path.display()))?;
        let grid: Grid = serde_json::from_str(&text)
            .with_context(|| format!("grid {}: invalid", path.display()))?;
        grid.runs()
            .with_context(|| format!("grid {}", path.display()))?;
        Ok(grid)
    }

    /// Every run, in index order (seed first, then block, setting, method; no duplicates).
    pub fn runs(&self) -> anyhow::Result<Vec<RunKey>> {
        if self.name.is_empty()
            || !self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
        {
            bail!(
                "name {:?}: use letters, digits, '-', '_', '.' (it names a directory)",
                self.name
            );
        }
        if let Some(x) = self.scale
            && !(x.is_finite() && x > 0.0)
        {
            bail!("scale must be a positive number, got {x}");
        }
        if self.blocks.is_empty() {
            bail!("blocks: give at least one block");
        }
        let valid = offdyn_envs::table1_names();
        let mut keyed = Vec::new();
        for (b, block) in self.blocks.iter().enumerate() {
            if block.settings.is_empty() || block.methods.is_empty() || block.seeds.is_empty() {
                bail!("blocks[{b}]: settings, methods and seeds must each be non-empty");
            }
            for s in &block.settings {
                if !valid.contains(&s.as_str()) {
                    bail!(
                        "blocks[{b}].settings: unknown setting {s:?}; the Table 1 settings are {}",
                        valid.join(", ")
                    );
                }
            }
            for &seed in &block.seeds {
                for (si, s) in block.settings.iter().enumerate() {
                    for (mi, &m) in block.methods.iter().enumerate() {
                        keyed.push((
                            (seed, b, si, mi),
                            RunKey {
                                setting: s.clone(),
                                method: m,
                                seed,
                            },
                        ));
                    }
                }
            }
        }
        keyed.sort_by_key(|(k, _)| *k);
        let mut seen = BTreeSet::new();
        Ok(keyed
            .into_iter()
            .map(|(_, r)| r)
            .filter(|r| seen.insert(r.dir_name()))
            .collect())
    }

    /// The source and target dataset paths of `setting`.
    pub fn datasets(&self, setting: &str) -> anyhow::Result<(PathBuf, PathBuf)> {
        let v = offdyn_envs::variant(setting)?;
        Ok((
            self.datasets_dir
                .join(format!("{}-medium-expert.hdf5", v.kind.name())),
            self.datasets_dir.join(format!("{setting}-target.hdf5")),
        ))
    }

    /// The default run directory: `runs/experiments/<name>`.
    pub fn default_runs_dir(&self) -> PathBuf {
        PathBuf::from("runs/experiments").join(&self.name)
    }
}

// ---------------------------------------------------------------------------------------------
// Run files.

/// What a run trains, as resolved from its grid and budget.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "trainer", content = "config")]
pub enum TrainSpec {
    /// Algorithm 1.
    Diffusion(Box<TrainConfig>),
    /// An offline baseline.
    Offline(Box<OfflineConfig>),
    /// The value-guided Diffuser.
    Diffuser(Box<DiffuserTrainConfig>),
}

/// The resolved definition of one run (`run.json`'s `spec`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSpec {
    /// Grid name.
    pub grid: String,
    /// Setting, method, seed.
    pub key: RunKey,
    /// Budget.
    pub budget: BudgetName,
    /// Source dataset.
    pub source: PathBuf,
    /// Target dataset.
    pub target: PathBuf,
    /// Training.
    pub train: TrainSpec,
    /// Evaluation.
    pub eval: EvalSpec,
}

impl RunSpec {
    /// Whether `self` and `other` train the same model: equal but for the evaluation protocol
    /// and the run directory's location (an archived copy of a run is still that run).
    pub fn same_training_as(&self, other: &RunSpec) -> bool {
        let mut a = self.clone();
        a.eval = other.eval.clone();
        match (&mut a.train, &other.train) {
            (TrainSpec::Diffusion(x), TrainSpec::Diffusion(y)) => x.run_dir = y.run_dir.clone(),
            (TrainSpec::Diffuser(x), TrainSpec::Diffuser(y)) => x.run_dir = y.run_dir.clone(),
            _ => {}
        }
        a == *other
    }
}

/// Who started a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// The command line.
    pub command: String,
    /// `git rev-parse HEAD`.
    pub git_revision: String,
    /// Seconds since the Unix epoch.
    pub unix: u64,
}

/// `run.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunFile {
    /// Index in the grid when it was started.
    pub index: usize,
    /// The definition (a resumed run must match it).
    pub spec: RunSpec,
    /// The first start.
    pub started: Provenance,
}

/// Wall-clock and CPU seconds of one stage, over its finished calls.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StageCost {
    /// Wall-clock seconds.
    pub wall_s: f64,
    /// CPU seconds of the process (user + system, all threads, in-process server included).
    pub cpu_s: f64,
    /// Calls that finished the stage or part of it.
    pub calls: u32,
}

impl StageCost {
    /// True when nothing was recorded.
    pub fn is_zero(&self) -> bool {
        *self == StageCost::default()
    }

    /// The sum of two records.
    pub fn plus(self, o: StageCost) -> StageCost {
        StageCost {
            wall_s: self.wall_s + o.wall_s,
            cpu_s: self.cpu_s + o.cpu_s,
            calls: self.calls + o.calls,
        }
    }
}

/// `compute.json`: what each stage cost. Time of a call that was killed is not counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Compute {
    /// Training.
    pub train: StageCost,
    /// Serving + evaluation under the protocol of the run's summary.
    pub eval: StageCost,
    /// Evaluations under earlier protocols, replaced by a re-evaluation (not part of
    /// [`Compute::cpu_s`]: the run's cost under its current protocol is train + eval).
    #[serde(default, skip_serializing_if = "StageCost::is_zero")]
    pub superseded_eval: StageCost,
}

impl Compute {
    /// Wall-clock seconds of both stages.
    pub fn wall_s(&self) -> f64 {
        self.train.wall_s + self.eval.wall_s
    }
    /// CPU seconds of both stages.
    pub fn cpu_s(&self) -> f64 {
        self.train.cpu_s + self.eval.cpu_s
    }
}

/// `summary.json` of a finished run: what the report reads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// Grid name.
    pub grid: String,
    /// Index in the grid.
    pub index: usize,
    /// Setting, method, seed.
    pub key: RunKey,
    /// Budget.
    pub budget: BudgetName,
    /// Kind of the served model as `GetModel` reported it (`diffusion_planner`,
    /// `value_guided_diffuser`, `policy`).
    pub served_kind: String,
    /// The directory the server loaded, relative to the run directory.
    pub bundle: PathBuf,
    /// Evaluation protocol.
    pub eval: EvalSpec,
    /// D4RL normalized score over completed episodes.
    pub normalized_score: Summary,
    /// Spread of the per-evaluation-seed mean normalized scores.
    pub normalized_score_over_eval_seeds: Summary,
    /// Returns over completed episodes.
    #[serde(rename = "return")]
    pub episode_return: Summary,
    /// Episodes completed / failed.
    pub episodes_completed: usize,
    /// Episodes that failed.
    pub episodes_failed: usize,
    /// The guidance weight the results above were sampled at: the bundle's configured w, as
    /// `GetModel` reported it. Only for the conditional planner, and absent from summaries
    /// written before it existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub guidance: Option<f32>,
    /// The same bundle, seeds and episodes at each of `eval.extra_guidance` (w = 0: plain
    /// unconditional sampling). Empty for other methods and in older summaries.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub at_extra_guidance: Vec<GuidanceEval>,
    /// What the run cost.
    pub compute: Compute,
    /// The command that finished it.
    pub command: String,
    /// Revision that finished it.
    pub git_revision: String,
    /// Revision that started it.
    pub started_revision: String,
    /// Seconds since the Unix epoch at the end.
    pub finished_unix: u64,
}

/// The conditional planner's evaluation at one guidance weight other than its configured one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GuidanceEval {
    /// The guidance weight w sent as the Plan override.
    pub guidance: f32,
    /// The client's output directory, relative to the run directory.
    pub eval_dir: PathBuf,
    /// D4RL normalized score over completed episodes.
    pub normalized_score: Summary,
    /// Spread of the per-evaluation-seed mean normalized scores.
    pub normalized_score_over_eval_seeds: Summary,
    /// Returns over completed episodes.
    #[serde(rename = "return")]
    pub episode_return: Summary,
    /// Episodes completed.
    pub episodes_completed: usize,
    /// Episodes that failed.
    pub episodes_failed: usize,
}

impl RunSummary {
    /// The result at guidance `w` among [`RunSummary::at_extra_guidance`].
    pub fn at_guidance(&self, w: f32) -> Option<&GuidanceEval> {
        self.at_extra_guidance.iter().find(|g| g.guidance == w)
    }
}

/// The client's output directory for guidance `w` (`eval-w0`, `eval-w0.5`).
pub fn guidance_eval_dir(w: f32) -> String {
    format!("eval-w{w}")
}

/// `error.json`: the last failure of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunErrorFile {
    /// The error chain.
    pub error: String,
    /// The command.
    pub command: String,
    /// Seconds since the Unix epoch.
    pub unix: u64,
}

/// Run directory file names.
pub const RUN_FILE: &str = "run.json";
/// See [`RunSummary`].
pub const SUMMARY_FILE: &str = "summary.json";
/// See [`RunErrorFile`].
pub const ERROR_FILE: &str = "error.json";
/// See [`Compute`].
pub const COMPUTE_FILE: &str = "compute.json";

fn unix_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

/// Writes `value` as pretty JSON to `path` through a temporary file and a rename.
pub fn write_json_atomic<T: Serialize>(path: &Path, value: &T) -> anyhow::Result<()> {
    let mut bytes = serde_json::to_vec_pretty(value)?;
    bytes.push(b'\n');
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, &bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot rename to {}", path.display()))
}

/// Reads a JSON file, naming it in the error.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: invalid", path.display()))
}

pub use offdyn_models::train::process_cpu_seconds;

// ---------------------------------------------------------------------------------------------
// Status.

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

fn missing_data(grid: &Grid, key: &RunKey) -> anyhow::Result<Option<String>> {
    let (s, t) = grid.datasets(&key.setting)?;
    let missing: Vec<String> = [s, t]
        .iter()
        .filter(|p| !p.is_file())
        .map(|p| p.display().to_string())
        .collect();
    Ok((!missing.is_empty()).then(|| {
        format!(
            "{} missing (collect it with `offdyn collect`)",
            missing.join(" and ")
        )
    }))
}

/// The status of `key` in `runs_dir`.
pub fn status(grid: &Grid, key: &RunKey, runs_dir: &Path) -> anyhow::Result<Status> {
    let dir = runs_dir.join(key.dir_name());
    if let Some(holder) = crate::util::run_dir_holder(&dir) {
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
fn same_training(grid: &Grid, key: &RunKey, dir: &Path) -> anyhow::Result<bool> {
    let path = dir.join(RUN_FILE);
    if !path.is_file() {
        return Ok(false);
    }
    let old: RunFile = read_json(&path)?;
    let spec = resolve(grid, key, dir).map_err(|e| anyhow!("{e}"))?;
    Ok(old.spec.same_training_as(&spec))
}

// ---------------------------------------------------------------------------------------------
// Running one run.

/// Why a run did not produce a result.
#[derive(Debug)]
pub enum RunError {
    /// A dataset is missing.
    NoData(String),
    /// Training or evaluation failed.
    Failed(anyhow::Error),
}

impl std::fmt::Display for RunError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RunError::NoData(m) => write!(f, "no data: {m}"),
            RunError::Failed(e) => write!(f, "{e:#}"),
        }
    }
}

impl std::error::Error for RunError {}

fn resolve(grid: &Grid, key: &RunKey, dir: &Path) -> Result<RunSpec, RunError> {
    let (source, target) = grid.datasets(&key.setting).map_err(RunError::Failed)?;
    let train =
        match key.method.trainer() {
            Trainer::Diffuser(mode) => TrainSpec::Diffuser(Box::new(grid.budget.diffuser_config(
                &key.setting,
                mode,
                key.seed,
                &source,
                &target,
                &dir.join("train"),
            ))),
            Trainer::Diffusion(cs) => TrainSpec::Diffusion(Box::new(grid.budget.diffusion_config(
                &key.setting,
                cs,
                key.seed,
                &source,
                &target,
                &dir.join("train"),
            ))),
            Trainer::Offline(algo, mode) => TrainSpec::Offline(Box::new(
                grid.budget
                    .offline_config(algo, mode, &key.setting, key.seed),
            )),
        };
    let train = match grid.scale {
        Some(x) => scale_updates(train, x),
        None => train,
    };
    Ok(RunSpec {
        grid: grid.name.clone(),
        key: key.clone(),
        budget: grid.budget,
        source,
        target,
        train,
        eval: grid.budget.eval_for(key.method),
    })
}

/// `n` training updates times `x`, rounded, at least 1 (0 stays 0).
fn scaled(n: u64, x: f64) -> u64 {
    if n == 0 {
        0
    } else {
        ((n as f64 * x).round() as u64).max(1)
    }
}

/// The grid's `scale` applied to a run's training updates ([`Grid::scale`]).
fn scale_updates(train: TrainSpec, x: f64) -> TrainSpec {
    match train {
        TrainSpec::Diffusion(mut c) => {
            c.denoiser.steps = scaled(c.denoiser.steps as u64, x) as usize;
            TrainSpec::Diffusion(c)
        }
        TrainSpec::Offline(mut c) => {
            c.updates = scaled(c.updates, x);
            c.finetune_updates = scaled(c.finetune_updates, x);
            TrainSpec::Offline(c)
        }
        TrainSpec::Diffuser(mut c) => {
            c.denoiser.steps = scaled(c.denoiser.steps as u64, x) as usize;
            c.denoiser.finetune_steps = scaled(c.denoiser.finetune_steps as u64, x) as usize;
            c.value.steps = scaled(c.value.steps as u64, x) as usize;
            c.value.finetune_steps = scaled(c.value.finetune_steps as u64, x) as usize;
            TrainSpec::Diffuser(c)
        }
    }
}

/// Runs (or resumes, or skips when finished) run `index` of `grid` in `runs_dir`. A run
/// finished under another evaluation protocol than the grid's current one is evaluated again
/// from its trained model (no training); one finished under the current protocol is returned
/// as it is, its files untouched.
pub fn run_index(grid: &Grid, index: usize, runs_dir: &Path) -> Result<RunSummary, RunError> {
    let runs = grid.runs().map_err(RunError::Failed)?;
    let key = runs.get(index).ok_or_else(|| {
        RunError::Failed(anyhow!(
            "index {index} is out of range: grid `{}` has {} runs (0..{})",
            grid.name,
            runs.len(),
            runs.len()
        ))
    })?;
    let dir = runs_dir.join(key.dir_name());
    let spec = resolve(grid, key, &dir)?;
    // The read-only decisions come first, so a finished, outdated or data-less run's files
    // (the lock file included) stay untouched; they are made again under the lock, since
    // another process may have finished the run in between.
    let decide = || -> Result<Result<Option<RunSummary>, RunSummary>, RunError> {
        if !dir.join(SUMMARY_FILE).is_file() {
            return Ok(Ok(None));
        }
        let s: RunSummary = read_json(&dir.join(SUMMARY_FILE)).map_err(RunError::Failed)?;
        if !same_training(grid, key, &dir).map_err(RunError::Failed)? {
            return Err(RunError::Failed(anyhow!(
                "{} was trained under an earlier config than the grid's; it is left as it is \
                 (move it away to rerun it)",
                dir.display()
            )));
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
    let _lock = crate::util::lock_run_dir(&dir).map_err(RunError::Failed)?;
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
                error: format!("{e:#}"),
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
) -> anyhow::Result<RunSummary> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let run_path = dir.join(RUN_FILE);
    let run_file = if run_path.is_file() {
        let mut old: RunFile = read_json(&run_path)?;
        if old.spec != *spec {
            if !old.spec.same_training_as(spec) {
                bail!(
                    "{} holds a different run (the grid or budget changed); move it away or \
                     use another --runs-dir",
                    run_path.display()
                );
            }
            // Only the evaluation protocol changed: the trained model stays valid.
            tracing::info!(run = %spec.key.dir_name(), "new evaluation protocol");
            old.spec.eval = spec.eval.clone();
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
        .ok_or_else(|| anyhow!("evaluation returned no result"))?;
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

/// Serves `bundle` from an in-process server on an ephemeral loopback port and evaluates it
/// with the client's evaluation library (the same path for every method), once per
/// `(guidance, out)`, one after another through the one server: `None` samples at the
/// bundle's configured guidance, `Some(w)` sends w as the Plan override. Every evaluation uses
/// the spec's seeds and episodes.
pub fn evaluate(
    bundle: &Path,
    spec: &RunSpec,
    outs: &[(Option<f32>, PathBuf)],
) -> anyhow::Result<Vec<EvalSummary>> {
    let name = spec.key.method.name().replace('+', "-");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    rt.block_on(async {
        let mut cfg = ServerConfig::new(vec![ModelSource {
            name: name.clone(),
            dir: bundle.to_path_buf(),
        }]);
        cfg.metrics_listen = None;
        let server = RunningServer::start(cfg)
            .await
            .with_context(|| format!("cannot serve {}", bundle.display()))?;
        let addr = server.grpc_addr();
        let result = async {
            let pool = Pool::connect(&ConnectOptions::new(vec![format!("http://{addr}")])).await?;
            let mut all = Vec::new();
            for (guidance, out) in outs {
                let mut ec = EvalConfig::new(&name, &spec.key.setting);
                ec.seeds = spec.eval.seeds.clone();
                ec.episodes_per_seed = spec.eval.episodes_per_seed;
                ec.concurrency = spec.eval.concurrency;
                ec.max_steps = spec.eval.max_steps;
                ec.overrides.guidance = *guidance;
                ec.validate()?;
                let prepared = prepare(&pool, &ec).await?;
                let s = run_eval(&pool, &prepared, &ec, out, true, false)
                    .await
                    .with_context(|| match guidance {
                        Some(w) => format!("at guidance w = {w}"),
                        None => "at the configured guidance".to_string(),
                    })?;
                if s.episodes.completed == 0 {
                    bail!(
                        "no episode completed ({} failed); see {}",
                        s.episodes.failed,
                        out.join("episodes.jsonl").display()
                    );
                }
                all.push(s);
            }
            anyhow::Ok(all)
        }
        .await;
        let stopped = server.shutdown().await;
        let s = result.context("evaluation")?;
        stopped.context("server shutdown")?;
        Ok(s)
    })
}

// ---------------------------------------------------------------------------------------------
// The command line.

/// `offdyn experiment ...`.
#[derive(Debug, Args)]
#[command(
    long_about = "Run the paper's experiments as a grid of runs (setting x method x seed) under a \
named budget. Every run trains its method, serves the result from an in-process planning server \
on a loopback port and evaluates it with the client's evaluation library, so every method goes \
through the same service and the same client. Finished runs are skipped; interrupted ones \
resume from their checkpoints; runs finished under an earlier evaluation protocol (episodes, \
seeds, step cap, the extra guidance weights) are evaluated again from their trained model, \
without training (`list` shows them as `needs eval`). The conditional planner (ours and its \
ablations) is evaluated at its bundle's configured guidance and again at w = 0. The `cpu` \
budget evaluates 3 seeds x 4 episodes, chosen from the measured eval cost (see the report's \
Protocol section). Build the report with `offdyn report`."
)]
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
    Sweep(crate::sweep_cmd::SweepArgs),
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
        ExperimentCommand::Sweep(s) => crate::sweep_cmd::run(s),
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

#[cfg(test)]
mod tests {
    use super::*;
    use offdyn_data::Dataset;
    use rand::{Rng, SeedableRng};

    /// A small hopper-shaped dataset (random transitions, episodes of 20) written as HDF5.
    fn write_dataset(path: &Path, n: usize, seed: u64) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut d = Dataset::new(11, 3);
        for i in 0..n {
            let s: Vec<f32> = (0..11).map(|_| rng.random_range(-1.0..1.0)).collect();
            let a: Vec<f32> = (0..3).map(|_| rng.random_range(-1.0..1.0)).collect();
            let s2: Vec<f32> = s.iter().map(|x| 0.9 * x + 0.05).collect();
            d.push(&s, &a, rng.random_range(0.0..3.0), &s2, false, i % 20 == 19)
                .expect("push");
        }
        d.metadata = serde_json::json!({"env": "hopper"});
        offdyn_data::write_hdf5(&d, path).expect("write dataset");
    }

    /// Every file under `dir` (relative path, bytes, modification time), sorted.
    fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>, std::time::SystemTime)> {
        let mut out = Vec::new();
        let mut stack = vec![dir.to_path_buf()];
        while let Some(d) = stack.pop() {
            for e in std::fs::read_dir(&d).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    stack.push(p);
                } else {
                    let m = std::fs::metadata(&p).unwrap().modified().unwrap();
                    out.push((
                        p.strip_prefix(dir).unwrap().to_path_buf(),
                        std::fs::read(&p).unwrap(),
                        m,
                    ));
                }
            }
        }
        out.sort();
        out
    }

    fn tiny_grid(root: &Path) -> Grid {
        let data = root.join("datasets");
        std::fs::create_dir_all(&data).unwrap();
        write_dataset(&data.join("hopper-medium-expert.hdf5"), 400, 1);
        write_dataset(&data.join("hopper-leg-size-target.hdf5"), 100, 2);
        Grid {
            name: "tiny".into(),
            about: String::new(),
            budget: BudgetName::Tiny,
            scale: None,
            datasets_dir: data,
            blocks: vec![
                Block {
                    settings: vec!["hopper-leg-size".into()],
                    methods: vec![
                        Method::BcqFt,
                        Method::CqlDara,
                        Method::Ours,
                        Method::DiffuserFt,
                    ],
                    seeds: vec![0],
                },
                Block {
                    settings: vec!["walker2d-foot-gear".into()],
                    methods: vec![Method::Ours],
                    seeds: vec![0],
                },
            ],
        }
    }

    #[test]
    fn grid_order_is_seed_first_and_bad_settings_are_named() {
        let mut g = tiny_grid(tempfile::tempdir().unwrap().path());
        g.blocks[0].seeds = vec![1, 0];
        let runs = g.runs().unwrap();
        assert_eq!(runs.len(), 9);
        assert!(runs[..5].iter().all(|r| r.seed == 0));
        assert_eq!(runs[4].setting, "walker2d-foot-gear");
        g.blocks[1].settings = vec!["hopper-moon".into()];
        let e = format!("{:#}", g.runs().unwrap_err());
        assert!(
            e.contains("hopper-moon") && e.contains("hopper-leg-size"),
            "{e}"
        );
        let bad: Result<Grid, _> =
            serde_json::from_str(r#"{"name":"x","budget":"cpu","blocks":[],"extra":1}"#);
        assert!(bad.is_err());
        let m: Method = serde_json::from_str("\"r+ds+id\"").unwrap();
        assert_eq!(m, Method::Ours);
    }

    /// A grid's `scale` multiplies every trained method's updates (not the context models'),
    /// and a scale that is not a positive number is refused.
    #[test]
    fn a_scaled_grid_multiplies_the_training_updates() {
        let tmp = tempfile::tempdir().unwrap();
        let mut g = tiny_grid(tmp.path());
        g.budget = BudgetName::Cpu;
        g.blocks.truncate(1);
        let keys = g.runs().unwrap();
        let specs = |g: &Grid| -> Vec<RunSpec> {
            keys.iter()
                .map(|k| resolve(g, k, &tmp.path().join(k.dir_name())).unwrap())
                .collect()
        };
        let base = specs(&g);
        g.scale = Some(2.5);
        let scaled = specs(&g);
        for (b, s) in base.iter().zip(&scaled) {
            match (&b.train, &s.train) {
                (TrainSpec::Offline(b), TrainSpec::Offline(s)) => {
                    assert_eq!(s.updates, b.updates * 5 / 2);
                    assert_eq!(s.finetune_updates, b.finetune_updates * 5 / 2);
                    assert_eq!(s.dara.steps, b.dara.steps);
                }
                (TrainSpec::Diffusion(b), TrainSpec::Diffusion(s)) => {
                    assert_eq!(s.denoiser.steps, b.denoiser.steps * 5 / 2);
                    assert_eq!(s.classifier.steps, b.classifier.steps);
                }
                (TrainSpec::Diffuser(b), TrainSpec::Diffuser(s)) => {
                    assert_eq!(s.denoiser.steps, b.denoiser.steps * 5 / 2);
                    assert_eq!(s.value.steps, b.value.steps * 5 / 2);
                }
                other => panic!("trainer changed: {other:?}"),
            }
        }
        for x in [0.0, -1.0, f64::NAN] {
            g.scale = Some(x);
            let e = format!("{:#}", g.runs().unwrap_err());
            assert!(e.contains("scale"), "{e}");
        }
    }

    /// A run directory held by another writer is `running`, and a second writer is refused
    /// without a failure being recorded in the directory.
    #[test]
    fn a_locked_run_is_running_and_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let grid = tiny_grid(tmp.path());
        let runs_dir = tmp.path().join("runs");
        let keys = grid.runs().unwrap();
        let dir = runs_dir.join(keys[0].dir_name());
        let lock = crate::util::lock_run_dir(&dir).unwrap();
        let st = status(&grid, &keys[0], &runs_dir).unwrap();
        assert!(st.label().starts_with("running (pid "), "{}", st.label());
        let Err(RunError::Failed(e)) = run_index(&grid, 0, &runs_dir) else {
            panic!("a second writer must be refused")
        };
        assert!(
            format!("{e:#}").contains("in use by another offdyn process"),
            "{e:#}"
        );
        assert!(!dir.join(ERROR_FILE).exists());
        drop(lock);
        assert!(matches!(
            status(&grid, &keys[0], &runs_dir).unwrap(),
            Status::Pending
        ));
    }

    /// Every kind of run on tiny real data: trained, served by the real server on loopback,
    /// evaluated in real MuJoCo by the real client; resumed, skipped, reported.
    #[test]
    fn tiny_grid_runs_every_kind_through_the_server() {
        let tmp = tempfile::tempdir().unwrap();
        let grid = tiny_grid(tmp.path());
        let runs_dir = tmp.path().join("runs");
        let keys = grid.runs().unwrap();
        let names: Vec<String> = keys.iter().map(RunKey::dir_name).collect();
        assert_eq!(names[0], "hopper-leg-size__bcq-ft__seed0");

        // Interrupt the BCQ run after 2 of its 7 updates; the runner must resume it.
        let dir0 = runs_dir.join(&names[0]);
        let spec0 = resolve(&grid, &keys[0], &dir0).unwrap();
        let TrainSpec::Offline(cfg0) = &spec0.train else {
            panic!("bcq-ft is an offline run")
        };
        let src = offdyn_data::read_hdf5(&spec0.source).unwrap();
        let tgt = offdyn_data::read_hdf5(&spec0.target).unwrap();
        let part = train_offline(&dir0.join("train"), cfg0, &src, &tgt, Some(2)).unwrap();
        assert!(!part.complete);
        assert!(matches!(
            status(&grid, &keys[0], &runs_dir).unwrap(),
            Status::Pending
        ));

        let bcq = run_index(&grid, 0, &runs_dir).expect("bcq-ft runs");
        assert_eq!(bcq.served_kind, "policy");
        assert_eq!(bcq.normalized_score.n, 1);
        assert_eq!(bcq.episodes_completed, 1);
        assert!(bcq.normalized_score.mean.is_finite());
        let trained: offdyn_agents::offline::OfflineSummary =
            read_json(&dir0.join("train/summary.json")).unwrap();
        assert_eq!(trained.updates, 7, "4 pre-training + 3 fine-tuning updates");
        assert!(dir0.join("eval/summary.json").is_file());
        assert!(bcq.compute.train.wall_s > 0.0 && bcq.compute.eval.wall_s > 0.0);

        let dara = run_index(&grid, 1, &runs_dir).expect("cql-dara runs");
        assert_eq!(dara.served_kind, "policy");
        assert!(runs_dir.join(&names[1]).join("train/dara").is_dir());

        let ours = run_index(&grid, 2, &runs_dir).expect("ours runs");
        assert_eq!(ours.served_kind, "diffusion_planner");
        assert_eq!(ours.bundle, PathBuf::from("train/bundle"));
        // The conditional planner is evaluated at its configured w and again at w = 0.
        assert_eq!(ours.eval.extra_guidance, vec![0.0]);
        assert!(
            ours.guidance.is_some_and(|w| w > 0.0),
            "{:?}",
            ours.guidance
        );
        let w0 = ours.at_guidance(0.0).expect("a w = 0 result");
        assert_eq!((w0.normalized_score.n, w0.episodes_completed), (1, 1));
        assert_eq!(w0.eval_dir, PathBuf::from("eval-w0"));
        let w0_eval: serde_json::Value =
            read_json(&runs_dir.join(&names[2]).join("eval-w0/summary.json")).unwrap();
        assert_eq!(w0_eval["config"]["overrides"]["guidance"], 0.0);
        assert!(bcq.at_extra_guidance.is_empty() && bcq.guidance.is_none());
        assert!(bcq.eval.extra_guidance.is_empty());

        let diffuser = run_index(&grid, 3, &runs_dir).expect("diffuser-ft runs");
        assert_eq!(diffuser.served_kind, "value_guided_diffuser");
        assert_eq!(diffuser.bundle, PathBuf::from("train/bundle"));
        let trained: serde_json::Value =
            read_json(&runs_dir.join(&names[3]).join("train/summary.json")).unwrap();
        assert_eq!(trained["mode"], "finetune");
        match run_index(&grid, 4, &runs_dir) {
            Err(RunError::NoData(m)) => assert!(m.contains("walker2d"), "{m}"),
            other => panic!("walker2d: expected no data, got {other:?}"),
        }
        assert!(matches!(
            run_index(&grid, 9, &runs_dir),
            Err(RunError::Failed(_))
        ));

        // A finished run is skipped: same summary, no new training call.
        let again = run_index(&grid, 0, &runs_dir).unwrap();
        assert_eq!(again, bcq);
        assert!(matches!(
            status(&grid, &keys[0], &runs_dir).unwrap(),
            Status::Done(_)
        ));
        assert!(matches!(
            status(&grid, &keys[3], &runs_dir).unwrap(),
            Status::Done(_)
        ));

        // A run evaluated under an earlier protocol (its files as written before w = 0
        // existed) is evaluated again from its bundle: no training, training cost kept.
        let dir2 = runs_dir.join(&names[2]);
        let mut old: serde_json::Value = read_json(&dir2.join(SUMMARY_FILE)).unwrap();
        old["eval"]
            .as_object_mut()
            .unwrap()
            .remove("extra_guidance");
        old.as_object_mut().unwrap().remove("at_extra_guidance");
        old.as_object_mut().unwrap().remove("guidance");
        write_json_atomic(&dir2.join(SUMMARY_FILE), &old).unwrap();
        let mut rf: serde_json::Value = read_json(&dir2.join(RUN_FILE)).unwrap();
        rf["spec"]["eval"]
            .as_object_mut()
            .unwrap()
            .remove("extra_guidance");
        write_json_atomic(&dir2.join(RUN_FILE), &rf).unwrap();
        std::fs::remove_dir_all(dir2.join("eval-w0")).unwrap();
        let stale: RunSummary = read_json(&dir2.join(SUMMARY_FILE)).unwrap();
        assert!(stale.at_extra_guidance.is_empty() && stale.eval.extra_guidance.is_empty());
        assert!(matches!(
            status(&grid, &keys[2], &runs_dir).unwrap(),
            Status::NeedsEval(_)
        ));
        let train_before = snapshot(&dir2.join("train"));
        let re = run_index(&grid, 2, &runs_dir).expect("re-evaluated");
        assert_eq!(
            snapshot(&dir2.join("train")),
            train_before,
            "train/ untouched"
        );
        assert_eq!(re.compute.train, stale.compute.train);
        assert_eq!(re.compute.superseded_eval, stale.compute.eval);
        assert_eq!(re.compute.eval.calls, 1);
        assert!(re.compute.eval.wall_s > 0.0);
        assert_eq!(re.eval, BudgetName::Tiny.eval_for(Method::Ours));
        assert!(re.at_guidance(0.0).is_some() && re.guidance.is_some());
        assert!(dir2.join("eval-w0/summary.json").is_file());
        assert_eq!(re.started_revision, stale.started_revision);
        let rf: RunFile = read_json(&dir2.join(RUN_FILE)).unwrap();
        assert_eq!(rf.spec.eval, re.eval);
        assert!(matches!(
            status(&grid, &keys[2], &runs_dir).unwrap(),
            Status::Done(_)
        ));
        // Done under the current protocol: a rerun leaves every file as it is.
        let summary_bytes = std::fs::read(dir2.join(SUMMARY_FILE)).unwrap();
        let all_before = snapshot(&dir2);
        assert_eq!(run_index(&grid, 2, &runs_dir).unwrap(), re);
        assert_eq!(
            std::fs::read(dir2.join(SUMMARY_FILE)).unwrap(),
            summary_bytes
        );
        assert_eq!(snapshot(&dir2), all_before);

        // Another protocol *and* another training config: left as it is, with an error.
        let dir1 = runs_dir.join(&names[1]);
        let mut old: serde_json::Value = read_json(&dir1.join(SUMMARY_FILE)).unwrap();
        old["eval"]["episodes_per_seed"] = 2.into();
        write_json_atomic(&dir1.join(SUMMARY_FILE), &old).unwrap();
        let mut rf: serde_json::Value = read_json(&dir1.join(RUN_FILE)).unwrap();
        rf["spec"]["train"]["config"]["updates"] = 999.into();
        write_json_atomic(&dir1.join(RUN_FILE), &rf).unwrap();
        assert!(matches!(
            status(&grid, &keys[1], &runs_dir).unwrap(),
            Status::Outdated(_)
        ));
        let before = snapshot(&dir1);
        match run_index(&grid, 1, &runs_dir) {
            Err(RunError::Failed(e)) => assert!(format!("{e}").contains("earlier config")),
            other => panic!("expected an error, got {other:?}"),
        }
        assert_eq!(snapshot(&dir1), before);

        // The current protocol but another training config (a changed preset): outdated too,
        // and left as it is; restoring the config makes it done again.
        let dir0 = runs_dir.join(&names[0]);
        let rf_bytes = std::fs::read(dir0.join(RUN_FILE)).unwrap();
        let mut rf: serde_json::Value = serde_json::from_slice(&rf_bytes).unwrap();
        rf["spec"]["train"]["config"]["updates"] = 999.into();
        write_json_atomic(&dir0.join(RUN_FILE), &rf).unwrap();
        assert!(matches!(
            status(&grid, &keys[0], &runs_dir).unwrap(),
            Status::Outdated(_)
        ));
        let before = snapshot(&dir0);
        match run_index(&grid, 0, &runs_dir) {
            Err(RunError::Failed(e)) => assert!(format!("{e}").contains("earlier config")),
            other => panic!("expected an error, got {other:?}"),
        }
        assert_eq!(snapshot(&dir0), before);
        std::fs::write(dir0.join(RUN_FILE), &rf_bytes).unwrap();
        assert!(matches!(
            status(&grid, &keys[0], &runs_dir).unwrap(),
            Status::Done(_)
        ));
        // An archived copy of a finished run (another runs directory) is still that run.
        let archive = tmp.path().join("archive");
        std::fs::create_dir_all(&archive).unwrap();
        for n in [&names[0], &names[2]] {
            let ok = std::process::Command::new("cp")
                .arg("-r")
                .arg(runs_dir.join(n))
                .arg(&archive)
                .status()
                .unwrap();
            assert!(ok.success());
        }
        for i in [0, 2] {
            assert!(matches!(
                status(&grid, &keys[i], &archive).unwrap(),
                Status::Done(_)
            ));
        }

        // The report renders what exists and marks the rest.
        let out = tmp.path().join("docs/results.md");
        std::fs::create_dir_all(out.parent().unwrap()).unwrap();
        let page =
            crate::report::build(&runs_dir, &out, &[grid], &tmp.path().join("datasets")).unwrap();
        let row = page
            .lines()
            .find(|l| l.starts_with("| hopper-leg-size |"))
            .unwrap();
        assert!(row.contains("not run") && !row.contains("n/a"), "{row}");
        assert!(page.contains("4 run(s) finished"), "{page}");
        assert!(
            page.contains("| 4 | walker2d-foot-gear__ours__seed0 | no data"),
            "{page}"
        );
    }

    /// The real server, serving a tiny trained policy, answers Plan with a valid one-step plan
    /// and reports the kind `policy`.
    #[test]
    fn served_policy_answers_plan_with_a_valid_action() {
        let tmp = tempfile::tempdir().unwrap();
        let grid = tiny_grid(tmp.path());
        let src =
            offdyn_data::read_hdf5(grid.datasets_dir.join("hopper-medium-expert.hdf5")).unwrap();
        let tgt =
            offdyn_data::read_hdf5(grid.datasets_dir.join("hopper-leg-size-target.hdf5")).unwrap();
        let cfg = BudgetName::Tiny.offline_config(Algo::Cql, Mode::Finetune, "hopper-leg-size", 3);
        let run = tmp.path().join("cql");
        let s = train_offline(&run, &cfg, &src, &tgt, None).unwrap();
        let policy = s.policy.expect("policy dir");
        let rt = tokio::runtime::Runtime::new().unwrap();
        rt.block_on(async {
            let mut c = ServerConfig::new(vec![ModelSource {
                name: "cql".into(),
                dir: policy.clone(),
            }]);
            c.metrics_listen = None;
            let server = RunningServer::start(c).await.expect("server starts");
            let pool = Pool::connect(&ConnectOptions::new(vec![format!(
                "http://{}",
                server.grpc_addr()
            )]))
            .await
            .unwrap();
            let model = pool.get_model("cql").await.unwrap();
            assert_eq!((model.kind.as_str(), model.horizon), ("policy", 1));
            assert_eq!((model.obs_dim, model.act_dim), (11, 3));
            let input = offdyn_client::grpc::PlanInput {
                model: "cql".into(),
                state: vec![0.1; 11],
                context: None,
                overrides: Default::default(),
            };
            let plan = pool.plan(0, &input).await.expect("plan");
            assert_eq!(plan.action.len(), 3);
            assert_eq!(plan.horizon, 1);
            assert!(plan.action.iter().all(|a| a.is_finite() && a.abs() <= 1.0));
            // CQL acts deterministically: the in-process policy gives the same action.
            let local = offdyn_agents::offline::OfflinePolicy::load(&policy)
                .unwrap()
                .act(&[0.1; 11], None, 0)
                .unwrap();
            assert_eq!(plan.action, local);
            server.shutdown().await.unwrap();
        });
    }

    /// The real server, serving a tiny trained value-guided Diffuser bundle, answers a
    /// loopback Plan with kind VALUE_GUIDED_DIFFUSER, ignoring the request's context.
    #[test]
    fn served_diffuser_answers_plan_with_its_kind() {
        use offdyn_proto::planner::v1 as pb;
        let tmp = tempfile::tempdir().unwrap();
        let grid = tiny_grid(tmp.path());
        let (source, target) = grid.datasets("hopper-leg-size").unwrap();
        let cfg = BudgetName::Tiny.diffuser_config(
            "hopper-leg-size",
            DiffuserMode::Target,
            1,
            &source,
            &target,
            &tmp.path().join("diffuser"),
        );
        let bundle = run_diffuser(
            &cfg,
            RunOptions {
                quiet: true,
                ..RunOptions::default()
            },
        )
        .expect("tiny diffuser trains");
        let rt = tokio::runtime::Runtime::new().unwrap();
        rt.block_on(async {
            let mut c = ServerConfig::new(vec![ModelSource {
                name: "diffuser".into(),
                dir: bundle.clone(),
            }]);
            c.metrics_listen = None;
            let server = RunningServer::start(c).await.expect("server starts");
            let mut client = pb::planner_client::PlannerClient::connect(format!(
                "http://{}",
                server.grpc_addr()
            ))
            .await
            .expect("client connects");
            let request = |ctx: (f32, f32, f32)| pb::PlanRequest {
                model: "diffuser".into(),
                state: vec![0.1; 11],
                context: Some(pb::Context {
                    r#return: ctx.0,
                    dynamics_score: ctx.1,
                    inverse_context: ctx.2,
                }),
                overrides: Some(pb::Overrides {
                    seed: Some(3),
                    ..Default::default()
                }),
                request_id: "d".into(),
            };
            let a = client
                .plan(request((1.0, 1.0, 0.0)))
                .await
                .expect("plan")
                .into_inner();
            assert_eq!(a.kind(), pb::ModelKind::ValueGuidedDiffuser);
            assert_eq!((a.obs_dim, a.act_dim), (11, 3));
            assert_eq!(a.action.len(), 3);
            assert!(a.horizon > 1);
            assert!(a.action.iter().all(|v| v.is_finite()));
            let b = client
                .plan(request((0.0, -1.0, 0.7)))
                .await
                .expect("plan")
                .into_inner();
            assert_eq!(a.planned_actions, b.planned_actions, "context ignored");
            server.shutdown().await.unwrap();
        });
    }
}
