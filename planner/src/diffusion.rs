//! DDPM over trajectories: the cosine schedule, the training loss (Eq. 10), first-state
//! inpainting, and the classifier-free guided sampler.
//!
//! Trajectories are `[batch, horizon, act_dim + obs_dim]` with the per-step layout
//! `[action | state]`, in normalized units.

use burn::tensor::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::error::ModelError;
use crate::kernels::Kernels;
use crate::nn::{tensor2, tensor3, to_vec};
use crate::unet::{N_CONTEXTS, TemporalUnet};

/// Diffusion settings stored with a model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiffusionConfig {
    /// Number of diffusion steps K the model is trained with (Diffuser: 20).
    pub n_steps: usize,
    /// Predict the noise (true) or the clean trajectory x0 (false, Diffuser's default).
    pub predict_epsilon: bool,
    /// Loss weight on the first action (Diffuser: 10).
    pub action_weight: f32,
    /// Clamp the predicted x0 to `[-clip, clip]` during sampling; `None` for no clamp
    /// (Diffuser's locomotion setting).
    pub clip_denoised: Option<f32>,
    /// Scale on the noise added in each reverse step (1 = DDPM; Decision Diffuser's
    /// low-temperature sampling uses 0.5). The initial noise is never scaled.
    pub noise_scale: f32,
}

/// The largest noise scale a request may ask for ([`crate::PlanOptions::noise_scale`]).
pub const MAX_NOISE_SCALE: f32 = 10.0;

/// Whether a request's noise scale is one the planner samples with: finite, within
/// `[0, MAX_NOISE_SCALE]` (the one home of the range; the server checks it before queuing).
pub fn noise_scale_in_range(n: f32) -> bool {
    n.is_finite() && (0.0..=MAX_NOISE_SCALE).contains(&n)
}

impl DiffusionConfig {
    /// Check the values are usable.
    pub fn validate(&self) -> Result<(), ModelError> {
        if self.n_steps == 0 {
            return Err(ModelError::Config(
                "diffusion.n_steps must be positive".into(),
            ));
        }
        if !(self.action_weight.is_finite() && self.action_weight >= 0.0) {
            return Err(ModelError::Config(format!(
                "diffusion.action_weight must be finite and >= 0, got {}",
                self.action_weight
            )));
        }
        if let Some(c) = self.clip_denoised
            && !(c.is_finite() && c > 0.0)
        {
            return Err(ModelError::Config(format!(
                "diffusion.clip_denoised must be positive, got {c}"
            )));
        }
        if !(self.noise_scale.is_finite() && self.noise_scale >= 0.0) {
            return Err(ModelError::Config(format!(
                "diffusion.noise_scale must be finite and >= 0, got {}",
                self.noise_scale
            )));
        }
        Ok(())
    }
}

/// The reverse process the sampler runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SamplerKind {
    /// Ancestral DDPM over the (possibly respaced) schedule: the behaviour of every bundle
    /// written before samplers were selectable.
    #[default]
    Ddpm,
    /// DDIM (Song et al. 2021) over a strided subsequence of the trained schedule; `eta = 0`
    /// is deterministic after the initial noise, `eta = 1` is the same process as DDPM.
    Ddim,
}

/// Which sampler to run, and DDIM's `eta`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sampler {
    /// The reverse process.
    pub kind: SamplerKind,
    /// DDIM's noise level in `[0, 1]` (ignored by DDPM): `sigma_i = eta sqrt(beta~_i)`.
    #[serde(default)]
    pub eta: f32,
}

impl Default for Sampler {
    fn default() -> Self {
        Sampler::ddpm()
    }
}

impl Sampler {
    /// Ancestral DDPM.
    pub fn ddpm() -> Self {
        Sampler {
            kind: SamplerKind::Ddpm,
            eta: 0.0,
        }
    }

    /// DDIM with the given `eta`.
    pub fn ddim(eta: f32) -> Self {
        Sampler {
            kind: SamplerKind::Ddim,
            eta,
        }
    }

