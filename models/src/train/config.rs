//! The configuration of an Algorithm 1 run: one stage config per model and the run-wide settings.

use std::fs;
use std::path::Path;
use std::path::PathBuf;

use serde::Deserialize;
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::ModelError;
use crate::context::ContextSet;
use crate::preset::Preset;
use crate::unet::UnetConfig;

/// Settings of one MLP fitting stage (classifier or inverse model).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MlpStageConfig {
    /// Optimizer updates (paper: 200k).
    pub steps: usize,
    /// Batch size (the classifier takes half source, half target).
    pub batch_size: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Hidden widths (paper: `[32, 32]`).
    pub hidden: Vec<usize>,
    /// The classifier only: keep fitting past `steps` until it separates the two datasets
    /// (absent: exactly `steps` updates).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub until_auc: Option<AucStop>,
}

/// A classifier budget set by how well it separates the datasets rather than by a count: after
/// its `steps` updates the classifier's AUC over the training transitions (source against
/// target, [`crate::train::auc`]) is checked every `check_every` updates, and fitting stops at
/// the first check that reaches `auc`, or at `max_steps`. A classifier that already separates
/// the domains at `steps` is the fixed-budget one, update for update; a weak one trains on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AucStop {
    /// The AUC at which fitting stops, in (0.5, 1].
    pub auc: f64,
    /// Updates between two checks after the first, positive.
    pub check_every: usize,
    /// Updates at most, at least `steps`.
    pub max_steps: usize,
}

/// Settings of the denoiser stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DenoiserStageConfig {
    /// Optimizer updates (Diffuser: 1e6).
    pub steps: usize,
    /// Batch size, even: split between source and target windows by `target_share`.
    pub batch_size: usize,
    /// Share of each batch drawn from the target dataset (configs written before this field:
    /// 0.5, the paper's stratified 1:1 batch). Both datasets always get at least one window.
    /// Left out of a config file at 0.5, so the paper's batch writes the configs it always did.
    #[serde(default = "half", skip_serializing_if = "is_half")]
    pub target_share: f32,
    /// Adam learning rate (Diffuser: 2e-4): the peak of `lr_schedule`.
    pub lr: f64,
    /// How the learning rate moves over the run (Diffuser: constant).
    #[serde(default)]
    pub lr_schedule: LrSchedule,
    /// Updates of linear warm-up from 0 to `lr` at the start of `lr_schedule` (0: none).
    #[serde(default)]
    pub lr_warmup: usize,
    /// Gradient clipping by global norm; `None` for none.
    pub grad_clip_norm: Option<f32>,
    /// EMA decay (Diffuser: 0.995).
    pub ema_decay: f32,
    /// First step of the EMA; before it the EMA copies the weights (Diffuser: 2000).
    pub ema_start: usize,
    /// EMA update period in steps (Diffuser: 10).
    pub ema_every: usize,
    /// Probability of dropping a window's contexts in training (paper: 0.5, each context on
    /// its own draw): what classifier-free guidance's unconditional half learns from.
    pub context_dropout: f32,
    /// Whether a window's contexts are dropped one by one or all together (configs written
    /// before this field: `independent`).
    #[serde(default)]
    pub context_dropout_mode: ContextDropout,
    /// Discount of the return context (Decision Diffuser: 0.99); `return_label: episode` sums
    /// its episode undiscounted and does not use it.
    pub return_gamma: f32,
    /// Added to the reward of every terminal transition (a fall) before the return context is
    /// computed (Diffuser's datasets: -100; 0: none, and configs written before this field).
    #[serde(default)]
    pub termination_penalty: f32,
    /// Where the return context's 0 lies when `termination_penalty` is nonzero (configs written
    /// before this field: `penalized`).
    #[serde(default)]
    pub return_floor: ReturnFloor,
    /// What the dynamics score's 1 stands for: the kappa of Eq. 4 (configs written before
    /// this field: `joint`).
    #[serde(default)]
    pub dynamics_reference: DynamicsReference,
    /// Which windows' best return the return context's 1 stands for (configs written before
    /// this field existed: `joint`).
    #[serde(default)]
    pub return_reference: crate::context::ReturnReference,
    /// What a window's return context measures: its discounted return-to-go or its episode's
    /// return (configs written before this field: `to_go`).
    #[serde(default)]
    pub return_label: crate::context::ReturnLabel,
    /// Updates after which a bundle of the weights so far is written to
    /// `snapshots/<updates>/bundle` (with `snapshot.json`: the process's CPU-seconds then),
    /// strictly increasing and below `steps`: the points of a learning curve from one run.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub snapshots: Vec<usize>,
}

