//! The value-guided Diffuser baseline (Janner et al. 2022), its training half: the
//! unconditional denoiser and the value model fitted on the source data, on the target data, or
//! on source then fine-tuned on target, written as a bundle that
//! [`offdyn_planner::diffuser::ValueGuidedPlanner`] serves. The bundle format, guided sampling
//! and the planner are re-exported here from `offdyn_planner::diffuser`.
//!
//! # Training run directory
//! `config.json`, `provenance.json`, `metrics.jsonl`, `loss_<stage>.png`,
//! `checkpoints/<stage>/` (the helpers of [`crate::train`]), `bundle/` and `summary.json`.
//! Stages: `denoiser` and `value` on the pre-training data, then `denoiser-ft` and `value-ft`
//! on target for [`DiffuserMode::Finetune`]. Fine-tuning starts from the pre-trained (EMA)
//! weights with a fresh Adam state.

pub use offdyn_planner::diffuser::*;

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Device, Tensor};
use offdyn_data::{Dataset, Normalizer, ReturnScale, window_returns};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::ModelError;
use crate::bundle::{FORMAT_VERSION, WeightFile, write_json_atomic};
use crate::diffusion::{LossBatch, diffusion_loss};
use crate::nn::{tensor2, tensor3, to_vec};
use crate::params::{Ema, collect_params, write_params};
use crate::planner::PlannerKind;
use crate::preset::Preset;
use crate::train::{
    LossWindow, Prepared, RunDir, RunOptions, StageState, adam, check_dataset, dataset_entry,
    fit_normalizers_over, hash_str, load_into, open_run, plot_stage, read_dataset,
    read_json_config, read_state, record_to_bytes, resume_progress, save_checkpoint, save_progress,
    window_row, with_params,
};
use crate::unet::{N_CONTEXTS, TemporalUnet};
use crate::value::{ValueBatch, ValueConfig, ValueNet, value_loss};

// ---------------------------------------------------------------------------------------------
// Training.

/// Settings of one network's training (denoiser or value model).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetStageConfig {
    /// Optimizer updates of the (pre-)training stage (Diffuser: 1e6 denoiser, 2e5 value).
    pub steps: usize,
    /// Optimizer updates of target fine-tuning ([`DiffuserMode::Finetune`]; the paper: 10,000).
    pub finetune_steps: usize,
    /// Batch size (Diffuser: 32).
    pub batch_size: usize,
    /// Adam learning rate (Diffuser: 2e-4).
    pub lr: f64,
    /// Gradient clipping by global norm; `None` for none.
    pub grad_clip_norm: Option<f32>,
    /// EMA decay (Diffuser: 0.995 for the denoiser); `None` keeps the final weights.
    pub ema_decay: Option<f32>,
    /// First step of the EMA; before it the EMA copies the weights (Diffuser: 2000).
    pub ema_start: usize,
    /// EMA update period (Diffuser: 10).
    pub ema_every: usize,
}

/// Changes to a preset's [`DiffuserTrainConfig`] (the training command's flags): each value
/// given replaces the config's ([`DiffuserTrainConfig::with_overrides`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DiffuserOverrides {
    /// Seed of initialisation, batches and noise.
    pub seed: Option<u64>,
    /// The denoiser's (pre-)training updates.
    pub steps: Option<usize>,
    /// The value model's (pre-)training updates.
    pub value_steps: Option<usize>,
    /// The fine-tuning updates of both networks (`finetune` mode).
    pub finetune_steps: Option<usize>,
    /// The default number of candidate plans per request written into the bundle.
    pub candidates: Option<usize>,
}