    /// Check `eta` is usable.
    pub fn validate(&self) -> Result<(), ModelError> {
        if !(self.eta.is_finite() && (0.0..=1.0).contains(&self.eta)) {
            return Err(ModelError::Config(format!(
                "sampler.eta must be within [0, 1], got {}",
                self.eta
            )));
        }
        Ok(())
    }

    /// Short label, e.g. `ddpm` or `ddim(eta=0)`.
    pub fn label(&self) -> String {
        match self.kind {
            SamplerKind::Ddpm => "ddpm".into(),
            SamplerKind::Ddim => format!("ddim(eta={})", self.eta),
        }
    }
}

/// The serving default for a model trained with `n_steps` diffusion steps: `(sampler, steps)`
/// for a bundle manifest's `guidance.sampler` and `guidance.steps`.
///
/// From `n_steps >= 20` on, DDIM with `eta = 0` over `ceil(3 n_steps / 20)` steps (3 of 20):
/// measured closed loop (docs/performance.md, "Fewer steps at equal score"), 20-step cpu-preset
/// models kept 96% (halfcheetah-total-mass) and 139% (hopper-foot-friction) of the 20-step DDPM
/// normalized score at 6.5x and 8.1x its env steps per second. Fewer trained steps were not
/// measured, so they keep DDPM over all `n_steps` (the behaviour of every earlier bundle).
pub fn serving_default(n_steps: usize) -> (Sampler, usize) {
    if n_steps >= 20 {
        (Sampler::ddim(0.0), (3 * n_steps).div_ceil(20))
    } else {
        (Sampler::ddpm(), n_steps)
    }
}

/// Cosine beta schedule (Nichol & Dhariwal) with `s = 0.008`, betas clipped to `[0, 0.999]`:
/// `abar(t) = cos^2(((t/K) + s) / (1 + s) * pi/2) / abar(0)`, `beta_k = 1 - abar(k)/abar(k-1)`.
pub fn cosine_betas(n_steps: usize) -> Vec<f64> {
    let s = 0.008f64;
    let k = n_steps as f64;
    let f = |t: f64| {
        (((t / k) + s) / (1.0 + s) * std::f64::consts::FRAC_PI_2)
            .cos()
            .powi(2)
    };
    let f0 = f(0.0);
    (1..=n_steps)
        .map(|i| {
            let a = f(i as f64) / f0;
            let b = f((i - 1) as f64) / f0;
            (1.0 - a / b).clamp(0.0, 0.999)
        })
        .collect()
}

/// A (possibly respaced) reverse-process schedule: the model steps it visits and the DDPM
/// posterior `q(x_{k-1} | x_k, x0)` coefficients between consecutive visited steps.
#[derive(Debug, Clone, PartialEq)]
pub struct Schedule {
    /// Model step index of each entry, ascending (`0..K` when not respaced).
    pub steps: Vec<usize>,
    /// `abar` at each entry.
    pub alphas_cumprod: Vec<f64>,
    /// `abar` at the previous entry (1 before the first).
    pub alphas_cumprod_prev: Vec<f64>,
}

impl Schedule {
    /// The full K-step schedule.
    pub fn new(n_steps: usize) -> Self {
        Self::respaced(n_steps, n_steps)
    }

    /// `abar_k` for every model step of the full schedule.
    pub fn full_alphas_cumprod(n_steps: usize) -> Vec<f64> {
        let mut acc = 1.0;
        cosine_betas(n_steps)
            .into_iter()
            .map(|b| {
                acc *= 1.0 - b;
                acc
            })
            .collect()
    }

    /// A schedule visiting `visit` of the `n_steps` model steps, evenly spaced and always
    /// including the last (most noisy) step; the posterior between visited steps uses
    /// `beta' = 1 - abar_k / abar_prev` (respaced DDPM).
    pub fn respaced(n_steps: usize, visit: usize) -> Self {
        Self::respaced_to(n_steps, visit, n_steps.max(1) - 1)
    }

