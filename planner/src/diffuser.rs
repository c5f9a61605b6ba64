//! The value-guided Diffuser baseline (Janner et al. 2022), its planning half: an unconditional
//! temporal U-Net over trajectory windows, a value model ([`crate::value`]) and gradient
//! guidance at sampling. Its trainer (on the source data, on the target data, or on source then
//! fine-tuned on target) is `offdyn_models::diffuser`, which writes the bundle read here.
//!
//! # Model
//! The denoiser is the method's [`TemporalUnet`] with every context dropped (the keep mask is
//! all zeros in training and sampling, so only its learned null embedding enters): Diffuser's
//! unconditional U-Net, trained with the same loss ([`crate::diffusion::diffusion_loss`], Eq. 10
//! with no condition). The value model is trained with [`crate::value::value_loss`] on the window's discounted
//! return-to-go, min-max scaled into `[0, 1]` over the training windows.
//!
//! # Guided sampling ([`guided_sample`])
//! Diffuser's Eq. 3 guides each reverse step with the value gradient,
//! `p(x_{k-1} | x_k, O) ~ N(mu + Sigma g, Sigma)`, `g = grad_x J(x_k, k)`. As in Diffuser's code
//! (`n_step_guided_p_sample`) this is done by `n_guide_steps` gradient steps on `x_k` before the
//! posterior mean is computed: `x_k <- x_k + scale * Sigma_k * grad_x J(x_k, k)`, `J` in raw
//! return units (our value model predicts scaled returns; `GuideSpec::value_range`) (with
//! `scale_grad_by_std`; `scale * grad` without), no guidance at steps `k < t_stopgrad`, and the
//! current state inpainted at t = 0 of the plan after every update and every reverse step.
//! The gradient is taken on burn's autodiff backend over the same flex device. With several
//! candidates per request the plan with the highest predicted value `J(x_0, 0)` is kept
//! (Diffuser's `sort_by_values`).
//!
//! # Serving
//! [`ValueGuidedPlanner`] implements [`Planner`] with kind
//! [`PlannerKind::ValueGuidedDiffuser`]. A request's `context` is ignored (Diffuser has none);
//! its `guidance` is the value-gradient `scale`.
//!
//! # Bundle (`manifest.json` with `"kind": "value_guided_diffuser"`)
//! `manifest.json` ([`DiffuserManifest`]), `denoiser.bpk` (EMA weights) and `value.bpk`, each
//! hashed in the manifest, written to a temporary sibling directory and renamed into place.
//!

use std::fs;
use std::path::Path;

use crate::normalize::{Normalizer, ReturnScale};
use burn::module::Module;
use burn::tensor::{Device, Tensor};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::api::{
    CandidateRows, ModelInfo, Plan, PlanJob, PlanRequest, Planner, PlannerKind, check_count,
    check_state, collect_plans, finish_plan, group_by, refuse_options_and_warm, request_err,
};
use crate::backend::Backend;
use crate::bundle::{
    MANIFEST_FILE, WeightFile, bundle_err, check_header, check_normalizers, load_module,
    read_manifest_with, record_bytes, weight_file, write_dir_atomic, write_manifest,
};
use crate::diffusion::{
    DiffusionConfig, Dims, Schedule, draw_noise, inpaint, reverse_step, seeded_rngs,
    split_trajectory,
};
use crate::error::ModelError;
use crate::nn::{tensor2, tensor3, to_vec};
use crate::preset::Preset;
use crate::unet::{N_CONTEXTS, TemporalUnet, UnetConfig};
use crate::value::{ValueConfig, ValueNet};

/// Denoiser weights file of a Diffuser bundle.
pub const DENOISER_FILE: &str = "denoiser.bpk";
/// Value-model weights file of a Diffuser bundle.
pub const VALUE_FILE: &str = "value.bpk";

/// What a Diffuser is trained on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum DiffuserMode {
    /// Source data only (Table 1's Diffuser-Source).
    Source,
    /// Target data only (Diffuser-Target).
    Target,
    /// Source pre-training, then target fine-tuning (Diffuser-FT).
    Finetune,
}

impl DiffuserMode {
    /// `source`, `target` or `finetune`.
    pub fn name(self) -> &'static str {
        match self {
            DiffuserMode::Source => "source",
            DiffuserMode::Target => "target",
            DiffuserMode::Finetune => "finetune",
        }
    }
}