/// Everything one Diffuser training run needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiffuserTrainConfig {
    /// Env variant name (checked against the datasets' metadata).
    pub env: String,
    /// What to train on.
    pub mode: DiffuserMode,
    /// Source dataset (needed by `source` and `finetune`).
    pub source: Option<PathBuf>,
    /// Target dataset (needed by `target` and `finetune`).
    pub target: Option<PathBuf>,
    /// Run directory.
    pub run_dir: PathBuf,
    /// Size preset.
    pub preset: Preset,
    /// Seed of initialisation, batches and noise.
    pub seed: u64,
    /// Discount of the value target (Diffuser's value config: 0.997; here 0.99 like the
    /// method's return context).
    pub discount: f32,
    /// Added to the reward of every terminal transition before the value targets are computed
    /// (Diffuser's locomotion config: -100; configs written before this field: 0).
    #[serde(default)]
    pub termination_penalty: f32,
    /// Denoiser training.
    pub denoiser: NetStageConfig,
    /// Value-model training.
    pub value: NetStageConfig,
    /// Hidden width of the value head.
    pub value_head_hidden: usize,
    /// Guidance defaults written into the bundle.
    pub guide: GuideConfig,
    /// Steps between log lines.
    pub log_every: usize,
    /// Steps between checkpoints.
    pub checkpoint_every: usize,
}

impl DiffuserTrainConfig {
    /// Defaults of `preset`: `paper` has Diffuser's hyperparameters (its `config/locomotion.py`:
    /// batch 32, lr 2e-4, EMA 0.995 from step 2000 every 10, 1e6 denoiser updates; 2e5 value
    /// updates, 64 candidates) and the paper's 10,000 fine-tuning updates; `cpu` is sized for
    /// this machine; `tiny` for tests. Every preset takes Diffuser's guidance overrides for
    /// `env` (hopper: scale 1e-4, t_stopgrad 4; halfcheetah: scale 1e-3, t_stopgrad 4).
    pub fn new(
        env: &str,
        mode: DiffuserMode,
        source: Option<PathBuf>,
        target: Option<PathBuf>,
        run_dir: PathBuf,
        preset: Preset,
    ) -> Self {
        let (den, val, ft_den, ft_val, batch, cands, log_every, ckpt) = match preset {
            Preset::Tiny => (30, 30, 10, 10, 8, 2, 5, 10),
            Preset::Cpu => (4_000, 2_000, 1_000, 500, 32, 4, 100, 500),
            Preset::Paper => (1_000_000, 200_000, 10_000, 10_000, 32, 64, 1_000, 10_000),
        };
        let lr = if preset == Preset::Tiny { 1e-3 } else { 2e-4 };
        // Paper: Diffuser's EMA (0.995 every 10 updates, a time constant of 2,000 updates,
        // from update 2,000). Smaller runs: an EMA sized to the run (0.98 every 10 updates, a
        // time constant of 500, from a quarter of the run), so the shipped weights are not an
        // average reaching back over half of it.
        let (ema_decay, ema_start) = if preset == Preset::Paper {
            (0.995, 2_000)
        } else {
            (0.98, den / 4)
        };
        let mut guide = GuideConfig::diffuser(preset.diffusion().n_steps, cands);
        // Diffuser's per-dataset overrides of the guidance (`config/locomotion.py`, for the
        // medium-expert datasets our source data follows): the gradient of a value model
        // trained on raw returns is scaled down on hopper and halfcheetah.
        match env.split('-').next() {
            Some("hopper") => (guide.scale, guide.t_stopgrad) = (1e-4, 4),
            Some("halfcheetah") => (guide.scale, guide.t_stopgrad) = (1e-3, 4),
            _ => {}
        }
        DiffuserTrainConfig {
            env: env.to_string(),
            mode,
            source,
            target,
            run_dir,
            preset,
            seed: 0,
            discount: 0.99,
            // Diffuser's locomotion config; the cpu budget's runs predate it and keep none.
            termination_penalty: if preset == Preset::Paper { -100.0 } else { 0.0 },
            denoiser: NetStageConfig {
                steps: den,
                finetune_steps: ft_den,
                batch_size: batch,
                lr,
                grad_clip_norm: Some(1.0),
                ema_decay: Some(ema_decay),
                ema_start,
                ema_every: 10,
            },
            value: NetStageConfig {
                steps: val,
                finetune_steps: ft_val,
                batch_size: batch,
                lr,
                grad_clip_norm: Some(1.0),
                ema_decay: None,
                ema_start: 0,
                ema_every: 1,
            },
            value_head_hidden: if preset == Preset::Tiny { 16 } else { 64 },
            guide,
            log_every,
            checkpoint_every: ckpt,
        }
    }

