//! Context models and contexts (Section IV-C): the dynamics classifier `p_phi(s, a, s')`, the
//! target inverse dynamics model `I_target(s, s')`, Eq. 4 (dynamics score) and Eq. 5 (inverse
//! context), and the context sets of the ablations.
//!
//! Both models read states and actions normalized by the planner's normalizers. Their outputs
//! are min-max normalized with statistics fitted on the training data before any context is
//! computed:
//! - classifier: `P_target = clamp((p - p_min) / (p_max - p_min), 0, 1)`, `P_source = 1 - P_target`;
//! - inverse model: per action dimension, `u = clamp((v - v_min) / (v_max - v_min), 0, 1)` applied
//!   to both the predicted and the true action (the same map, so Eq. 5 compares like with like).
//!
//! `kappa` of Eq. 4 is by default `max |mean_t log-ratio|` over the training windows, so that every
//! training window's score lies in `[-1, 1]`, or the target windows' median mean log-ratio
//! (training's `denoiser.dynamics_reference: target`); scores are clamped to `[-1, 1]`.

use std::fmt;
use std::str::FromStr;

use burn::module::Module;
use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::error::ModelError;
use crate::nn::{Mlp, MlpConfig, tensor2, to_vec};
use crate::unet::N_CONTEXTS;

/// Which contexts the planner is conditioned on (the ablations of the paper).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum ContextSet {
    /// Return only (Decision Diffuser on the union of datasets).
    #[serde(rename = "r")]
    R,
    /// Return and a source/target label in the dynamics slot: -1 for source windows, +1 for
    /// target windows (a one-hot label folded into one signed entry; the target context
    /// `[1, 1, 0]` asks for the target label).
    #[serde(rename = "r+oh")]
    ROh,
    /// Return and the dynamics score (Eq. 4).
    #[serde(rename = "r+ds")]
    RDs,
    /// Return, dynamics score and inverse context (Eq. 5): the method.
    #[serde(rename = "r+ds+id")]
    RDsId,
    /// Return and dynamics score; after sampling, the first action is replaced by the inverse
    /// model's action `I_target(s_0, s_1)` (inverse action post-processing).
    #[serde(rename = "r+ds+ia")]
    RDsIa,
}

impl ContextSet {
    /// All context sets.
    pub const ALL: [ContextSet; 5] = [
        ContextSet::R,
        ContextSet::ROh,
        ContextSet::RDs,
        ContextSet::RDsId,
        ContextSet::RDsIa,
    ];

    /// The name used in configs and manifests.
    pub fn name(self) -> &'static str {
        match self {
            ContextSet::R => "r",
            ContextSet::ROh => "r+oh",
            ContextSet::RDs => "r+ds",
            ContextSet::RDsId => "r+ds+id",
            ContextSet::RDsIa => "r+ds+ia",
        }
    }

    /// Which of `[return, dynamics, inverse]` the set conditions on (1) or always drops (0).
    pub fn active(self) -> [f32; N_CONTEXTS] {
        match self {
            ContextSet::R => [1.0, 0.0, 0.0],
            ContextSet::ROh | ContextSet::RDs | ContextSet::RDsIa => [1.0, 1.0, 0.0],
            ContextSet::RDsId => [1.0, 1.0, 1.0],
        }
    }

    /// Whether contexts need the dynamics classifier.
    pub fn needs_classifier(self) -> bool {
        matches!(
            self,
            ContextSet::RDs | ContextSet::RDsId | ContextSet::RDsIa
        )
    }

    /// Whether the inverse model is used (as a context or after sampling).
    pub fn needs_inverse(self) -> bool {
        matches!(self, ContextSet::RDsId | ContextSet::RDsIa)
    }

    /// Whether the first action is replaced by the inverse action after sampling.
    pub fn inverse_action(self) -> bool {
        self == ContextSet::RDsIa
    }
}