    /// [`Schedule::respaced`] over the model steps `0..=top` only (`top < n_steps`): `visit`
    /// of them, evenly spaced, always including `top`. A warm start ([`sample_warm`]) enters
    /// the reverse process at `top`.
    pub fn respaced_to(n_steps: usize, visit: usize, top: usize) -> Self {
        let span = top.min(n_steps.max(1) - 1) + 1;
        let visit = visit.clamp(1, span);
        let full = Self::full_alphas_cumprod(n_steps);
        let steps: Vec<usize> = if visit == span {
            (0..span).collect()
        } else {
            // Evenly spaced, last = top, strictly increasing.
            let mut s: Vec<usize> = (0..visit).map(|i| ((i + 1) * span) / visit - 1).collect();
            s.dedup();
            s
        };
        let alphas_cumprod: Vec<f64> = steps.iter().map(|&k| full[k]).collect();
        let mut alphas_cumprod_prev = vec![1.0];
        alphas_cumprod_prev.extend_from_slice(&alphas_cumprod[..alphas_cumprod.len() - 1]);
        Schedule {
            steps,
            alphas_cumprod,
            alphas_cumprod_prev,
        }
    }

    /// Posterior coefficients at entry `i`: `(c0, ct, log variance)` with
    /// `mean = c0 * x0 + ct * x_k`, the variance clipped below at 1e-20 (DDPM).
    pub fn posterior(&self, i: usize) -> (f64, f64, f64) {
        let ac = self.alphas_cumprod[i];
        let acp = self.alphas_cumprod_prev[i];
        let beta = 1.0 - ac / acp;
        let alpha = 1.0 - beta;
        let c0 = beta * acp.sqrt() / (1.0 - ac);
        let ct = (1.0 - acp) * alpha.sqrt() / (1.0 - ac);
        let var = beta * (1.0 - acp) / (1.0 - ac);
        (c0, ct, var.max(1e-20).ln())
    }

    /// DDIM update at entry `i`: `(a, b, sigma)` with
    /// `x_prev = a x0 + b x_k + sigma z`. With `eps = (x_k - sqrt(abar) x0) / sqrt(1 - abar)`
    /// the update is `sqrt(abar_prev) x0 + sqrt(1 - abar_prev - sigma^2) eps + sigma z`,
    /// `sigma = eta sqrt((1 - abar_prev) / (1 - abar) (1 - abar / abar_prev))`; at `eta = 1`
    /// these are the DDPM posterior's coefficients ([`Schedule::posterior`]).
    pub fn ddim(&self, i: usize, eta: f64) -> (f64, f64, f64) {
        let ac = self.alphas_cumprod[i];
        let acp = self.alphas_cumprod_prev[i];
        let var = ((1.0 - acp) / (1.0 - ac) * (1.0 - ac / acp)).max(0.0);
        let sigma = eta * var.sqrt();
        let b = (1.0 - acp - sigma * sigma).max(0.0).sqrt() / (1.0 - ac).sqrt();
        let a = acp.sqrt() - b * ac.sqrt();
        (a, b, sigma)
    }
}

/// Classifier-free guidance, `out = uncond + w (cond - uncond)`.
///
/// This is Decision Diffuser's form. The seed paper writes `(1 + w) eps_c + eps_0`, which read
/// literally does not reduce to the conditional model at any w; we read it as a typo of this
/// form (Ajay et al. 2023). With x0 prediction the same combination is applied to the
/// predicted x0, which is equivalent because eps is affine in x0 at a fixed x_k.
pub fn cfg_combine(cond: Tensor<3>, uncond: Tensor<3>, w: f32) -> Tensor<3> {
    uncond.clone() + (cond - uncond) * w
}

/// Inpainting: overwrite the first state of every trajectory with `state0` (`[batch, obs]`).
pub fn inpaint(x: Tensor<3>, state0: Tensor<2>, act_dim: usize) -> Tensor<3> {
    let [b, _, c] = x.dims();
    let obs = c - act_dim;
    x.slice_assign([0..b, 0..1, act_dim..c], state0.reshape([b, 1, obs]))
}

