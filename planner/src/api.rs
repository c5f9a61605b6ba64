//! The `Planner` trait: what the planning service needs from any trained model.
//!
//! Domain types only; the server converts its prost types to and from these at its edge.

use crate::normalize::Normalizer;
use serde::{Deserialize, Serialize};

/// The target context of the paper: `y = [return 1, dynamics score 1, inverse context 0]`.
pub const TARGET_CONTEXT: [f32; 3] = [1.0, 1.0, 0.0];

/// What kind of model answered a plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlannerKind {
    /// The paper's conditional diffusion planner (classifier-free guidance over contexts).
    ConditionalDiffusion,
    /// Diffuser with a learned value model and gradient guidance.
    ValueGuidedDiffuser,
    /// A one-step policy (CQL, BCQ, SAC): the "plan" is a single action.
    Policy,
}

/// How far from its training data a request's state may lie, in standard deviations of the
/// model's state normalizer: each component must be within `shift ± STATE_LIMIT_STD * scale`.
/// Training states lie within about 10 of them; a state 1e38 away would overflow the
/// network's arithmetic into a non-finite plan.
pub const STATE_LIMIT_STD: f32 = 100.0;

/// The per-component range of states a model accepts (see [`STATE_LIMIT_STD`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateBounds {
    /// Smallest accepted value of each component.
    pub low: Vec<f32>,
    /// Largest accepted value of each component.
    pub high: Vec<f32>,
}

impl StateBounds {
    /// `shift ± STATE_LIMIT_STD * |scale|` of a state normalizer.
    pub fn of_normalizer(n: &Normalizer) -> Self {
        let (low, high) = n
            .shift
            .iter()
            .zip(&n.scale)
            .map(|(s, c)| {
                let r = STATE_LIMIT_STD * c.abs();
                (s - r, s + r)
            })
            .unzip();
        Self { low, high }
    }

    /// The first component of `state` outside the bounds, as `(index, value, low, high)`.
    pub fn violation(&self, state: &[f32]) -> Option<(usize, f32, f32, f32)> {
        state
            .iter()
            .zip(self.low.iter().zip(&self.high))
            .enumerate()
            .find(|&(_, (&v, (&lo, &hi)))| !(lo..=hi).contains(&v))
            .map(|(i, (&v, (&lo, &hi)))| (i, v, lo, hi))
    }
}

/// Static description of a loaded model, for `ListModels`/`GetModel` and validation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelInfo {
    /// Name the service exposes the model under.
    pub name: String,
    /// Kind of planner.
    pub kind: PlannerKind,
    /// Env variant the model was trained for (e.g. `hopper-foot-friction`).
    pub env: String,
    /// Observation dimension.
    pub obs_dim: usize,
    /// Action dimension.
    pub act_dim: usize,
    /// Planning horizon H (1 for policies).
    pub horizon: usize,
    /// Default number of denoising steps (0 for policies).
    pub default_steps: usize,
    /// Largest number of denoising steps a request may ask for.
    pub max_steps: usize,
    /// Default classifier-free guidance weight w.
    pub default_guidance: f32,
    /// Noise scale of the reverse steps when a request sets none (the bundle's
    /// `diffusion.noise_scale`; 0 for policies).
    pub default_noise_scale: f32,
    /// How a request's candidates become its plan when it sets no rule (the bundle's
    /// `guidance.candidate_rule`); `None` for models without the choice (the value-guided
    /// Diffuser keeps its best candidate by value, a policy has no candidates).
    pub default_candidate_rule: Option<CandidateRule>,
    /// Preset the model was built with (`paper`, `cpu`, `tiny`).
    pub preset: String,
    /// Context set (`r`, `r+oh`, `r+ds`, `r+ds+id`, `r+ds+ia`).
    pub context_set: String,
    /// Free-form provenance (the bundle manifest's provenance object).
    pub provenance: serde_json::Value,
    /// States the model accepts (from its state normalizer; `None`: any finite state).
    pub state_bounds: Option<StateBounds>,
}

/// One plan request, already validated for shape by the caller.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanRequest {
    /// Current (unnormalized) state, length `obs_dim`.
    pub state: Vec<f32>,
    /// Context `[return, dynamics score, inverse context]`.
    pub context: [f32; 3],
    /// Guidance weight override.
    pub guidance: Option<f32>,
    /// Denoising steps override.
    pub steps: Option<usize>,
    /// Seed for the initial noise; `None` draws one.
    pub seed: Option<u64>,
    /// Number of candidate plans to sample; [`PlanOptions::candidate_rule`] makes them one plan.
    pub candidates: Option<usize>,
}

/// How the planner turns a request's sampled candidates into the one plan it returns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CandidateRule {
    /// Keep the candidate with the highest dynamics score (Eq. 4) under the classifier; ties
    /// keep the first.
    #[default]
    BestDynamicsScore,
    /// Return the mean of the candidates in the denoiser's normalized units (states and
    /// actions alike): a Monte Carlo estimate of the plan's conditional expectation, whose
    /// first action varies less from call to call than any one sample's.
    Mean,
}