impl fmt::Display for ContextSet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for ContextSet {
    type Err = ModelError;
    fn from_str(s: &str) -> Result<Self, ModelError> {
        ContextSet::ALL
            .into_iter()
            .find(|c| c.name() == s.to_ascii_lowercase())
            .ok_or_else(|| {
                ModelError::Config(format!(
                    "unknown context set `{s}` (expected one of r, r+oh, r+ds, r+ds+id, r+ds+ia)"
                ))
            })
    }
}

/// Statistics that turn raw context-model outputs into contexts, fitted on the training data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContextStats {
    /// The epsilon of Eq. 4.
    pub eps: f32,
    /// Smallest classifier probability on the training transitions.
    pub classifier_min: f32,
    /// Largest classifier probability on the training transitions.
    pub classifier_max: f32,
    /// Per action dimension, smallest inverse-model output on the training transitions.
    pub inverse_min: Vec<f32>,
    /// Per action dimension, largest inverse-model output on the training transitions.
    pub inverse_max: Vec<f32>,
    /// The kappa of Eq. 4 (by default `max |mean log-ratio|` over training windows).
    pub kappa: f32,
    /// Largest inverse context (Eq. 5) over the training windows (for reference; not applied).
    pub inverse_context_max: f32,
    /// Discount of the return context.
    pub return_gamma: f32,
    /// Penalty added to terminal rewards before the returns were computed (absent: 0).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub termination_penalty: f32,
    /// Smallest raw discounted window return (maps to 0).
    pub return_min: f32,
    /// Largest raw discounted window return of the windows named by `return_reference` (maps
    /// to 1; larger returns are clamped to 1).
    pub return_max: f32,
    /// Which windows `return_max` was taken over (bundles written before this field: joint).
    #[serde(default)]
    pub return_reference: ReturnReference,
    /// The dynamics score (Eq. 4) of the median target training window, for the context sets
    /// that condition on the dynamics score. When present, the planner plans a requested
    /// dynamics score `d > 0` as `d * target_dynamics_score` ([`ContextStats::planned_context`]),
    /// so the target context `[1, 1, 0]` asks for the dynamics the target data has as the
    /// classifier sees them. Absent (bundles written before this field, `r`, `r+oh`): the
    /// score is planned as sent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_dynamics_score: Option<f32>,
}

fn is_zero(v: &f32) -> bool {
    *v == 0.0
}

impl ContextStats {
    /// Neutral statistics for an untrained model: identity min-max, kappa 1.
    pub fn identity(act_dim: usize) -> Self {
        ContextStats {
            eps: DEFAULT_EPS,
            classifier_min: 0.0,
            classifier_max: 1.0,
            inverse_min: vec![-3.0; act_dim],
            inverse_max: vec![3.0; act_dim],
            kappa: 1.0,
            inverse_context_max: 1.0,
            return_gamma: 0.99,
            termination_penalty: 0.0,
            return_min: 0.0,
            return_max: 1.0,
            return_reference: ReturnReference::Joint,
            target_dynamics_score: None,
        }
    }

    /// Check lengths and finiteness.
    pub fn validate(&self, act_dim: usize) -> Result<(), ModelError> {
        let bad = |m: String| Err(ModelError::Config(format!("context stats: {m}")));
        if self.inverse_min.len() != act_dim || self.inverse_max.len() != act_dim {
            return bad(format!(
                "inverse_min/inverse_max have {}/{} entries, expected act_dim {act_dim}",
                self.inverse_min.len(),
                self.inverse_max.len()
            ));
        }
        if !(self.kappa.is_finite() && self.kappa > 0.0) {
            return bad(format!("kappa must be positive, got {}", self.kappa));
        }
        if !(self.eps.is_finite() && self.eps > 0.0) {
            return bad(format!("eps must be positive, got {}", self.eps));
        }
        let all = [self.classifier_min, self.classifier_max]
            .into_iter()
            .chain(self.inverse_min.iter().copied())
            .chain(self.inverse_max.iter().copied());
        if all.into_iter().any(|v| !v.is_finite()) {
            return bad("non-finite min-max statistic".into());
        }
        if let Some(d) = self.target_dynamics_score
            && !(d.is_finite() && d > 0.0 && d <= 1.0)
        {
            return bad(format!("target_dynamics_score must lie in (0, 1], got {d}"));
        }
        Ok(())
    }