/// Where the return context's 0 lies when a termination penalty is applied.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReturnFloor {
    /// 0 is the smallest penalized window return (Diffuser's datasets): the penalty widens the
    /// range, so the windows that lead into no fall share a narrower band below 1.
    #[default]
    Penalized,
    /// 0 is the smallest window return without the penalty: the label keeps the scale it has
    /// without a penalty, and the windows the penalty pushes below that floor read 0.
    Unpenalized,
}

/// The kappa of Eq. 4, i.e. which window's mean log-ratio the dynamics score 1 stands for.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DynamicsReference {
    /// kappa is the largest |mean log-ratio| over source ∪ target windows: scores span
    /// [-1, 1] exactly. Where the classifier barely tells the dynamics apart on the target
    /// data, no target window scores near 1, and the target context asks for a score the
    /// denoiser never saw.
    #[default]
    Joint,
    /// kappa is the median mean log-ratio of the target windows: the typical target window
    /// scores 1 (those above it are clamped to 1, and more source windows to -1), so the
    /// target context `[1, 1, 0]` asks for the dynamics the target data has. Falls back to
    /// `joint` when that median is not positive.
    Target,
    /// Not Eq. 4 but its rank form: a window scores `2 F(m) - 1`, `m` its mean classifier
    /// logit and `F` the CDF of `m` over the training windows with source and target weighted
    /// equally (`ranked_dynamics_score`; the bundle records the CDF's knots). The score stays
    /// graded however well the classifier separates the two datasets: a saturated classifier
    /// makes Eq. 4 a source/target label, while here the target windows still spread over
    /// `[0, 1]` in the classifier's order.
    Rank,
}

/// How a training window's contexts are dropped for classifier-free guidance.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ContextDropout {
    /// Each active context on its own draw (the paper, Section IV): with three contexts at
    /// 0.5 the full context `[R, DS, ID]`, the one guidance asks for, is seen in 1 window of 8,
    /// and so is the empty one guidance subtracts.
    #[default]
    Independent,
    /// One draw per window keeps all its active contexts or drops them all (Decision
    /// Diffuser's condition dropout, 0.25 there): training sees only the two inputs guidance
    /// combines, the full context and none.
    Joint,
}

impl ContextDropout {
    /// Which of a window's contexts survive: `active[i] > 0` marks the context set's members,
    /// `p` is the dropout probability and `draw` yields uniform numbers in [0, 1). Writes one
    /// 1.0 (kept) or 0.0 (dropped) per entry of `active` to `keep`.
    pub fn keep(self, active: &[f32], p: f32, mut draw: impl FnMut() -> f32, keep: &mut Vec<f32>) {
        match self {
            ContextDropout::Independent => {
                for &act in active {
                    let kept = act > 0.0 && draw() >= p;
                    keep.push(if kept { 1.0 } else { 0.0 });
                }
            }
            ContextDropout::Joint => {
                let kept = draw() >= p;
                keep.extend(
                    active
                        .iter()
                        .map(|&act| if kept && act > 0.0 { 1.0 } else { 0.0 }),
                );
            }
        }
    }
}

/// The denoiser's learning-rate schedule.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LrSchedule {
    /// `lr` throughout (after the warm-up).
    #[default]
    Constant,
    /// Half a cosine from `lr` after the warm-up down to 0 at the last update.
    Cosine,
}

impl DenoiserStageConfig {
    /// The learning rate of update `step` (0-based) of `steps`: a function of the step alone,
    /// so a resumed run continues on the same schedule.
    pub fn lr_at(&self, step: usize) -> f64 {
        if step < self.lr_warmup {
            return self.lr * (step + 1) as f64 / self.lr_warmup as f64;
        }
        match self.lr_schedule {
            LrSchedule::Constant => self.lr,
            LrSchedule::Cosine => {
                let span = self.steps.saturating_sub(self.lr_warmup).max(1) as f64;
                let t = (step - self.lr_warmup) as f64 / span;
                self.lr * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
            }
        }
    }

    /// How many windows of each batch come from the source and from the target dataset:
    /// `target_share` of `batch_size` rounded, at least one of each (Algorithm 1, line 9).
    pub fn batch_split(&self) -> (usize, usize) {
        let b = self.batch_size.max(2);
        let target = ((b as f64 * f64::from(self.target_share)).round() as usize).clamp(1, b - 1);
        (b - target, target)
    }
}

/// The default of [`DenoiserStageConfig::target_share`]: the paper's 1:1 batch.
fn half() -> f32 {
    0.5
}

/// Whether `share` is [`half`]: a config at the default leaves the field out.
fn is_half(share: &f32) -> bool {
    *share == half()
}

