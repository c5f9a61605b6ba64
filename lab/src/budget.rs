//! The named budgets (`tiny`, `cpu`, `paper`): every method's training config and the
//! evaluation protocol.

use std::path::Path;

use offdyn_agents::offline::{Algo, Mode, OfflineConfig};
use offdyn_models::diffuser::{DiffuserMode, DiffuserTrainConfig};
use offdyn_models::train::TrainConfig;
use offdyn_models::{ContextSet, Preset};
use serde::{Deserialize, Serialize};

use crate::method::{Method, Trainer};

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
    /// The conditional planner's target context reads its dynamics score in units of the
    /// median target training window's score (the context sets with a dynamics score) (`ContextStats::target_dynamics_score`; a bundle
    /// trained before the statistic existed gets it from its training summary before it is
    /// served). False for every other method and in files written before it existed, so the
    /// planner's runs evaluated before are evaluated again.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub dynamics_score_at_target: bool,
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
                dynamics_score_at_target: false,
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
                dynamics_score_at_target: false,
            },
            BudgetName::Paper => EvalSpec {
                seeds: vec![0, 1, 2],
                episodes_per_seed: 300,
                concurrency: 32,
                max_steps: offdyn_envs::MAX_EPISODE_STEPS,
                extra_guidance: Vec::new(),
                dynamics_score_at_target: false,
            },
        }
    }

    /// The evaluation protocol of `method` under this budget: [`BudgetName::eval`], and for
    /// the conditional planner (the method and its ablations) also [`EXTRA_GUIDANCE`], and
    /// for those of its context sets with a dynamics score [`EvalSpec::dynamics_score_at_target`].
    pub fn eval_for(self, method: Method) -> EvalSpec {
        let mut e = self.eval();
        if let Trainer::Diffusion(set) = method.trainer() {
            e.extra_guidance = EXTRA_GUIDANCE.to_vec();
            e.dynamics_score_at_target = set.needs_classifier();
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