    /// The context the denoiser is conditioned on for a requested `[return, dynamics score,
    /// inverse context]`: a positive dynamics score is read in units of the median target
    /// window's score ([`ContextStats::target_dynamics_score`]), so 1 is the target data's
    /// dynamics; zero, negative scores and the other entries pass unchanged.
    pub fn planned_context(&self, requested: [f32; N_CONTEXTS]) -> [f32; N_CONTEXTS] {
        let mut c = requested;
        if let Some(d) = self.target_dynamics_score
            && c[1] > 0.0
        {
            c[1] = (c[1] * d).min(1.0);
        }
        c
    }

    /// Min-max normalize a classifier probability into `P_target`.
    pub fn p_target(&self, p: f32) -> f32 {
        minmax(p, self.classifier_min, self.classifier_max)
    }

    /// Min-max normalize one action row (in place), per dimension.
    pub fn inverse_unit(&self, a: &mut [f32]) {
        for ((v, lo), hi) in a.iter_mut().zip(&self.inverse_min).zip(&self.inverse_max) {
            *v = minmax(*v, *lo, *hi);
        }
    }
}

/// What `return = 1` means: the scale of the return context (min-max, clamped to [0, 1]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReturnReference {
    /// 1 is the best window return over source ∪ target (in most settings a source window,
    /// which no target window reaches).
    #[default]
    Joint,
    /// 1 is the best target window return; better source windows are clamped to 1. So the
    /// target context `[1, 1, 0]` asks for the best return seen in the target-domain data,
    /// as the service's API documents it.
    Target,
}

/// Default epsilon of Eq. 4.
pub const DEFAULT_EPS: f32 = 1e-3;

/// `clamp((x - lo) / (hi - lo), 0, 1)`; 0.5 when the range is degenerate.
pub fn minmax(x: f32, lo: f32, hi: f32) -> f32 {
    let r = hi - lo;
    if r.abs() < 1e-12 {
        0.5
    } else {
        ((x - lo) / r).clamp(0.0, 1.0)
    }
}

/// The summand of Eq. 4 for one transition: `log(P_target + eps) - log(P_source + eps)` with
/// `P_source = 1 - P_target`.
pub fn dynamics_log_ratio(p_target: f32, eps: f32) -> f32 {
    (p_target + eps).ln() - (1.0 - p_target + eps).ln()
}

// Eq. 4: dynamics score
/// Eq. 4, the dynamics score of a window from its per-transition `P_target`:
/// `(1 / (kappa H)) sum_t [log(P_target,t + eps) - log(P_source,t + eps)]`, clamped to `[-1, 1]`.
/// `H` is the number of (real) transitions given. An empty window scores 0.
pub fn dynamics_score(p_target: &[f32], eps: f32, kappa: f32) -> f32 {
    if p_target.is_empty() {
        return 0.0;
    }
    let sum: f32 = p_target.iter().map(|&p| dynamics_log_ratio(p, eps)).sum();
    (sum / (kappa * p_target.len() as f32)).clamp(-1.0, 1.0)
}

// Eq. 5: inverse context
/// Eq. 5, the inverse context of a window: `(1/H) sum_t log(1 + ||I(s_t, s_{t+1}) - a_t||_2)`,
/// from the (min-max normalized) predicted and true actions, `H * act_dim` each. An empty
/// window gives 0.
pub fn inverse_context(predicted: &[f32], actions: &[f32], act_dim: usize) -> f32 {
    if act_dim == 0 || predicted.is_empty() {
        return 0.0;
    }
    let h = predicted.len() / act_dim;
    let sum: f32 = predicted
        .chunks_exact(act_dim)
        .zip(actions.chunks_exact(act_dim))
        .map(|(p, a)| {
            let d2: f32 = p.iter().zip(a).map(|(x, y)| (x - y) * (x - y)).sum();
            (1.0 + d2.sqrt()).ln()
        })
        .sum();
    sum / h as f32
}