/// Value-guidance settings (Diffuser's `config/locomotion.py` `plan` section).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GuideConfig {
    /// Gradient scale (Diffuser: 0.1); a request's `guidance` overrides it.
    pub scale: f32,
    /// Gradient steps per reverse step (Diffuser: 2).
    pub n_guide_steps: usize,
    /// No guidance at diffusion steps `k < t_stopgrad` (Diffuser: 2).
    pub t_stopgrad: usize,
    /// Multiply the gradient by the posterior variance (Diffuser: true).
    pub scale_grad_by_std: bool,
    /// Default reverse steps (at most the trained K; fewer means respaced DDPM).
    pub steps: usize,
    /// Default candidate plans per request, ranked by predicted value (Diffuser: 64).
    pub candidates: usize,
    /// Largest candidates per request accepted.
    pub max_candidates: usize,
}

impl GuideConfig {
    /// Diffuser's defaults with `candidates` plans and `steps` reverse steps.
    pub fn diffuser(steps: usize, candidates: usize) -> Self {
        GuideConfig {
            scale: 0.1,
            n_guide_steps: 2,
            t_stopgrad: 2,
            scale_grad_by_std: true,
            steps,
            candidates,
            max_candidates: 64,
        }
    }

    /// Checks the settings against a model trained with `n_steps` diffusion steps.
    pub fn validate(&self, n_steps: usize) -> Result<(), ModelError> {
        let bad = |m: String| Err(ModelError::Config(m));
        if !(self.scale.is_finite() && self.scale >= 0.0) {
            return bad(format!(
                "guide.scale must be finite and >= 0, got {}",
                self.scale
            ));
        }
        if self.steps == 0 || self.steps > n_steps {
            return bad(format!(
                "guide.steps {} must be in 1..={n_steps}",
                self.steps
            ));
        }
        if self.candidates == 0 || self.candidates > self.max_candidates {
            return bad(format!(
                "guide.candidates {} must be in 1..=max_candidates {}",
                self.candidates, self.max_candidates
            ));
        }
        Ok(())
    }
}

/// Weight files of a Diffuser bundle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiffuserWeights {
    /// The denoiser ([`DENOISER_FILE`]).
    pub denoiser: WeightFile,
    /// The value model ([`VALUE_FILE`]).
    pub value: WeightFile,
}

/// `manifest.json` of a value-guided Diffuser bundle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiffuserManifest {
    /// Bundle format version.
    pub format_version: u32,
    /// Always [`PlannerKind::ValueGuidedDiffuser`].
    pub kind: PlannerKind,
    /// Env variant the model was trained for.
    pub env: String,
    /// What it was trained on.
    pub mode: DiffuserMode,
    /// Observation dimension.
    pub obs_dim: usize,
    /// Action dimension.
    pub act_dim: usize,
    /// Planning horizon H.
    pub horizon: usize,
    /// Size preset.
    pub preset: Preset,
    /// Denoiser shape.
    pub unet: UnetConfig,
    /// Diffusion settings.
    pub diffusion: DiffusionConfig,
    /// Value model shape.
    pub value: ValueConfig,
    /// Raw discounted return-to-go range mapped to value `[0, 1]`.
    pub value_scale: ReturnScale,
    /// Observation normalizer (fitted on the training data).
    pub obs_normalizer: Normalizer,
    /// Action normalizer.
    pub act_normalizer: Normalizer,
    /// Guidance defaults.
    pub guide: GuideConfig,
    /// Weight files.
    pub weights: DiffuserWeights,
    /// Command, config, datasets, steps, seed, git revision.
    pub provenance: serde_json::Value,
}

impl DiffuserManifest {
    /// Check the manifest is self-consistent.
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |m: String| Err(ModelError::Config(m));
        check_header(
            self.format_version,
            self.kind,
            PlannerKind::ValueGuidedDiffuser,
            "a value-guided Diffuser",
            self.obs_dim,
            self.act_dim,
        )?;
        if self.unet.transition_dim != self.obs_dim + self.act_dim
            || self.value.unet.transition_dim != self.obs_dim + self.act_dim
        {
            return bad(format!(
                "unet/value transition_dim must be obs_dim {} + act_dim {}",
                self.obs_dim, self.act_dim
            ));
        }
        if self.value.horizon != self.horizon {
            return bad(format!(
                "value.horizon {} != horizon {}",
                self.value.horizon, self.horizon
            ));
        }
        self.unet.validate(self.horizon)?;
        self.value.validate()?;
        self.diffusion.validate()?;
        let (o, a) = (self.obs_dim, self.act_dim);
        check_normalizers(&self.obs_normalizer, &self.act_normalizer, o, a)?;
        self.guide.validate(self.diffusion.n_steps)
    }

    /// The service-facing description (`default_guidance` is the value-gradient scale; the
    /// context set is `none`: contexts in requests are ignored).
    pub fn info(&self, name: &str) -> ModelInfo {
        ModelInfo {
            name: name.to_string(),
            kind: PlannerKind::ValueGuidedDiffuser,
            env: self.env.clone(),
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            horizon: self.horizon,
            default_steps: self.guide.steps,
            max_steps: self.diffusion.n_steps,
            default_guidance: self.guide.scale,
            default_noise_scale: self.diffusion.noise_scale,
            default_candidate_rule: None,
            preset: self.preset.name().to_string(),
            context_set: "none".into(),
            provenance: serde_json::json!({
                "mode": self.mode,
                "guidance": "value gradient (Diffuser); request contexts are ignored, \
                             guidance = gradient scale",
                "guide": self.guide,
                "training": self.provenance,
            }),
            state_bounds: Some(crate::api::StateBounds::of_normalizer(&self.obs_normalizer)),
        }
    }
}