/// Per-request sampling options beyond [`PlanRequest`], kept in their own type so that
/// existing `PlanRequest` literals stay valid. The default changes nothing.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanOptions {
    /// Sampler override (DDPM or DDIM with its eta); `None` uses the bundle's default
    /// (`guidance.sampler` in the manifest). The number of denoising steps stays
    /// [`PlanRequest::steps`].
    #[serde(default)]
    pub sampler: Option<crate::diffusion::Sampler>,
    /// Scale on the noise each reverse step adds (finite, within [0, 10]; 0: every step lands
    /// on its posterior mean, 1: the DDPM process); `None` uses the bundle's
    /// `diffusion.noise_scale`. The initial noise is never scaled.
    #[serde(default)]
    pub noise_scale: Option<f32>,
    /// How the request's candidates become its plan; `None` uses the bundle's
    /// `guidance.candidate_rule`. Conditional diffusion planners only.
    #[serde(default)]
    pub candidate_rule: Option<CandidateRule>,
}

/// Warm start of one request from the plan made for the same controller one replanning
/// earlier (the math is [`crate::diffusion::sample_warm`]): that plan is shifted forward by
/// `shift` rows, re-noised to diffusion step `noise_steps` and denoised from there, taking
/// `min(steps, noise_steps)` reverse steps instead of a cold plan's `steps`.
#[derive(Debug, Clone, PartialEq)]
pub struct WarmStart {
    /// The previous plan's states, unnormalized, `horizon` rows of `obs_dim` ([`Plan::states`]).
    pub states: Vec<f32>,
    /// The previous plan's actions, unnormalized, `horizon` rows of `act_dim` ([`Plan::actions`]).
    pub actions: Vec<f32>,
    /// Rows to shift by: the number of actions executed since that plan, in `0..horizon`.
    pub shift: usize,
    /// Diffusion step to re-noise to, in `0..=K`; 0 returns the shifted plan without denoising.
    pub noise_steps: usize,
}

/// A planned trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The action to execute now, length `act_dim`.
    pub action: Vec<f32>,
    /// Planned states, `horizon` rows of `obs_dim`, row-major.
    pub states: Vec<f32>,
    /// Planned actions, `horizon` rows of `act_dim`, row-major.
    pub actions: Vec<f32>,
    /// Which kind of model produced it.
    pub kind: PlannerKind,
}

/// One request of a [`Planner::plan`] call with its sampling options and its warm start.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanJob {
    /// The request.
    pub request: PlanRequest,
    /// Its sampling options; the default changes nothing.
    pub options: PlanOptions,
    /// The plan to warm-start from ([`WarmStart`]); `None` plans cold.
    pub warm: Option<WarmStart>,
}

impl PlanJob {
    /// A cold job with default options.
    pub fn new(request: PlanRequest) -> Self {
        PlanJob {
            request,
            options: PlanOptions::default(),
            warm: None,
        }
    }

    /// Cold jobs with default options, one per request, in order.
    pub fn cold(requests: &[PlanRequest]) -> Vec<PlanJob> {
        requests.iter().cloned().map(PlanJob::new).collect()
    }

    /// Cold jobs, request `i` with `options[i]`; `None` when the lengths differ.
    pub fn cold_with_options(
        requests: &[PlanRequest],
        options: &[PlanOptions],
    ) -> Option<Vec<PlanJob>> {
        (requests.len() == options.len()).then(|| {
            requests
                .iter()
                .zip(options)
                .map(|(r, o)| PlanJob::new(r.clone()).with_options(*o))
                .collect()
        })
    }

    /// This job with `options`.
    pub fn with_options(mut self, options: PlanOptions) -> Self {
        self.options = options;
        self
    }

    /// This job warm-started from `warm`.
    pub fn with_warm(mut self, warm: Option<WarmStart>) -> Self {
        self.warm = warm;
        self
    }
}

impl From<PlanRequest> for PlanJob {
    fn from(request: PlanRequest) -> Self {
        PlanJob::new(request)
    }
}

/// A model that turns batches of plan requests into plans. Owned by one thread.
pub trait Planner: Send {
    /// Static description of the model.
    fn info(&self) -> &ModelInfo;

    /// Plan every job of a batch; `result[i]` answers `jobs[i]`. Planners without sampler
    /// choices refuse non-default [`PlanOptions`], planners without warm starts refuse any
    /// [`WarmStart`] ([`refuse_options_and_warm`]).
    fn plan(&mut self, jobs: &[PlanJob]) -> Result<Vec<Plan>, crate::error::ModelError>;
}