    /// Read a config from JSON (unknown fields refused) and validate it.
    pub fn from_json_file(path: &Path) -> Result<Self, ModelError> {
        read_json_config(path, Self::validate)
    }

    /// This config with every value `o` gives in place of its own, validated.
    pub fn with_overrides(mut self, o: &DiffuserOverrides) -> Result<Self, ModelError> {
        if let Some(s) = o.seed {
            self.seed = s;
        }
        if let Some(n) = o.steps {
            self.denoiser.steps = n;
        }
        if let Some(n) = o.value_steps {
            self.value.steps = n;
        }
        if let Some(n) = o.finetune_steps {
            self.denoiser.finetune_steps = n;
            self.value.finetune_steps = n;
        }
        if let Some(n) = o.candidates {
            self.guide.candidates = n;
        }
        self.validate()?;
        Ok(self)
    }

    /// Check every value before training.
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |m: String| Err(ModelError::Config(m));
        if self.env.trim().is_empty() {
            return bad("env must not be empty".into());
        }
        let need_s = self.mode != DiffuserMode::Target;
        let need_t = self.mode != DiffuserMode::Source;
        if need_s && self.source.is_none() {
            return bad(format!("mode {} needs a source dataset", self.mode.name()));
        }
        if need_t && self.target.is_none() {
            return bad(format!("mode {} needs a target dataset", self.mode.name()));
        }
        if !(self.discount.is_finite() && (0.0..=1.0).contains(&self.discount)) {
            return bad(format!("discount must be in [0, 1], got {}", self.discount));
        }
        if !self.termination_penalty.is_finite() {
            return bad(format!(
                "termination_penalty must be finite, got {}",
                self.termination_penalty
            ));
        }
        for (name, s) in [("denoiser", &self.denoiser), ("value", &self.value)] {
            if s.steps == 0 || s.batch_size == 0 {
                return bad(format!("{name}: steps and batch_size must be positive"));
            }
            if self.mode == DiffuserMode::Finetune && s.finetune_steps == 0 {
                return bad(format!(
                    "{name}.finetune_steps must be positive for finetune"
                ));
            }
            if !(s.lr.is_finite() && s.lr > 0.0) {
                return bad(format!("{name}.lr must be positive, got {}", s.lr));
            }
            if let Some(d) = s.ema_decay
                && !(0.0..=1.0).contains(&d)
            {
                return bad(format!("{name}.ema_decay must be in [0, 1], got {d}"));
            }
            if s.ema_every == 0 {
                return bad(format!("{name}.ema_every must be positive"));
            }
            if let Some(c) = s.grad_clip_norm
                && !(c.is_finite() && c > 0.0)
            {
                return bad(format!("{name}.grad_clip_norm must be positive, got {c}"));
            }
        }
        if self.value_head_hidden == 0 {
            return bad("value_head_hidden must be positive".into());
        }
        if self.log_every == 0 || self.checkpoint_every == 0 {
            return bad("log_every and checkpoint_every must be positive".into());
        }
        self.guide.validate(self.preset.diffusion().n_steps)?;
        self.preset
            .unet(&self.env, 2)
            .validate(self.preset.horizon(&self.env))
    }
}

/// A trained network's stage: what to fit and how.
struct Stage<'a> {
    name: &'a str,
    steps: usize,
    net: &'a NetStageConfig,
}

/// Every float parameter of a module, in visiting order ([`collect_params`]).
type Params = Vec<Vec<f32>>;