/// The `kind` field of the `manifest.json` in `dir`, without validating the rest (so a loader
/// can dispatch on it).
pub fn manifest_kind(dir: &Path) -> Result<PlannerKind, ModelError> {
    let path = dir.join(MANIFEST_FILE);
    let text = fs::read_to_string(&path)
        .map_err(|e| bundle_err(&path, format!("cannot read manifest: {e}")))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| bundle_err(&path, format!("invalid JSON: {e}")))?;
    let kind = v
        .get("kind")
        .ok_or_else(|| bundle_err(&path, "manifest has no `kind` field"))?;
    serde_json::from_value(kind.clone())
        .map_err(|e| bundle_err(&path, format!("unknown kind {kind}: {e}")))
}

/// Write a Diffuser bundle atomically (temporary sibling directory, then rename; an existing
/// bundle at `dir` is replaced). Fills in the manifest's weight hashes.
pub fn write_diffuser_bundle(
    dir: &Path,
    manifest: &DiffuserManifest,
    unet: &TemporalUnet,
    value: &ValueNet,
) -> Result<(), ModelError> {
    write_dir_atomic(dir, |tmp| {
        let mut m = manifest.clone();
        let ub = record_bytes(unet.clone(), &tmp.join(DENOISER_FILE))?;
        let vb = record_bytes(value.clone(), &tmp.join(VALUE_FILE))?;
        m.weights = DiffuserWeights {
            denoiser: weight_file(tmp, DENOISER_FILE, &ub, unet.num_params())?,
            value: weight_file(tmp, VALUE_FILE, &vb, value.num_params())?,
        };
        m.validate()?;
        write_manifest(tmp, &m)
    })
}

/// Read and validate the manifest of the Diffuser bundle at `dir`.
pub fn read_diffuser_manifest(dir: &Path) -> Result<DiffuserManifest, ModelError> {
    read_manifest_with(dir, DiffuserManifest::validate)
}

// ---------------------------------------------------------------------------------------------
// Guided sampling.

/// Guidance of one sampling call.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GuideSpec {
    /// Gradient scale (0 = unguided Diffuser sampling).
    pub scale: f32,
    /// Gradient steps per reverse step.
    pub n_guide_steps: usize,
    /// No guidance below this diffusion step.
    pub t_stopgrad: usize,
    /// Scale the gradient by the posterior variance.
    pub scale_grad_by_std: bool,
    /// Reverse steps to take.
    pub steps: usize,
    /// Factor from the value model's output to raw discounted return: `max - min` of the
    /// training windows' returns. Our value model predicts returns scaled into [0, 1];
    /// Diffuser's predicts raw returns, so its gradient (and the meaning of `scale`) is this
    /// many times ours. 1 keeps the scaled units.
    pub value_range: f32,
}

/// Sampled plans with their predicted values.
#[derive(Debug, Clone, PartialEq)]
pub struct GuidedPlans {
    /// Normalized trajectories, `rows * horizon * (act + obs)`.
    pub trajectories: Vec<f32>,
    /// Predicted value `J(x_0, 0)` of each row's final plan.
    pub values: Vec<f32>,
}

/// `grad_x sum_rows J(x, k)` on burn's autodiff backend: `x` (plain) is lifted to an autodiff
/// leaf; the value model's parameters enter as constants.
fn value_grad(value: &ValueNet, x: &Tensor<3>, k: usize) -> Result<Tensor<3>, ModelError> {
    let rows = x.dims()[0];
    let xa = x.clone().autodiff().require_grad();
    let v = value.forward(xa.clone(), &vec![k; rows]).sum();
    let grads = v.backward();
    xa.grad(&grads)
        .map(|g| g.without_autodiff())
        .ok_or_else(|| ModelError::Request("value guidance: no gradient for the plan".into()))
}