/// Changes to a preset's [`TrainConfig`] (the training command's flags): each value given
/// replaces the config's ([`TrainConfig::with_overrides`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrainOverrides {
    /// Context set (ablation).
    pub context_set: Option<ContextSet>,
    /// Seed of initialisation, batches, noise and dropout.
    pub seed: Option<u64>,
    /// The denoiser's updates.
    pub denoiser_steps: Option<usize>,
    /// The classifier's and the inverse model's updates (both, exactly: the classifier's
    /// `until_auc` is dropped).
    pub context_steps: Option<usize>,
}

/// Everything one run of Algorithm 1 needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Env variant name (written to the bundle; checked against datasets' `env` metadata).
    pub env: String,
    /// Source dataset (HDF5, D4RL layout).
    pub source: PathBuf,
    /// Target dataset (HDF5, D4RL layout).
    pub target: PathBuf,
    /// Run directory.
    pub run_dir: PathBuf,
    /// Size preset of the networks.
    pub preset: Preset,
    /// Context set (ablation).
    pub context_set: ContextSet,
    /// Seed of initialisation, batches, noise and dropout.
    pub seed: u64,
    /// Horizon override (default: the preset's).
    #[serde(default)]
    pub horizon: Option<usize>,
    /// U-Net base width override (default: the preset's, 16 at `cpu`; Diffuser: 32). The
    /// level widths are this times the preset's `dim_mults`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unet_dim: Option<usize>,
    /// Diffusion steps override (default: the preset's).
    #[serde(default)]
    pub diffusion_steps: Option<usize>,
    /// Predict epsilon instead of x0.
    #[serde(default)]
    pub predict_epsilon: bool,
    /// Guidance weight stored as the bundle's default.
    pub guidance: f32,
    /// Dynamics classifier stage.
    pub classifier: MlpStageConfig,
    /// Inverse model stage.
    pub inverse: MlpStageConfig,
    /// Denoiser stage.
    pub denoiser: DenoiserStageConfig,
    /// Steps between log lines.
    pub log_every: usize,
    /// Steps between checkpoints.
    pub checkpoint_every: usize,
}

/// `cpu` preset: denoiser updates on hopper and walker2d (from the learning curves,
/// docs/recipe.md: 400-470 training CPU-s a run at this count, on one core here).
pub const CPU_DENOISER_STEPS: usize = 30_000;

/// `cpu` preset: denoiser updates on halfcheetah, whose horizon-4 U-Net costs about half as
/// much per update: the same training CPU as [`CPU_DENOISER_STEPS`] buys on the other envs
/// (400-440 CPU-s a run), and 60,000 beat 30,000 on all three headline seeds (docs/recipe.md).
pub const CPU_DENOISER_STEPS_CHEETAH: usize = 60_000;

/// The `cpu` preset's denoiser updates for `env`: the same training CPU on every env.
pub fn cpu_denoiser_steps(env: &str) -> usize {
    if Preset::is_cheetah(env) {
        CPU_DENOISER_STEPS_CHEETAH
    } else {
        CPU_DENOISER_STEPS
    }
}

/// `cpu` preset: the planning horizon on walker2d. Horizon 8 beat the U-Net preset's 16 on
/// walker2d-foot-length at the same 30,000 updates and about three-quarters of the training CPU,
/// and was higher on walker2d-foot-gear and walker2d-thigh-action as well; hopper-foot-friction
/// lost with it and hopper keeps 16 (docs/recipe.md, "The planning horizon on hopper and
/// walker2d").
pub const CPU_HORIZON_WALKER: usize = 8;

/// The `cpu` preset's horizon for `env` where it departs from the U-Net preset's
/// ([`Preset::horizon`]): [`CPU_HORIZON_WALKER`] on walker2d, none elsewhere.
pub fn cpu_horizon(env: &str) -> Option<usize> {
    Preset::is_walker(env).then_some(CPU_HORIZON_WALKER)
}

/// `cpu` preset: the U-Net's base width on walker2d and halfcheetah. On walker2d, horizon 8
/// halved the cost per update and width 32 spends that back (308-394 training CPU-s a run at
/// [`CPU_DENOISER_STEPS`]); it beat width 16 on all three walker2d settings at three seeds
/// (walker2d-foot-gear 54.5 against 35.2). On halfcheetah, three trainings of its three
/// settings at width 32 (three seeds each, three revisions, the last Table 1's cells) were
/// higher than the width-16 cells at w = 0.9 on all three settings each time
/// (halfcheetah-total-mass +5.9, +5.7 and +7.4, torso-size +1.1, +0.9 and +2.0, control-range
/// +0.1 each) at 315-606 training CPU-s a run. Hopper keeps the
/// preset's 16 (width 32 lost hopper-foot-friction by 17 points); docs/recipe.md, "The U-Net's
/// width and the batch size" and "halfcheetah at width 32 and guidance 1.5".
pub const CPU_UNET_DIM_WIDE: usize = 32;