/// Per-element loss weights `[horizon, transition]`: 1 everywhere, `action_weight` on the first
/// action (Diffuser).
pub fn loss_weights(
    horizon: usize,
    act_dim: usize,
    obs_dim: usize,
    action_weight: f32,
) -> Vec<f32> {
    let c = act_dim + obs_dim;
    let mut w = vec![1.0f32; horizon * c];
    for v in w.iter_mut().take(act_dim) {
        *v = action_weight;
    }
    w
}

/// One training batch for the denoiser.
pub struct LossBatch {
    /// Clean trajectories `[batch, horizon, transition]`.
    pub x0: Tensor<3>,
    /// Contexts `[batch, 3]`.
    pub context: Tensor<2>,
    /// Context keep mask `[batch, 3]` (after dropout).
    pub keep: Tensor<2>,
    /// Diffusion step per row, in `0..K`.
    pub steps: Vec<usize>,
    /// Standard normal noise, same shape as `x0`.
    pub noise: Tensor<3>,
}

/// The forward process `q(x_k | x0)` of Eq. 10's training on a batch: row `i` at model step
/// `steps[i]` of the `n_steps` schedule, `x_k = sqrt(abar_k) x0 + sqrt(1 - abar_k) noise`, with
/// the first state inpainted with the true one. Returns `x_k` and that first state
/// `[batch, obs]`.
pub fn forward_process(
    x0: Tensor<3>,
    noise: Tensor<3>,
    steps: &[usize],
    n_steps: usize,
    act_dim: usize,
) -> (Tensor<3>, Tensor<2>) {
    let device = x0.device();
    let [b, _, c] = x0.dims();
    let full = Schedule::full_alphas_cumprod(n_steps);
    let sa: Vec<f32> = steps.iter().map(|&k| full[k].sqrt() as f32).collect();
    let s1: Vec<f32> = steps
        .iter()
        .map(|&k| (1.0 - full[k]).sqrt() as f32)
        .collect();
    let sa = tensor3(sa, [b, 1, 1], &device);
    let s1 = tensor3(s1, [b, 1, 1], &device);
    let state0 = x0
        .clone()
        .slice([0..b, 0..1, act_dim..c])
        .reshape([b, c - act_dim]);
    let xk = x0 * sa + noise * s1;
    (inpaint(xk, state0.clone(), act_dim), state0)
}

/// Eq. 10: the conditional diffusion loss, `E || target - model(x_k, k, y) ||^2` weighted by
/// [`loss_weights`], where `target` is the noise (epsilon prediction) or x0 (Diffuser's x0
/// prediction), `x_k = sqrt(abar_k) x0 + sqrt(1 - abar_k) eps`, and the first state of `x_k`
/// (and of the x0 prediction) is inpainted with the true first state.
pub fn diffusion_loss(
    model: &TemporalUnet,
    cfg: &DiffusionConfig,
    act_dim: usize,
    batch: LossBatch,
) -> Tensor<1> {
    diffusion_loss_with(model, cfg, act_dim, batch, Kernels::default())
}

/// [`diffusion_loss`] with a chosen implementation of the U-Net's layers.
pub fn diffusion_loss_with(
    model: &TemporalUnet,
    cfg: &DiffusionConfig,
    act_dim: usize,
    batch: LossBatch,
    kernels: Kernels,
) -> Tensor<1> {
    let device = batch.x0.device();
    let [_, h, c] = batch.x0.dims();
    let (xk, state0) = forward_process(
        batch.x0.clone(),
        batch.noise.clone(),
        &batch.steps,
        cfg.n_steps,
        act_dim,
    );
    let mut out = model.forward_with(kernels, xk, &batch.steps, batch.context, batch.keep);
    let target = if cfg.predict_epsilon {
        batch.noise
    } else {
        out = inpaint(out, state0, act_dim);
        batch.x0
    };
    let w = tensor3(
        loss_weights(h, act_dim, c - act_dim, cfg.action_weight),
        [1, h, c],
        &device,
    );
    let err = (out - target).powi_scalar(2) * w;
    err.mean()
}