/// Predicted values `J(x, k)` of every row of `x`.
pub fn predict_values(value: &ValueNet, x: Tensor<3>, k: usize) -> Result<Vec<f32>, ModelError> {
    let rows = x.dims()[0];
    to_vec(value.forward(x, &vec![k; rows]))
}

/// The networks [`guided_sample`] plans with and the shape of their trajectories.
#[derive(Debug, Clone, Copy)]
pub struct GuidedModel<'a> {
    /// The unconditional denoiser.
    pub unet: &'a TemporalUnet,
    /// The value model whose gradient guides.
    pub value: &'a ValueNet,
    /// The diffusion schedule the denoiser was trained with.
    pub diffusion: &'a DiffusionConfig,
    /// The trajectory shape.
    pub dims: Dims,
}

/// Diffuser's guided reverse process (module docs): unconditional denoiser, `n_guide_steps`
/// value-gradient steps on `x_k` per reverse step (Eq. 3 of Janner et al.), DDPM posterior,
/// first state inpainted throughout. `rngs[i]` draws all noise of row `i`.
pub fn guided_sample(
    model: GuidedModel<'_>,
    state0: &[f32],
    guide: &GuideSpec,
    rngs: &mut [ChaCha8Rng],
    device: &Device,
) -> Result<GuidedPlans, ModelError> {
    let GuidedModel {
        unet,
        value,
        diffusion: cfg,
        dims,
    } = model;
    let Dims {
        act_dim,
        obs_dim,
        horizon,
    } = dims;
    let rows = rngs.len();
    let c = act_dim + obs_dim;
    if state0.len() != rows * obs_dim {
        return Err(ModelError::Request(format!(
            "sampler got {rows} rows of noise and {} state values",
            state0.len()
        )));
    }
    let sched = Schedule::respaced(cfg.n_steps, guide.steps);
    let s0 = tensor2(state0.to_vec(), [rows, obs_dim], device);
    let mut x = inpaint(
        tensor3(
            draw_noise(rngs, horizon * c, 1.0),
            [rows, horizon, c],
            device,
        ),
        s0.clone(),
        act_dim,
    );
    // The unconditional denoiser: every context dropped.
    let ctx = Tensor::<2>::zeros([rows, N_CONTEXTS], device);
    let keep = Tensor::<2>::zeros([rows, N_CONTEXTS], device);
    // The context half of the embedding is the same at every step: computed once per plan.
    let ctx_emb = unet.context_embedding(ctx, keep);
    for i in (0..sched.steps.len()).rev() {
        let k = sched.steps[i];
        let (c0, ct, logvar) = sched.posterior(i);
        // Eq. 3 (Janner et al.): move x_k up the value gradient before the posterior mean.
        if guide.scale > 0.0 && k >= guide.t_stopgrad {
            let var = if guide.scale_grad_by_std {
                logvar.exp() as f32
            } else {
                1.0
            };
            for _ in 0..guide.n_guide_steps {
                let g = value_grad(value, &x, k)?;
                // In raw-return units, as Diffuser's value model (see `GuideSpec::value_range`).
                x = inpaint(
                    x + g * (guide.scale * guide.value_range * var),
                    s0.clone(),
                    act_dim,
                );
            }
        }
        let out = unet.forward_cached(x.clone(), &vec![k; rows], &ctx_emb)?;
        let coef = (c0, ct, (0.5 * logvar).exp());
        x = reverse_step(cfg, sched.alphas_cumprod[i], x, out, coef, i > 0, rngs, &s0);
    }
    let values = predict_values(value, x.clone(), 0)?;
    Ok(GuidedPlans {
        trajectories: to_vec(x)?,
        values,
    })
}

// ---------------------------------------------------------------------------------------------
// The planner.

/// The value-guided Diffuser behind the [`Planner`] trait.
#[derive(Debug)]
pub struct ValueGuidedPlanner {
    info: ModelInfo,
    manifest: DiffuserManifest,
    unet: TemporalUnet,
    value: ValueNet,
    device: Device,
}

impl ValueGuidedPlanner {
    /// Load the bundle at `dir` on the flex backend under the service name `name`; refuses a
    /// missing or corrupt manifest or weights, naming the file.
    pub fn load(dir: &Path, name: &str) -> Result<Self, ModelError> {
        Self::load_on(dir, name, Backend::Flex)
    }