/// The `cpu` preset's U-Net base width for `env` where it departs from the U-Net preset's
/// ([`Preset::unet`]): [`CPU_UNET_DIM_WIDE`] on walker2d and halfcheetah, none on hopper.
pub fn cpu_unet_dim(env: &str) -> Option<usize> {
    (Preset::is_walker(env) || Preset::is_cheetah(env)).then_some(CPU_UNET_DIM_WIDE)
}

/// `cpu` preset: the EMA's decay, applied every [`CPU_EMA_EVERY`] updates from
/// [`CPU_EMA_START`]: a time constant of about 1,000 updates, a few percent of the run (an EMA
/// sized to the run; without one the final weights swung from checkpoint to checkpoint).
pub const CPU_EMA_DECAY: f32 = 0.99;

/// `cpu` preset: updates between EMA updates.
pub const CPU_EMA_EVERY: usize = 10;

/// `cpu` preset: the first EMA update.
pub const CPU_EMA_START: usize = 1_000;

/// `cpu` preset: classifier and inverse-model updates each.
pub const CPU_CONTEXT_STEPS: usize = 3_000;

/// `cpu` preset: the classifier fits on past [`CPU_CONTEXT_STEPS`] until its in-sample AUC
/// reaches 0.99 (checked every 1,000 updates, at most 30,000). Where 3,000 updates already
/// separate the domains (AUC 0.99-1.0 on seven of the nine settings) nothing changes; more
/// updates there saturate the dynamics score and cost hopper-foot-friction; where they do not
/// (walker2d-foot-gear 0.954, hopper-torso-stiffness 0.815) the longer fit is the measured gain
/// of docs/recipe.md ("The classifier's budget").
pub const CPU_CLASSIFIER_UNTIL_AUC: AucStop = AucStop {
    auc: 0.99,
    check_every: 1_000,
    max_steps: 30_000,
};

impl TrainConfig {
    /// Defaults of `preset` (paper: Diffuser's and the paper's numbers; cpu: the recipe
    /// measured on this machine, [`cpu_denoiser_steps`] updates at lr 1e-3 with an EMA sized
    /// to the run and the return context scaled to the target data; tiny: for tests).
    pub fn new(
        env: &str,
        source: PathBuf,
        target: PathBuf,
        run_dir: PathBuf,
        preset: Preset,
    ) -> Self {
        let (cls_steps, den_steps, batch, log_every, ckpt) = match preset {
            Preset::Tiny => (40, 30, 8, 5, 10),
            Preset::Cpu => (CPU_CONTEXT_STEPS, cpu_denoiser_steps(env), 32, 100, 500),
            Preset::Paper => (200_000, 1_000_000, 32, 1_000, 10_000),
        };
        let mlp = MlpStageConfig {
            steps: cls_steps,
            batch_size: if preset == Preset::Tiny { 32 } else { 256 },
            lr: 1e-3,
            hidden: preset.context_hidden(),
            until_auc: None,
        };
        TrainConfig {
            env: env.to_string(),
            source,
            target,
            run_dir,
            preset,
            context_set: ContextSet::RDsId,
            seed: 0,
            horizon: match preset {
                Preset::Cpu => cpu_horizon(env),
                Preset::Tiny | Preset::Paper => None,
            },
            unet_dim: match preset {
                Preset::Cpu => cpu_unet_dim(env),
                Preset::Tiny | Preset::Paper => None,
            },
            diffusion_steps: None,
            predict_epsilon: false,
            guidance: 0.9,
            classifier: MlpStageConfig {
                until_auc: (preset == Preset::Cpu).then_some(CPU_CLASSIFIER_UNTIL_AUC),
                ..mlp.clone()
            },
            inverse: mlp,
            denoiser: DenoiserStageConfig {
                steps: den_steps,
                batch_size: batch,
                // Diffuser's lr 2e-4 and EMA (0.995 every 10 updates, from update 2,000) are sized
                // for 1M updates; at the cpu budget that EMA shipped weights thousands of updates
                // old and the smaller lr had not converged (docs/method-diagnostics.md). The cpu
                // preset's EMA has a time constant of about 1,000 updates instead: with none the
                // final weights swung from checkpoint to checkpoint, and this one took the paired
                // runs of docs/recipe.md from 42.8 to 78.5 (hopper) and 16.3 / 20.9 to 64.8 / 58.6
                // (walker2d) at 30,000 updates.
                lr: if preset == Preset::Paper { 2e-4 } else { 1e-3 },
                lr_schedule: LrSchedule::Constant,
                lr_warmup: 0,
                grad_clip_norm: Some(1.0),
                ema_decay: match preset {
                    Preset::Paper => 0.995,
                    Preset::Cpu => CPU_EMA_DECAY,
                    Preset::Tiny => 0.995,
                },
                ema_start: match preset {
                    Preset::Paper => 2_000,
                    Preset::Cpu => CPU_EMA_START,
                    Preset::Tiny => den_steps / 10,
                },
                ema_every: if preset == Preset::Cpu {
                    CPU_EMA_EVERY
                } else {
                    10
                },
                context_dropout: 0.5,
                target_share: 0.5,
                context_dropout_mode: ContextDropout::Independent,
                return_gamma: 0.99,
                termination_penalty: 0.0,
                return_floor: ReturnFloor::Penalized,
                dynamics_reference: DynamicsReference::Joint,
                return_reference: crate::context::ReturnReference::Target,
                return_label: crate::context::ReturnLabel::ToGo,
                snapshots: Vec::new(),
            },
            log_every,
            checkpoint_every: ckpt,
        }
    }