/// The windows of one training dataset, with their value targets in `[0, 1]`.
struct TrainData {
    prepared: Prepared,
    values: Vec<f32>,
}

/// What every stage of one Diffuser run trains in: the run directory, the config and the plain
/// (non-autodiff) device the networks are built on.
#[derive(Clone, Copy)]
struct Fit<'a> {
    run: &'a RunDir,
    cfg: &'a DiffuserTrainConfig,
    plain: &'a Device,
}

/// Fit one module for `stage.steps` updates (resumable via [`crate::train`]'s checkpoints):
/// `fresh` builds it on a device, `init` optionally overwrites its initial parameters, `loss`
/// draws a batch and returns the loss. Returns the final (EMA when configured) parameters.
fn fit_stage<M: Module>(
    fit: Fit<'_>,
    stage: &Stage<'_>,
    fresh: &dyn Fn(&Device) -> M,
    init: Option<&[Vec<f32>]>,
    loss: &mut dyn FnMut(&M, &mut ChaCha8Rng, &Device) -> Result<Tensor<1>, ModelError>,
) -> Result<(Vec<Vec<f32>>, serde_json::Value), ModelError> {
    let Fit { run, cfg, plain } = fit;
    let name = stage.name;
    let net = stage.net;
    let dir = run.stage_dir(name);
    let state = read_state(run, name)?;
    if let Some(StageState { done: true, .. }) = state {
        let m = load_into(&dir.join("final.bpk"), fresh(plain))?;
        return Ok((
            collect_params(&m),
            serde_json::json!({"resumed_finished": true}),
        ));
    }
    let device = plain.clone().autodiff();
    device.seed(cfg.seed ^ hash_str(name));
    let mut model = fresh(&device);
    if let Some(p) = init {
        // Through a record, so the parameters stay trainable leaves on the autodiff device
        // (writing tensors into an autodiff module directly would not track them).
        let (m, ok) = write_params(fresh(plain), p);
        if !ok {
            return Err(ModelError::Config(format!(
                "{name}: the pre-trained parameters do not fit the model"
            )));
        }
        let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(record_to_bytes(m)?))
            .map_err(|e| ModelError::Config(format!("{name}: pre-trained record: {e}")))?;
        model = model
            .try_load_record(record)
            .map_err(|e| ModelError::Config(format!("{name}: pre-trained record: {e}")))?;
    }
    let mut optim = adam(net.grad_clip_norm);
    let mut ema = net.ema_decay.map(|d| Ema::new(d, collect_params(&model)));
    let mut start = 0;
    if let Some(s) = state {
        (model, optim) = resume_progress(run, name, s.step, model, optim)?;
        if let Some(e) = ema.as_mut() {
            let m = load_into(&dir.join("ema.bpk"), fresh(plain))?;
            e.reset(collect_params(&m));
        }
        start = s.step;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(
        cfg.seed ^ hash_str(name) ^ (start as u64).wrapping_mul(0x9e37_79b9),
    );
    let to_plain = |values: &[Vec<f32>]| with_params(fresh(plain), values, name);
    let checkpoint = |model: &M,
                      optim: &burn::optim::ModuleOptimizer,
                      ema: &Option<Ema>,
                      step: usize|
     -> Result<(), ModelError> {
        let mut extra = Vec::new();
        if let Some(e) = ema {
            extra.push(("ema.bpk", record_to_bytes(to_plain(&e.values)?)?));
        }
        save_progress(run, name, step, model, optim, extra)
    };
    let bar = run.progress(name, stage.steps, start);
    let mut losses = LossWindow::new(cfg.log_every);
    for step in start..stage.steps {
        if !run.take_step() {
            checkpoint(&model, &optim, &ema, step)?;
            bar.finish_and_clear();
            return Err(ModelError::Paused {
                stage: name.to_string(),
                step,
            });
        }
        let l = loss(&model, &mut rng, &device)?;
        losses.push(to_vec(l.clone())?.first().copied().unwrap_or(f32::NAN));
        let done = step + 1;
        if done.is_multiple_of(cfg.log_every) || done == stage.steps {
            run.log_loss(&bar, name, done, losses.mean())?;
        }
        let grads = GradientsParams::from_grads(l.backward(), &model);
        model = optim.step(net.lr, model, grads);
        if let Some(e) = ema.as_mut() {
            e.track(&model, done, net.ema_start, net.ema_every);
        }
        bar.inc(1);
        if done.is_multiple_of(cfg.checkpoint_every) && done < stage.steps {
            checkpoint(&model, &optim, &ema, done)?;
        }
    }
    bar.finish_and_clear();
    let final_params = match &ema {
        Some(e) if stage.steps >= net.ema_start => e.values.clone(),
        _ => collect_params(&model),
    };
    save_checkpoint(
        run,
        name,
        &[("final.bpk", record_to_bytes(to_plain(&final_params)?)?)],
        &StageState {
            step: stage.steps,
            done: true,
        },
    )?;
    plot_stage(run, name);
    Ok((
        final_params,
        serde_json::json!({"first_loss": losses.first, "final_loss": losses.mean(), "steps": stage.steps}),
    ))
}