/// The two context models, ready to evaluate (no autodiff).
#[derive(Debug)]
pub struct ContextModels {
    /// Dynamics classifier `p_phi(s, a, s')`, one logit out.
    pub classifier: Mlp,
    /// Target inverse dynamics `I_target(s, s')`, `act_dim` out (normalized action units).
    pub inverse: Mlp,
    /// Observation dimension.
    pub obs_dim: usize,
    /// Action dimension.
    pub act_dim: usize,
}

/// The MLP configs of the paper: 2 hidden layers of 32.
pub fn context_mlp_configs(
    obs_dim: usize,
    act_dim: usize,
    hidden: &[usize],
) -> (MlpConfig, MlpConfig) {
    (
        MlpConfig {
            input: 2 * obs_dim + act_dim,
            hidden: hidden.to_vec(),
            output: 1,
        },
        MlpConfig {
            input: 2 * obs_dim,
            hidden: hidden.to_vec(),
            output: act_dim,
        },
    )
}

impl ContextModels {
    /// Raw classifier probabilities `p_phi` for `n` transitions (normalized `s`, `a`, `s'`,
    /// row-major).
    pub fn classifier_probs(
        &self,
        s: &[f32],
        a: &[f32],
        s2: &[f32],
        device: &Device,
    ) -> Result<Vec<f32>, ModelError> {
        let (o, act) = (self.obs_dim, self.act_dim);
        let input = || classifier_input(s, a, s2, o, act);
        self.over_rows(&self.classifier, s, 2 * o + act, input, sigmoid, device)
    }

    /// Raw inverse-model actions for `n` state pairs (normalized, row-major).
    pub fn inverse_actions(
        &self,
        s: &[f32],
        s2: &[f32],
        device: &Device,
    ) -> Result<Vec<f32>, ModelError> {
        let o = self.obs_dim;
        self.over_rows(
            &self.inverse,
            s,
            2 * o,
            || inverse_input(s, s2, o),
            |z| z,
            device,
        )
    }

    /// `out(mlp(x))` over the `n = s.len() / obs_dim` rows of `x = input()`, `width` values
    /// each; no rows give no values (and build no input).
    fn over_rows(
        &self,
        mlp: &Mlp,
        s: &[f32],
        width: usize,
        input: impl FnOnce() -> Vec<f32>,
        out: impl FnOnce(Tensor<2>) -> Tensor<2>,
        device: &Device,
    ) -> Result<Vec<f32>, ModelError> {
        let n = s.len() / self.obs_dim.max(1);
        if n == 0 {
            return Ok(Vec::new());
        }
        let x = tensor2(input(), [n, width], device);
        to_vec(out(mlp.forward(x)))
    }

    /// Number of parameters of both models.
    pub fn num_params(&self) -> usize {
        self.classifier.num_params() + self.inverse.num_params()
    }
}

/// Rows `[s | a | s']` for the classifier.
pub fn classifier_input(s: &[f32], a: &[f32], s2: &[f32], obs: usize, act: usize) -> Vec<f32> {
    let n = s.len() / obs.max(1);
    let mut x = Vec::with_capacity(n * (2 * obs + act));
    for i in 0..n {
        x.extend_from_slice(&s[i * obs..(i + 1) * obs]);
        x.extend_from_slice(&a[i * act..(i + 1) * act]);
        x.extend_from_slice(&s2[i * obs..(i + 1) * obs]);
    }
    x
}

/// Rows `[s | s']` for the inverse model.
pub fn inverse_input(s: &[f32], s2: &[f32], obs: usize) -> Vec<f32> {
    let n = s.len() / obs.max(1);
    let mut x = Vec::with_capacity(n * 2 * obs);
    for i in 0..n {
        x.extend_from_slice(&s[i * obs..(i + 1) * obs]);
        x.extend_from_slice(&s2[i * obs..(i + 1) * obs]);
    }
    x
}