/// The shape of a trajectory: `horizon` rows of one transition, `[action | observation]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dims {
    /// Action entries per row.
    pub act_dim: usize,
    /// Observation entries per row.
    pub obs_dim: usize,
    /// Rows per trajectory.
    pub horizon: usize,
}

impl Dims {
    /// Values per row, `act_dim + obs_dim`.
    pub fn transition(&self) -> usize {
        self.act_dim + self.obs_dim
    }
}

/// The reverse process's fixed parts: the denoiser, its diffusion config, the trajectory shape
/// and the device the rows are sampled on.
#[derive(Clone, Copy)]
pub struct Denoiser<'a> {
    /// The denoising U-Net.
    pub model: &'a TemporalUnet,
    /// Its diffusion config (steps, schedule, prediction target, clipping).
    pub cfg: &'a DiffusionConfig,
    /// The trajectory shape.
    pub dims: Dims,
    /// Where the rows are sampled.
    pub device: &'a Device,
}

/// What the guided sampler needs for one batch of rows.
pub struct SampleSpec<'a> {
    /// Normalized first states, `rows * obs_dim`.
    pub state0: &'a [f32],
    /// Context per row.
    pub context: &'a [[f32; N_CONTEXTS]],
    /// Keep mask per row for the conditional pass (the unconditional pass drops all).
    pub keep: [f32; N_CONTEXTS],
    /// Guidance weight w.
    pub guidance: f32,
    /// Reverse steps to take (a strided subsequence of the K trained steps when fewer).
    pub steps: usize,
    /// The reverse process.
    pub sampler: Sampler,
}

/// Sample trajectories with classifier-free guidance (DDPM or DDIM, [`SampleSpec::sampler`]), the conditional and unconditional passes
/// in one batch, the first state inpainted after every reverse step. `rngs[i]` draws all noise
/// of row `i`, so a row's plan depends only on its own seed. Returns `rows * horizon * (act +
/// obs)` normalized values.
pub fn sample(
    den: &Denoiser<'_>,
    spec: &SampleSpec<'_>,
    rngs: &mut [ChaCha8Rng],
) -> Result<Vec<f32>, ModelError> {
    check_spec(spec, rngs.len(), den.dims.obs_dim)?;
    let sched = Schedule::respaced(den.cfg.n_steps, spec.steps);
    let x = draw_noise(rngs, den.dims.horizon * den.dims.transition(), 1.0);
    reverse(den, spec, &sched, x, rngs)
}

/// One generator per row, row `i` seeded `seeds[i]` (so a row's plan depends only on its seed).
pub fn seeded_rngs(seeds: &[u64]) -> Vec<ChaCha8Rng> {
    seeds
        .iter()
        .map(|&s| ChaCha8Rng::seed_from_u64(s))
        .collect()
}

/// `rows * per_row` standard normal values times `scale`, row `i` drawn from `rngs[i]`.
pub fn draw_noise(rngs: &mut [ChaCha8Rng], per_row: usize, scale: f32) -> Vec<f32> {
    let mut v = Vec::with_capacity(rngs.len() * per_row);
    for rng in rngs.iter_mut() {
        for _ in 0..per_row {
            let z: f32 = rng.sample(StandardNormal);
            v.push(z * scale);
        }
    }
    v
}

/// Split trajectory rows `[horizon, act | obs]` into `(states, actions)`, `horizon` rows each.
pub fn split_trajectory(
    traj: &[f32],
    horizon: usize,
    act_dim: usize,
    obs_dim: usize,
) -> (Vec<f32>, Vec<f32>) {
    let c = act_dim + obs_dim;
    let mut states = Vec::with_capacity(horizon * obs_dim);
    let mut actions = Vec::with_capacity(horizon * act_dim);
    for t in 0..horizon {
        actions.extend_from_slice(&traj[t * c..t * c + act_dim]);
        states.extend_from_slice(&traj[t * c + act_dim..(t + 1) * c]);
    }
    (states, actions)
}