/// Draw a batch of `b` windows of `d`: clean trajectories `[b, h, c]` and value targets.
fn draw_windows(
    d: &TrainData,
    b: usize,
    h: usize,
    obs_n: &Normalizer,
    act_n: &Normalizer,
    rng: &mut ChaCha8Rng,
) -> (Vec<f32>, Vec<f32>) {
    let mut x0 = Vec::with_capacity(b * h * (d.prepared.data.obs_dim + d.prepared.data.act_dim));
    let mut v = Vec::with_capacity(b);
    for _ in 0..b {
        let w = rng.random_range(0..d.prepared.windows.len());
        window_row(&d.prepared, w, h, obs_n, act_n, &mut x0);
        v.push(d.values[w]);
    }
    (x0, v)
}

/// Fit the denoiser and the value model on `data` (stages `<prefix>denoiser`,
/// `<prefix>value`), starting from `init` when fine-tuning.
fn fit_both(
    fit: Fit<'_>,
    m: &DiffuserManifest,
    data: &TrainData,
    finetune: bool,
    init: Option<(&Params, &Params)>,
) -> Result<(Params, Params, serde_json::Value), ModelError> {
    let cfg = fit.cfg;
    let (a, h, c) = (m.act_dim, m.horizon, m.obs_dim + m.act_dim);
    let k_steps = m.diffusion.n_steps;
    let (dn, vn) = if finetune {
        ("denoiser-ft", "value-ft")
    } else {
        ("denoiser", "value")
    };
    let pick = |s: &NetStageConfig| if finetune { s.finetune_steps } else { s.steps };
    let (on, an) = (&m.obs_normalizer, &m.act_normalizer);
    let b = cfg.denoiser.batch_size;
    let mut den_loss = |model: &TemporalUnet, rng: &mut ChaCha8Rng, dev: &Device| {
        let (x0, _) = draw_windows(data, b, h, on, an, rng);
        let steps: Vec<usize> = (0..b).map(|_| rng.random_range(0..k_steps)).collect();
        let noise: Vec<f32> = (0..b * h * c).map(|_| rng.sample(StandardNormal)).collect();
        // Eq. 10 with every context dropped: Diffuser's unconditional denoising loss.
        let lb = LossBatch {
            x0: tensor3(x0, [b, h, c], dev),
            context: Tensor::zeros([b, N_CONTEXTS], dev),
            keep: Tensor::zeros([b, N_CONTEXTS], dev),
            steps,
            noise: tensor3(noise, [b, h, c], dev),
        };
        Ok(diffusion_loss(model, &m.diffusion, a, lb))
    };
    let (den, den_report) = fit_stage(
        fit,
        &Stage {
            name: dn,
            steps: pick(&cfg.denoiser),
            net: &cfg.denoiser,
        },
        &|d| m.unet.init(d),
        init.map(|i| i.0.as_slice()),
        &mut den_loss,
    )?;
    let bv = cfg.value.batch_size;
    let mut val_loss = |model: &ValueNet, rng: &mut ChaCha8Rng, dev: &Device| {
        let (x0, v) = draw_windows(data, bv, h, on, an, rng);
        let steps: Vec<usize> = (0..bv).map(|_| rng.random_range(0..k_steps)).collect();
        let noise: Vec<f32> = (0..bv * h * c)
            .map(|_| rng.sample(StandardNormal))
            .collect();
        let vb = ValueBatch {
            x0: tensor3(x0, [bv, h, c], dev),
            steps,
            noise: tensor3(noise, [bv, h, c], dev),
            targets: tensor2(v, [bv, 1], dev),
        };
        Ok(value_loss(model, k_steps, a, vb))
    };
    let (val, val_report) = fit_stage(
        fit,
        &Stage {
            name: vn,
            steps: pick(&cfg.value),
            net: &cfg.value,
        },
        &|d| m.value.init(d),
        init.map(|i| i.1.as_slice()),
        &mut val_loss,
    )?;
    Ok((
        den,
        val,
        serde_json::json!({dn: den_report, vn: val_report}),
    ))
}