    /// [`ValueGuidedPlanner::load`] on `backend` (refused if this build lacks it).
    pub fn load_on(dir: &Path, name: &str, backend: Backend) -> Result<Self, ModelError> {
        let device = backend.device()?;
        let manifest = read_diffuser_manifest(dir)?;
        let unet = load_module(dir, &manifest.weights.denoiser, manifest.unet.init(&device))?;
        let value = load_module(dir, &manifest.weights.value, manifest.value.init(&device))?;
        Ok(ValueGuidedPlanner {
            info: manifest.info(name),
            manifest,
            unet,
            value,
            device,
        })
    }

    /// The bundle manifest.
    pub fn manifest(&self) -> &DiffuserManifest {
        &self.manifest
    }

    /// Sample `seeds.len()` normalized plans from normalized first states with guidance
    /// `scale`; returns the plans and their predicted values.
    pub fn sample_normalized(
        &self,
        state0: &[f32],
        seeds: &[u64],
        steps: usize,
        scale: f32,
    ) -> Result<GuidedPlans, ModelError> {
        let m = &self.manifest;
        let mut rngs = seeded_rngs(seeds);
        let spec = GuideSpec {
            scale,
            n_guide_steps: m.guide.n_guide_steps,
            t_stopgrad: m.guide.t_stopgrad,
            scale_grad_by_std: m.guide.scale_grad_by_std,
            steps,
            value_range: (m.value_scale.max - m.value_scale.min).max(1e-8),
        };
        let model = GuidedModel {
            unet: &self.unet,
            value: &self.value,
            diffusion: &m.diffusion,
            dims: Dims {
                act_dim: m.act_dim,
                obs_dim: m.obs_dim,
                horizon: m.horizon,
            },
        };
        guided_sample(model, state0, &spec, &mut rngs, &self.device)
    }
}

impl Planner for ValueGuidedPlanner {
    fn info(&self) -> &ModelInfo {
        &self.info
    }

    fn plan(&mut self, jobs: &[PlanJob]) -> Result<Vec<Plan>, ModelError> {
        refuse_options_and_warm(jobs, &self.info.name)?;
        let requests: Vec<&PlanRequest> = jobs.iter().map(|j| &j.request).collect();
        let m = &self.manifest;
        let (a, o, h) = (m.act_dim, m.obs_dim, m.horizon);
        let c = a + o;
        // Validate, then group requests by (steps, scale): usually all of them share both.
        let mut checked = Vec::with_capacity(requests.len());
        for (i, r) in requests.iter().enumerate() {
            check_state(i, &r.state, o, &self.info.name)?;
            let steps = check_count(
                i,
                "steps",
                r.steps.unwrap_or(m.guide.steps),
                m.diffusion.n_steps,
            )?;
            let scale = r.guidance.unwrap_or(m.guide.scale);
            if !(scale.is_finite() && (0.0..=100.0).contains(&scale)) {
                return Err(request_err(
                    i,
                    format!("guidance (value-gradient scale) {scale} must be within [0, 100]"),
                ));
            }
            let cands = r.candidates.unwrap_or(m.guide.candidates);
            let cands = check_count(i, "candidates", cands, m.guide.max_candidates)?;
            checked.push((steps, scale, cands));
        }
        let groups = group_by(
            checked
                .iter()
                .map(|&(steps, scale, _)| (steps, scale.to_bits())),
        );
        let mut plans: Vec<Option<Plan>> = vec![None; requests.len()];
        for ((steps, sbits), members) in groups {
            let mut rows = CandidateRows::default();
            for &i in &members {
                rows.push(i, requests[i], &m.obs_normalizer, checked[i].2);
            }
            let sampled =
                self.sample_normalized(&rows.state0, &rows.seeds, steps, f32::from_bits(sbits))?;
            for &i in &members {
                // Diffuser's sort_by_values: the plan with the highest predicted value.
                let row = rows
                    .best(i, &sampled.values)
                    .ok_or_else(|| request_err(i, "no candidate".into()))?;
                let traj = &sampled.trajectories[row * h * c..(row + 1) * h * c];
                let (states, actions) = split_trajectory(traj, h, a, o);
                plans[i] = Some(finish_plan(
                    states,
                    actions,
                    &m.obs_normalizer,
                    &m.act_normalizer,
                    &requests[i].state,
                    a,
                    PlannerKind::ValueGuidedDiffuser,
                ));
            }
        }
        collect_plans(plans)
    }
}