/// Append the trajectory rows `[horizon, act | obs]` of `states` and `actions` (`horizon` rows
/// each) to `out`: the inverse of [`split_trajectory`].
pub fn join_trajectory(
    states: &[f32],
    actions: &[f32],
    horizon: usize,
    act_dim: usize,
    obs_dim: usize,
    out: &mut Vec<f32>,
) {
    for t in 0..horizon {
        out.extend_from_slice(&actions[t * act_dim..(t + 1) * act_dim]);
        out.extend_from_slice(&states[t * obs_dim..(t + 1) * obs_dim]);
    }
}

/// Shift a normalized plan `[horizon, transition]` forward by `shift` rows (the actions
/// executed since it was made): row `t` becomes row `t + shift`, and the freed tail repeats
/// the last row. `shift = 0` returns the plan unchanged.
pub fn shift_plan(prev: &[f32], horizon: usize, transition: usize, shift: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(horizon * transition);
    for t in 0..horizon {
        let src = (t + shift).min(horizon.saturating_sub(1));
        out.extend_from_slice(&prev[src * transition..(src + 1) * transition]);
    }
    out
}

/// Warm-started sampling: re-enter the reverse process from earlier plans instead of noise.
///
/// `init` holds one normalized trajectory per row (the previous plan already shifted with
/// [`shift_plan`]). With `noise_steps = n >= 1` each row is re-noised to model step
/// `t = n - 1` of the trained schedule, `x_t = sqrt(abar_t) init + sqrt(1 - abar_t) z`
/// (the forward process `q(x_t | x0)` of Eq. 10's training), its first state inpainted, and
/// then denoised with `min(spec.steps, n)` reverse steps of `spec.sampler` evenly spaced over
/// model steps `t..=0` ([`Schedule::respaced_to`]). `n = 0` takes no reverse step and calls no
/// model: it returns `init` with the first state inpainted, exactly. `n = K` with
/// `spec.steps` steps is a cold plan whose initial noise is shrunk by `sqrt(1 - abar_{K-1})`
/// around `sqrt(abar_{K-1}) init` (nearly pure noise under the cosine schedule).
pub fn sample_warm(
    den: &Denoiser<'_>,
    spec: &SampleSpec<'_>,
    init: &[f32],
    noise_steps: usize,
    rngs: &mut [ChaCha8Rng],
) -> Result<Vec<f32>, ModelError> {
    let Dims {
        act_dim,
        obs_dim,
        horizon,
    } = den.dims;
    let (cfg, device) = (den.cfg, den.device);
    let rows = check_spec(spec, rngs.len(), obs_dim)?;
    let c = act_dim + obs_dim;
    if init.len() != rows * horizon * c {
        return Err(ModelError::Request(format!(
            "warm start got {} trajectory values for {rows} rows of {horizon} x {c}",
            init.len()
        )));
    }
    if noise_steps > cfg.n_steps {
        return Err(ModelError::Request(format!(
            "warm start noise steps {noise_steps} out of range 0..={}",
            cfg.n_steps
        )));
    }
    if noise_steps == 0 {
        let state0 = tensor2(spec.state0.to_vec(), [rows, obs_dim], device);
        let x = tensor3(init.to_vec(), [rows, horizon, c], device);
        return to_vec(inpaint(x, state0, act_dim));
    }
    let top = noise_steps - 1;
    let abar = Schedule::full_alphas_cumprod(cfg.n_steps)[top];
    let (sa, s1) = (abar.sqrt() as f32, (1.0 - abar).sqrt() as f32);
    let z = draw_noise(rngs, horizon * c, 1.0);
    let x: Vec<f32> = init
        .iter()
        .zip(&z)
        .map(|(&x0, &e)| sa * x0 + s1 * e)
        .collect();
    let sched = Schedule::respaced_to(cfg.n_steps, spec.steps.min(noise_steps), top);
    reverse(den, spec, &sched, x, rngs)
}