/// Train a value-guided Diffuser from in-memory datasets (`source`/`target` as the mode needs;
/// see [`DiffuserTrainConfig::validate`]) and write `<run_dir>/bundle`; returns its path.
/// `dataset_info` goes into the provenance. Resumable: rerunning the same config continues.
pub fn run_diffuser_on(
    cfg: &DiffuserTrainConfig,
    source: Option<Dataset>,
    target: Option<Dataset>,
    dataset_info: serde_json::Value,
    opts: RunOptions,
) -> Result<PathBuf, ModelError> {
    cfg.validate()?;
    let need = |d: Option<Dataset>, what: &str| {
        d.ok_or_else(|| {
            ModelError::Config(format!("mode {} needs the {what} dataset", cfg.mode.name()))
        })
    };
    let (pre, ft) = match cfg.mode {
        DiffuserMode::Source => (need(source, "source")?, None),
        DiffuserMode::Target => (need(target, "target")?, None),
        DiffuserMode::Finetune => (need(source, "source")?, Some(need(target, "target")?)),
    };
    let (o, a) = (pre.obs_dim, pre.act_dim);
    let pre_path = match cfg.mode {
        DiffuserMode::Target => cfg.target.clone(),
        _ => cfg.source.clone(),
    }
    .unwrap_or_default();
    check_dataset(&pre_path, &pre, &cfg.env, o, a)?;
    if let Some(t) = &ft {
        check_dataset(&cfg.target.clone().unwrap_or_default(), t, &cfg.env, o, a)?;
    }
    let (run, provenance, revision) = open_run(
        &cfg.run_dir,
        cfg,
        DiffuserTrainConfig::from_json_file,
        opts,
        cfg.seed,
        dataset_info,
        serde_json::json!({"method": "value-guided Diffuser (Janner et al. 2022)"}),
    )?;

    // Normalizers and the value scale are fitted on everything the model trains on.
    let sets: Vec<&Dataset> = std::iter::once(&pre).chain(&ft).collect();
    let (obs_n, act_n) = fit_normalizers_over(&sets)?;
    let preset = cfg.preset;
    let horizon = preset.horizon(&cfg.env);
    let pre = Prepared::new(pre, horizon, &obs_n, &act_n);
    let ft = ft.map(|t| Prepared::new(t, horizon, &obs_n, &act_n));
    let raw_returns = |p: &Prepared| -> Vec<f32> {
        let (scaled, s) =
            window_returns(&p.data, &p.windows, cfg.discount, cfg.termination_penalty);
        scaled.iter().map(|&r| s.unscale(r)).collect()
    };
    let raw_pre = raw_returns(&pre);
    let raw_ft = ft.as_ref().map(raw_returns).unwrap_or_default();
    let (lo, hi) = raw_pre
        .iter()
        .chain(&raw_ft)
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &v| {
            (l.min(v), h.max(v))
        });
    let value_scale = ReturnScale {
        gamma: cfg.discount,
        min: lo,
        max: hi,
    };
    let to_values = |raw: &[f32]| -> Vec<f32> {
        raw.iter()
            .map(|&r| value_scale.scale(r).clamp(0.0, 1.0))
            .collect()
    };
    let pre = TrainData {
        values: to_values(&raw_pre),
        prepared: pre,
    };
    let ft = ft.map(|p| TrainData {
        values: to_values(&raw_ft),
        prepared: p,
    });

    let diffusion = preset.diffusion();
    let unet = preset.unet(&cfg.env, o + a);
    let manifest = DiffuserManifest {
        format_version: FORMAT_VERSION,
        kind: PlannerKind::ValueGuidedDiffuser,
        env: cfg.env.clone(),
        mode: cfg.mode,
        obs_dim: o,
        act_dim: a,
        horizon,
        preset,
        value: ValueConfig {
            unet: unet.clone(),
            horizon,
            head_hidden: cfg.value_head_hidden,
        },
        unet,
        diffusion,
        value_scale,
        obs_normalizer: obs_n,
        act_normalizer: act_n,
        guide: cfg.guide.clone(),
        weights: DiffuserWeights {
            denoiser: WeightFile::default(),
            value: WeightFile::default(),
        },
        provenance: provenance.clone(),
    };
    manifest.validate()?;

    let plain = opts.backend.device()?;
    let fit = Fit {
        run: &run,
        cfg,
        plain: &plain,
    };
    let (mut den, mut val, report) = fit_both(fit, &manifest, &pre, false, None)?;
    let mut reports = vec![report];
    if let Some(t) = &ft {
        let (d2, v2, r2) = fit_both(fit, &manifest, t, true, Some((&den, &val)))?;
        den = d2;
        val = v2;
        reports.push(r2);
    }
    let (unet_m, ok1) = write_params(manifest.unet.init(&plain), &den);
    let (value_m, ok2) = write_params(manifest.value.init(&plain), &val);
    if !(ok1 && ok2) {
        return Err(ModelError::Config(
            "internal: parameter layout mismatch".into(),
        ));
    }
    let bundle = run.path.join("bundle");
    write_diffuser_bundle(&bundle, &manifest, &unet_m, &value_m)?;
    let summary = serde_json::json!({
        "kind": PlannerKind::ValueGuidedDiffuser,
        "mode": cfg.mode,
        "stages": reports,
        "value_scale": value_scale,
        "bundle": bundle.display().to_string(),
        "git_revision": revision,
    });
    write_json_atomic(&run.path.join("summary.json"), &summary)?;
    Ok(bundle)
}

/// [`run_diffuser_on`] reading (and hashing) the datasets named in `cfg`.
pub fn run_diffuser(cfg: &DiffuserTrainConfig, opts: RunOptions) -> Result<PathBuf, ModelError> {
    cfg.validate()?;
    let read = |p: &Option<PathBuf>,
                used: bool|
     -> Result<(Option<Dataset>, serde_json::Value), ModelError> {
        match p {
            Some(p) if used => {
                let d = read_dataset(p)?;
                let info = dataset_entry(p, &d)?;
                Ok((Some(d), info))
            }
            _ => Ok((None, serde_json::Value::Null)),
        }
    };
    let (s, si) = read(&cfg.source, cfg.mode != DiffuserMode::Target)?;
    let (t, ti) = read(&cfg.target, cfg.mode != DiffuserMode::Source)?;
    run_diffuser_on(
        cfg,
        s,
        t,
        serde_json::json!({"source": si, "target": ti}),
        opts,
    )
}