    /// Read a config from JSON (unknown fields refused) and validate it.
    pub fn from_json_file(path: &Path) -> Result<Self, ModelError> {
        read_json_config(path, Self::validate)
    }

    /// This config with every value `o` gives in place of its own, validated.
    pub fn with_overrides(mut self, o: &TrainOverrides) -> Result<Self, ModelError> {
        if let Some(c) = o.context_set {
            self.context_set = c;
        }
        if let Some(s) = o.seed {
            self.seed = s;
        }
        if let Some(n) = o.denoiser_steps {
            self.denoiser.steps = n;
        }
        if let Some(n) = o.context_steps {
            // Exactly `n` updates each: a classifier budget by AUC no longer applies.
            self.classifier.steps = n;
            self.classifier.until_auc = None;
            self.inverse.steps = n;
        }
        self.validate()?;
        Ok(self)
    }

    /// The horizon this run uses.
    pub fn horizon(&self) -> usize {
        self.horizon
            .unwrap_or_else(|| self.preset.horizon(&self.env))
    }

    /// The U-Net this run trains for `transition_dim` channels: the preset's shape for its env,
    /// [`TrainConfig::unet_dim`] wide where given.
    pub fn unet(&self, transition_dim: usize) -> UnetConfig {
        let unet = self.preset.unet(&self.env, transition_dim);
        match self.unet_dim {
            Some(dim) => unet.with_dim(dim),
            None => unet,
        }
    }