/// The error of a planner that takes neither sampler options nor warm starts (`model` names
/// it) for the first job that has one: a warm start is named before options.
pub fn refuse_options_and_warm(
    jobs: &[PlanJob],
    model: &str,
) -> Result<(), crate::error::ModelError> {
    if let Some(i) = jobs.iter().position(|j| j.warm.is_some()) {
        return Err(request_err(
            i,
            format!("model `{model}` takes no warm start"),
        ));
    }
    if let Some(i) = jobs
        .iter()
        .position(|j| j.options != PlanOptions::default())
    {
        return Err(request_err(
            i,
            format!("model `{model}` takes no sampler options"),
        ));
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Batch plumbing shared by the planners of this crate.

/// Error `request {i}: {msg}`.
pub fn request_err(i: usize, msg: String) -> crate::error::ModelError {
    crate::error::ModelError::Request(format!("request {i}: {msg}"))
}

/// Request `i`'s state has `obs_dim` finite values (`model` names the model in the error).
pub fn check_state(
    i: usize,
    state: &[f32],
    obs_dim: usize,
    model: &str,
) -> Result<(), crate::error::ModelError> {
    if state.len() != obs_dim {
        return Err(request_err(
            i,
            format!(
                "state has {} values, model `{model}` expects obs_dim {obs_dim}",
                state.len()
            ),
        ));
    }
    if let Some(j) = state.iter().position(|v| !v.is_finite()) {
        return Err(request_err(i, format!("state[{j}] is not finite")));
    }
    Ok(())
}

/// Request `i`'s `what` (steps, candidates) `value` is in `1..=max`.
pub fn check_count(
    i: usize,
    what: &str,
    value: usize,
    max: usize,
) -> Result<usize, crate::error::ModelError> {
    if value == 0 || value > max {
        return Err(request_err(
            i,
            format!("{what} {value} out of range 1..={max}"),
        ));
    }
    Ok(value)
}

/// Indices grouped by equal keys, the groups in order of first appearance.
pub fn group_by<K: PartialEq>(keys: impl IntoIterator<Item = K>) -> Vec<(K, Vec<usize>)> {
    let mut groups: Vec<(K, Vec<usize>)> = Vec::new();
    for (i, key) in keys.into_iter().enumerate() {
        match groups.iter_mut().find(|(k, _)| *k == key) {
            Some((_, v)) => v.push(i),
            None => groups.push((key, vec![i])),
        }
    }
    groups
}

/// The sampling rows of one group of requests: one row per candidate.
#[derive(Debug, Default)]
pub struct CandidateRows {
    /// Normalized first states, one per row.
    pub state0: Vec<f32>,
    /// The seed of each row.
    pub seeds: Vec<u64>,
    /// The request each row belongs to.
    pub owner: Vec<usize>,
}

impl CandidateRows {
    /// Add `candidates` rows for request `i` with state `r.state` normalized by `obs_n`.
    pub fn push(&mut self, i: usize, r: &PlanRequest, obs_n: &Normalizer, candidates: usize) {
        let mut s = r.state.clone();
        obs_n.normalize(&mut s);
        let base = r.seed.unwrap_or_else(rand::random::<u64>);
        for k in 0..candidates {
            self.state0.extend_from_slice(&s);
            // Candidate k of seed s uses seed s + k: candidate 0 equals a 1-candidate plan.
            self.seeds.push(base.wrapping_add(k as u64));
            self.owner.push(i);
        }
    }

    /// The rows of request `i`, in order.
    pub fn rows_of(&self, i: usize) -> impl Iterator<Item = usize> + '_ {
        self.owner
            .iter()
            .enumerate()
            .filter(move |(_, o)| **o == i)
            .map(|(row, _)| row)
    }

    /// The row of request `i` with the highest `scores[row]` (the first of equals).
    pub fn best(&self, i: usize, scores: &[f32]) -> Option<usize> {
        self.rows_of(i)
            .reduce(|b, row| if scores[row] > scores[b] { row } else { b })
    }
}

/// A plan in raw units from normalized `states` and `actions` (`act_dim` wide): unnormalized,
/// with the first state exactly the request's `state` (inpainting holds it in normalized
/// units; this undoes the round-off of normalize/unnormalize).
pub fn finish_plan(
    mut states: Vec<f32>,
    mut actions: Vec<f32>,
    obs_n: &Normalizer,
    act_n: &Normalizer,
    state: &[f32],
    act_dim: usize,
    kind: PlannerKind,
) -> Plan {
    obs_n.unnormalize(&mut states);
    act_n.unnormalize(&mut actions);
    states[..state.len()].copy_from_slice(state);
    Plan {
        action: actions[..act_dim].to_vec(),
        states,
        actions,
        kind,
    }
}

/// Every request's plan, or an error naming the first request left unplanned.
pub fn collect_plans(plans: Vec<Option<Plan>>) -> Result<Vec<Plan>, crate::error::ModelError> {
    plans
        .into_iter()
        .enumerate()
        .map(|(i, p)| p.ok_or_else(|| request_err(i, "not planned".into())))
        .collect()
}