/// `spec` fits `rows` rows of noise and its sampler is usable; returns `rows`.
fn check_spec(spec: &SampleSpec<'_>, rows: usize, obs_dim: usize) -> Result<usize, ModelError> {
    if spec.state0.len() != rows * obs_dim || spec.context.len() != rows {
        return Err(ModelError::Request(format!(
            "sampler got {} rows of noise, {} state values and {} contexts",
            rows,
            spec.state0.len(),
            spec.context.len()
        )));
    }
    spec.sampler.validate()?;
    Ok(rows)
}

/// One reverse step from `x` given the denoiser's output `out` at a schedule entry whose
/// `abar` is `abar`: the predicted clean trajectory (from the predicted noise, or `out` itself
/// for x0 prediction; clamped when `cfg.clip_denoised`), then
/// `x_prev = a x0 + b x (+ sd noise_scale z)` with `(a, b, sd) = coef`, `z` drawn from `rngs`
/// row by row only when `noisy`, and the first state inpainted with `state0`.
#[allow(clippy::too_many_arguments)]
pub fn reverse_step(
    cfg: &DiffusionConfig,
    abar: f64,
    x: Tensor<3>,
    out: Tensor<3>,
    coef: (f64, f64, f64),
    noisy: bool,
    rngs: &mut [ChaCha8Rng],
    state0: &Tensor<2>,
) -> Tensor<3> {
    let mut x0 = if cfg.predict_epsilon {
        x.clone() * (1.0 / abar).sqrt() as f32 - out * (1.0 / abar - 1.0).sqrt() as f32
    } else {
        out
    };
    if let Some(clip) = cfg.clip_denoised {
        x0 = x0.clamp(-clip, clip);
    }
    let (a, b, sd) = coef;
    let [rows, horizon, c] = x.dims();
    let act_dim = c - state0.dims()[1];
    let device = x.device();
    let mean = x0 * a as f32 + x * b as f32;
    let x = if noisy {
        let sd = sd as f32 * cfg.noise_scale;
        mean + tensor3(
            draw_noise(rngs, horizon * c, sd),
            [rows, horizon, c],
            &device,
        )
    } else {
        mean
    };
    inpaint(x, state0.clone(), act_dim)
}

/// Fewest rows per part when [`reverse`] splits a batch across rayon's threads.
const SPLIT_MIN_ROWS: usize = 2;

/// The guided reverse process over `sched` from `x` (`rows * horizon * transition`, at the
/// schedule's last entry), the first state inpainted before the first and after every step.
///
/// Rows never interact (the U-Net, its GroupNorm and every step are per row, and row `i`'s
/// noise comes from `rngs[i]` alone), so a batch of at least `2 * SPLIT_MIN_ROWS` rows is cut
/// into contiguous parts, one per thread of rayon's pool, sampled at once and joined in order.
/// burn flex runs the small per-step tensor ops of one batch on one core; the parts put the
/// second core to work on large batches (docs/service.md), with one hand-off per plan.
/// A row's plan is the same in any batch up to float rounding. It is bitwise its lone plan
/// while the batch stays on the lone plan's kernels; rows move by up to 1e-4 once a larger
/// batch switches a convolution to one of Winograd's forms (`crate::kernels::winograd`, from 64
/// positions per level) or a matmul's blocking changes with its size. The committed default
/// model (halfcheetah, cpu preset) is bitwise at 8 requests and moves by 9.3e-5 at 32
/// (`models/examples/batch_scaling.rs --check-rows` measures it).
fn reverse(
    den: &Denoiser<'_>,
    spec: &SampleSpec<'_>,
    sched: &Schedule,
    x: Vec<f32>,
    rngs: &mut [ChaCha8Rng],
) -> Result<Vec<f32>, ModelError> {
    use rayon::prelude::*;
    let Dims {
        act_dim,
        obs_dim,
        horizon,
    } = den.dims;
    let run = |spec: &SampleSpec<'_>, x: Vec<f32>, rngs: &mut [ChaCha8Rng]| {
        reverse_rows(den, spec, sched, x, rngs)
    };
    let rows = rngs.len();
    let parts = rayon::current_num_threads().min(rows / SPLIT_MIN_ROWS);
    if parts < 2 {
        return run(spec, x, rngs);
    }
    let per = rows.div_ceil(parts);
    let row_len = horizon * (act_dim + obs_dim);
    let jobs: Vec<_> = rngs
        .chunks_mut(per)
        .zip(x.chunks(per * row_len))
        .enumerate()
        .map(|(p, (rngs, x))| {
            let (lo, hi) = (p * per, p * per + rngs.len());
            let part = SampleSpec {
                state0: &spec.state0[lo * obs_dim..hi * obs_dim],
                context: &spec.context[lo..hi],
                ..*spec
            };
            (part, x.to_vec(), rngs)
        })
        .collect();
    let outs: Vec<Vec<f32>> = jobs
        .into_par_iter()
        .map(|(part, x, rngs)| run(&part, x, rngs))
        .collect::<Result<_, _>>()?;
    Ok(outs.concat())
}