    /// Check every value before any training starts.
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |m: String| Err(ModelError::Config(m));
        if self.env.trim().is_empty() {
            return bad("env must not be empty".into());
        }
        if self.horizon == Some(0) {
            return bad("horizon must be positive, got 0".into());
        }
        if self.diffusion_steps == Some(0) {
            return bad("diffusion_steps must be positive, got 0".into());
        }
        if !self.guidance.is_finite() {
            return bad(format!("guidance must be finite, got {}", self.guidance));
        }
        for (name, s) in [("classifier", &self.classifier), ("inverse", &self.inverse)] {
            if s.steps == 0 || s.batch_size < 2 {
                return bad(format!(
                    "{name}: steps ({}) must be positive and batch_size ({}) at least 2",
                    s.steps, s.batch_size
                ));
            }
            if !(s.lr.is_finite() && s.lr > 0.0) {
                return bad(format!("{name}.lr must be positive, got {}", s.lr));
            }
            if s.hidden.is_empty() || s.hidden.contains(&0) {
                return bad(format!(
                    "{name}.hidden must be non-empty and positive, got {:?}",
                    s.hidden
                ));
            }
        }
        if self.inverse.until_auc.is_some() {
            return bad("inverse.until_auc: only the classifier's budget can be set by AUC".into());
        }
        if let Some(stop) = &self.classifier.until_auc {
            if !(stop.auc > 0.5 && stop.auc <= 1.0) {
                return bad(format!(
                    "classifier.until_auc.auc must be in (0.5, 1], got {}",
                    stop.auc
                ));
            }
            if stop.check_every == 0 {
                return bad("classifier.until_auc.check_every must be positive, got 0".into());
            }
            if stop.max_steps < self.classifier.steps {
                return bad(format!(
                    "classifier.until_auc.max_steps ({}) must be at least classifier.steps ({})",
                    stop.max_steps, self.classifier.steps
                ));
            }
        }
        let d = &self.denoiser;
        if d.steps == 0 {
            return bad("denoiser.steps must be positive".into());
        }
        if d.batch_size < 2 || !d.batch_size.is_multiple_of(2) {
            return bad(format!(
                "denoiser.batch_size must be even and at least 2 (source and target windows), got {}",
                d.batch_size
            ));
        }
        if !(d.target_share > 0.0 && d.target_share < 1.0) {
            return bad(format!(
                "denoiser.target_share must be in (0, 1), got {}",
                d.target_share
            ));
        }
        if !(d.lr.is_finite() && d.lr > 0.0) {
            return bad(format!("denoiser.lr must be positive, got {}", d.lr));
        }
        if d.lr_warmup >= d.steps.max(1) && d.lr_warmup > 0 {
            return bad(format!(
                "denoiser.lr_warmup must be below denoiser.steps {}, got {}",
                d.steps, d.lr_warmup
            ));
        }
        if !(0.0..=1.0).contains(&d.context_dropout) {
            return bad(format!(
                "denoiser.context_dropout must be in [0, 1], got {}",
                d.context_dropout
            ));
        }
        if !(0.0..=1.0).contains(&d.ema_decay) {
            return bad(format!(
                "denoiser.ema_decay must be in [0, 1], got {}",
                d.ema_decay
            ));
        }
        if d.ema_every == 0 {
            return bad("denoiser.ema_every must be positive".into());
        }
        if let Some(w) = d.snapshots.windows(2).find(|w| w[0] >= w[1]) {
            return bad(format!(
                "denoiser.snapshots must be strictly increasing, got {} then {}",
                w[0], w[1]
            ));
        }
        if let Some(&k) = d.snapshots.iter().find(|&&k| k == 0 || k >= d.steps) {
            return bad(format!(
                "denoiser.snapshots must lie in 1..{} (below denoiser.steps; the final bundle is the last point), got {k}",
                d.steps
            ));
        }
        if !(0.0..=1.0).contains(&d.return_gamma) {
            return bad(format!(
                "denoiser.return_gamma must be in [0, 1], got {}",
                d.return_gamma
            ));
        }
        if !d.termination_penalty.is_finite() {
            return bad(format!(
                "denoiser.termination_penalty must be finite, got {}",
                d.termination_penalty
            ));
        }
        if let Some(c) = d.grad_clip_norm
            && !(c.is_finite() && c > 0.0)
        {
            return bad(format!("denoiser.grad_clip_norm must be positive, got {c}"));
        }
        if self.log_every == 0 || self.checkpoint_every == 0 {
            return bad("log_every and checkpoint_every must be positive".into());
        }
        // The network shape must accept the horizon.
        self.unet(2).validate(self.horizon())?;
        Ok(())
    }
}

/// Read a JSON config of type `T` from `path` (unknown fields refused by `T`) and check it with
/// `validate`; read and parse errors name the file.
pub(crate) fn read_json_config<T: DeserializeOwned>(
    path: &Path,
    validate: impl FnOnce(&T) -> Result<(), ModelError>,
) -> Result<T, ModelError> {
    let text = fs::read_to_string(path)
        .map_err(|e| ModelError::Config(format!("{}: cannot read: {e}", path.display())))?;
    let cfg: T = serde_json::from_str(&text)
        .map_err(|e| ModelError::Config(format!("{}: {e}", path.display())))?;
    validate(&cfg)?;
    Ok(cfg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_dropout_keeps_all_active_contexts_or_none_and_independent_draws_each() {
        let active = [1.0, 1.0, 0.0];
        let mut seq = [0.9_f32, 0.1, 0.7].into_iter();
        let mut keep = Vec::new();
        // Independent: a draw per active context, none for the inactive one.
        ContextDropout::Independent.keep(&active, 0.5, || seq.next().unwrap(), &mut keep);
        assert_eq!(keep, [1.0, 0.0, 0.0]);
        assert_eq!(seq.next(), Some(0.7), "the inactive context took no draw");
        keep.clear();
        ContextDropout::Joint.keep(&active, 0.25, || 0.3, &mut keep);
        assert_eq!(keep, [1.0, 1.0, 0.0]);
        keep.clear();
        ContextDropout::Joint.keep(&active, 0.25, || 0.2, &mut keep);
        assert_eq!(keep, [0.0, 0.0, 0.0]);
        // Configs written before the field read as the paper's independent dropout.
        let cfg = TrainConfig::new("hopper", "s".into(), "t".into(), "r".into(), Preset::Cpu);
        let mut v = serde_json::to_value(&cfg.denoiser).unwrap();
        assert_eq!(v["context_dropout_mode"], "independent");
        v.as_object_mut().unwrap().remove("context_dropout_mode");
        let back: DenoiserStageConfig = serde_json::from_value(v).unwrap();
        assert_eq!(back.context_dropout_mode, ContextDropout::Independent);
    }

    #[test]
    fn the_target_share_splits_each_batch_and_old_configs_read_one_to_one() {
        let cfg = TrainConfig::new("hopper", "s".into(), "t".into(), "r".into(), Preset::Cpu);
        let mut d = cfg.denoiser.clone();
        assert_eq!(d.batch_split(), (d.batch_size / 2, d.batch_size / 2));
        d.batch_size = 32;
        d.target_share = 0.75;
        assert_eq!(d.batch_split(), (8, 24));
        d.target_share = 0.99;
        assert_eq!(d.batch_split(), (1, 31), "the source keeps a window");
        d.target_share = 0.01;
        assert_eq!(d.batch_split(), (31, 1), "the target keeps a window");
        let v = serde_json::to_value(&cfg.denoiser).unwrap();
        assert!(v.get("target_share").is_none(), "the default is left out");
        let back: DenoiserStageConfig = serde_json::from_value(v).unwrap();
        assert_eq!(back.target_share, 0.5);
        let v = serde_json::to_value(&d).unwrap();
        let back: DenoiserStageConfig = serde_json::from_value(v).unwrap();
        assert_eq!(back.target_share, 0.01);
    }

    #[test]
    fn the_cpu_preset_sets_the_classifier_budget_by_auc_and_a_fixed_count_drops_it() {
        let cpu = TrainConfig::new("hopper", "s".into(), "t".into(), "r".into(), Preset::Cpu);
        assert_eq!(cpu.classifier.until_auc, Some(CPU_CLASSIFIER_UNTIL_AUC));
        assert_eq!(cpu.inverse.until_auc, None);
        cpu.validate().expect("the preset is valid");
        for preset in [Preset::Tiny, Preset::Paper] {
            let c = TrainConfig::new("hopper", "s".into(), "t".into(), "r".into(), preset);
            assert_eq!(c.classifier.until_auc, None, "{preset:?}");
        }
        // `--context-steps 50000`: exactly that many, above the rule's cap, and valid.
        let fixed = cpu
            .with_overrides(&TrainOverrides {
                context_steps: Some(50_000),
                ..Default::default()
            })
            .expect("valid");
        assert_eq!(fixed.classifier.steps, 50_000);
        assert_eq!(fixed.classifier.until_auc, None);
        // Configs written before the rule read without it, and write without it.
        let mut v = serde_json::to_value(&fixed.classifier).unwrap();
        assert!(v.get("until_auc").is_none());
        v.as_object_mut().unwrap().remove("until_auc");
        let back: MlpStageConfig = serde_json::from_value(v).unwrap();
        assert_eq!(back.until_auc, None);
    }

    #[test]
    fn the_cpu_preset_plans_walker2d_over_horizon_8_and_the_others_over_the_unet_presets() {
        let horizon = |env: &str, preset| {
            TrainConfig::new(env, "s".into(), "t".into(), "r".into(), preset).horizon()
        };
        assert_eq!(
            horizon("walker2d-foot-length", Preset::Cpu),
            CPU_HORIZON_WALKER
        );
        assert_eq!(horizon("walker2d", Preset::Cpu), 8);
        assert_eq!(horizon("hopper-foot-friction", Preset::Cpu), 16);
        assert_eq!(horizon("halfcheetah-total-mass", Preset::Cpu), 4);
        assert_eq!(horizon("walker2d", Preset::Paper), 32);
        assert_eq!(horizon("walker2d", Preset::Tiny), 8);
        TrainConfig::new("walker2d", "s".into(), "t".into(), "r".into(), Preset::Cpu)
            .validate()
            .expect("the preset is valid");
    }

    #[test]
    fn the_cpu_preset_widens_the_unet_on_walker2d_and_halfcheetah() {
        let unet = |env: &str, preset| {
            TrainConfig::new(env, "s".into(), "t".into(), "r".into(), preset).unet(23)
        };
        let walker = unet("walker2d-foot-gear", Preset::Cpu);
        assert_eq!((walker.dim, walker.groups), (CPU_UNET_DIM_WIDE, 8));
        assert_eq!(
            walker.dim_mults,
            Preset::Cpu.unet("walker2d-foot-gear", 23).dim_mults
        );
        assert_eq!(unet("hopper-foot-friction", Preset::Cpu).dim, 16);
        assert_eq!(
            unet("halfcheetah-total-mass", Preset::Cpu).dim,
            CPU_UNET_DIM_WIDE
        );
        assert_eq!(
            unet("walker2d", Preset::Tiny),
            Preset::Tiny.unet("walker2d", 23)
        );
        // The wide width is written into the run's config, so cells trained before it
        // read as a different config.
        let c = TrainConfig::new("walker2d", "s".into(), "t".into(), "r".into(), Preset::Cpu);
        let v = serde_json::to_value(&c).unwrap();
        assert_eq!(v["unet_dim"], serde_json::json!(CPU_UNET_DIM_WIDE));
        c.validate().expect("the preset is valid");
    }

    #[test]
    fn a_unet_width_widens_every_level_of_the_preset_and_a_bad_one_is_refused() {
        let mut c = TrainConfig::new("hopper", "s".into(), "t".into(), "r".into(), Preset::Cpu);
        let preset = c.unet(14);
        assert_eq!(preset, Preset::Cpu.unet("hopper", 14));
        // Configs without the field read as the preset's width and write without it.
        let v = serde_json::to_value(&c).unwrap();
        assert!(v.get("unet_dim").is_none());
        c.unet_dim = Some(32);
        let wide = c.unet(14);
        assert_eq!((wide.dim, wide.groups), (32, 8));
        assert_eq!(wide.dim_mults, preset.dim_mults);
        c.validate().expect("a width of 32 is valid");
        let back: TrainConfig = serde_json::from_value(serde_json::to_value(&c).unwrap()).unwrap();
        assert_eq!(back.unet_dim, Some(32));
        c.unet_dim = Some(15);
        let err = c.validate().unwrap_err().to_string();
        assert!(err.contains("unet.dim"), "{err}");
    }

    #[test]
    fn the_return_label_defaults_to_the_return_to_go_in_configs_and_bundles_without_it() {
        use crate::context::{ContextStats, ReturnLabel};
        let cfg = TrainConfig::new("hopper", "s".into(), "t".into(), "r".into(), Preset::Cpu);
        assert_eq!(cfg.denoiser.return_label, ReturnLabel::ToGo);
        let mut v = serde_json::to_value(&cfg.denoiser).unwrap();
        v["return_label"] = "episode".into();
        let ep: DenoiserStageConfig = serde_json::from_value(v.clone()).unwrap();
        assert_eq!(ep.return_label, ReturnLabel::Episode);
        v.as_object_mut().unwrap().remove("return_label");
        let old: DenoiserStageConfig = serde_json::from_value(v).unwrap();
        assert_eq!(old.return_label, ReturnLabel::ToGo);
        // Bundles: the default is left out (older bundles' stats are unchanged), episode kept.
        let mut stats = ContextStats::identity(3);
        assert!(
            serde_json::to_value(&stats)
                .unwrap()
                .get("return_label")
                .is_none()
        );
        stats.return_label = ReturnLabel::Episode;
        let json = serde_json::to_value(&stats).unwrap();
        assert_eq!(json["return_label"], "episode");
        let back: ContextStats = serde_json::from_value(json).unwrap();
        assert_eq!(back, stats);
    }

    #[test]
    fn the_cosine_schedule_warms_up_peaks_and_decays_to_zero_and_constant_stays() {
        let mut cfg =
            TrainConfig::new("hopper", "s".into(), "t".into(), "r".into(), Preset::Cpu).denoiser;
        cfg.steps = 1000;
        assert_eq!(cfg.lr_at(0), cfg.lr);
        assert_eq!(cfg.lr_at(999), cfg.lr);
        cfg.lr_schedule = LrSchedule::Cosine;
        cfg.lr_warmup = 100;
        assert!((cfg.lr_at(0) - cfg.lr / 100.0).abs() < 1e-12);
        assert!((cfg.lr_at(99) - cfg.lr).abs() < 1e-12);
        assert!((cfg.lr_at(100) - cfg.lr).abs() < 1e-12);
        assert!((cfg.lr_at(550) - cfg.lr / 2.0).abs() < 1e-12);
        assert!(cfg.lr_at(999) < cfg.lr * 1e-4);
        let lrs: Vec<f64> = (100..1000).map(|s| cfg.lr_at(s)).collect();
        assert!(lrs.windows(2).all(|w| w[1] <= w[0]));
        // Configs written before the schedule existed read as constant.
        let mut old = serde_json::to_value(&cfg).unwrap();
        let o = old.as_object_mut().unwrap();
        o.remove("lr_schedule");
        o.remove("lr_warmup");
        let old: DenoiserStageConfig = serde_json::from_value(old).unwrap();
        assert_eq!(old.lr_schedule, LrSchedule::Constant);
        assert_eq!(old.lr_warmup, 0);
        let json = serde_json::to_value(&cfg).unwrap();
        assert_eq!(json["lr_schedule"], "cosine");
        let back: DenoiserStageConfig = serde_json::from_value(json).unwrap();
        assert_eq!(back, cfg);
    }
}