/// [`reverse`] on the calling thread, all rows in one U-Net batch per step.
fn reverse_rows(
    den: &Denoiser<'_>,
    spec: &SampleSpec<'_>,
    sched: &Schedule,
    x: Vec<f32>,
    rngs: &mut [ChaCha8Rng],
) -> Result<Vec<f32>, ModelError> {
    let Denoiser {
        model,
        cfg,
        dims: Dims {
            act_dim,
            obs_dim,
            horizon,
        },
        device,
    } = *den;
    let rows = rngs.len();
    let c = act_dim + obs_dim;
    let state0 = tensor2(spec.state0.to_vec(), [rows, obs_dim], device);
    let mut x = tensor3(x, [rows, horizon, c], device);
    x = inpaint(x, state0.clone(), act_dim);

    let guided = spec.guidance != 1.0 && spec.keep.iter().any(|&k| k > 0.0);
    let (context, keep, nrows) = {
        let mut ctx: Vec<f32> = spec.context.iter().flatten().copied().collect();
        let mut keep: Vec<f32> = (0..rows).flat_map(|_| spec.keep).collect();
        if guided {
            ctx.extend_from_within(..);
            keep.extend(std::iter::repeat_n(0.0, rows * N_CONTEXTS));
        }
        let n = if guided { 2 * rows } else { rows };
        (
            tensor2(ctx, [n, N_CONTEXTS], device),
            tensor2(keep, [n, N_CONTEXTS], device),
            n,
        )
    };

    // The context half of the embedding is the same at every step: computed once per plan.
    let ctx = model.context_embedding(context, keep);
    for i in (0..sched.steps.len()).rev() {
        let k = sched.steps[i];
        let input = if guided {
            Tensor::cat(vec![x.clone(), x.clone()], 0)
        } else {
            x.clone()
        };
        let out = model.forward_cached(input, &vec![k; nrows], &ctx)?;
        let out = if guided {
            let cond = out.clone().narrow(0, 0, rows);
            let uncond = out.narrow(0, rows, rows);
            cfg_combine(cond, uncond, spec.guidance)
        } else {
            out
        };
        let coef = match spec.sampler.kind {
            SamplerKind::Ddpm => {
                let (c0, ct, logvar) = sched.posterior(i);
                (c0, ct, (0.5 * logvar).exp())
            }
            SamplerKind::Ddim => sched.ddim(i, f64::from(spec.sampler.eta)),
        };
        // DDIM with eta = 0 adds no noise and draws none.
        let noisy = i > 0 && (spec.sampler.kind == SamplerKind::Ddpm || coef.2 > 0.0);
        let abar = sched.alphas_cumprod[i];
        x = reverse_step(cfg, abar, x, out, coef, noisy, rngs, &state0);
    }
    to_vec(x)
}
