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
//! (training's `denoiser.dynamics_reference: target`); scores are clamped to `[-1, 1]`. With
//! `dynamics_reference: rank` a window's score is instead the rank of its mean classifier logit
//! among the training windows ([`ranked_dynamics_score`]).

use std::fmt;
use std::str::FromStr;

use burn::module::Module;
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
    /// What a window's raw return is (absent: `to_go`, the bundles written before this field).
    #[serde(default, skip_serializing_if = "ReturnLabel::is_to_go")]
    pub return_label: ReturnLabel,
    /// The dynamics score (Eq. 4) of the median target training window, for the context sets
    /// that condition on the dynamics score. When present, the planner plans a requested
    /// dynamics score `d > 0` as `d * target_dynamics_score` ([`ContextStats::planned_context`]),
    /// so the target context `[1, 1, 0]` asks for the dynamics the target data has as the
    /// classifier sees them. Absent (bundles written before this field, `r`, `r+oh`): the
    /// score is planned as sent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_dynamics_score: Option<f32>,
    /// The knots of the rank form of the dynamics score (training's `denoiser.dynamics_reference:
    /// rank`): `K + 1` quantiles, at `0, 1/K, ..., 1`, of the windows' mean classifier logit
    /// under the balanced mixture of source and target windows. When present a window scores
    /// `2 F(mean logit) - 1` ([`ranked_dynamics_score`]) instead of Eq. 4, so the score stays
    /// graded however confident the classifier is. Absent (every other bundle): Eq. 4.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dynamics_ranks: Option<Vec<f32>>,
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
            return_label: ReturnLabel::ToGo,
            target_dynamics_score: None,
            dynamics_ranks: None,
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
        if let Some(k) = &self.dynamics_ranks {
            if k.len() < 2 {
                return bad(format!(
                    "dynamics_ranks needs at least 2 knots, got {}",
                    k.len()
                ));
            }
            if k.iter().any(|v| !v.is_finite()) || k.windows(2).any(|w| w[0] > w[1]) {
                return bad("dynamics_ranks must be finite and non-decreasing".into());
            }
        }
        Ok(())
    }

    /// The dynamics score of one window from its transitions' raw classifier logits: the rank
    /// form when the bundle has [`ContextStats::dynamics_ranks`], Eq. 4 otherwise (on
    /// `P_target`, the min-max normalized sigmoid of each logit). Every window score of
    /// training and of the planner's plans is computed here.
    pub fn window_dynamics_score(&self, logits: &[f32]) -> f32 {
        match &self.dynamics_ranks {
            Some(knots) => ranked_dynamics_score(logits, knots),
            None => dynamics_score_of(
                logits.iter().map(|&z| self.p_target(sigmoid_f32(z))),
                self.eps,
                self.kappa,
            ),
        }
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

/// What a training window's return context measures before it is scaled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReturnLabel {
    /// The discounted return from the window's start to its episode's end (Decision Diffuser's
    /// return condition, the paper's R(tau)).
    #[default]
    ToGo,
    /// The undiscounted return of the window's whole episode, the same for all its windows: a
    /// window of an episode that ends in a fall reads lower than one of an episode that does
    /// not, however long before the fall it starts (a departure from the paper).
    Episode,
}

impl ReturnLabel {
    /// Whether this is the default, [`ReturnLabel::ToGo`] (left out of serialized stats).
    pub fn is_to_go(&self) -> bool {
        *self == ReturnLabel::ToGo
    }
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

/// Eq. 4, the dynamics score of a window from its per-transition `P_target`:
/// `(1 / (kappa H)) sum_t [log(P_target,t + eps) - log(P_source,t + eps)]`, clamped to `[-1, 1]`.
/// `H` is the number of (real) transitions given. An empty window scores 0.
pub fn dynamics_score(p_target: &[f32], eps: f32, kappa: f32) -> f32 {
    dynamics_score_of(p_target.iter().copied(), eps, kappa)
}

// Eq. 4: dynamics score
/// [`dynamics_score`] over the window's `P_target` as they are computed, without a buffer.
pub fn dynamics_score_of(
    p_target: impl ExactSizeIterator<Item = f32>,
    eps: f32,
    kappa: f32,
) -> f32 {
    let h = p_target.len();
    if h == 0 {
        return 0.0;
    }
    let sum: f32 = p_target.map(|p| dynamics_log_ratio(p, eps)).sum();
    (sum / (kappa * h as f32)).clamp(-1.0, 1.0)
}

/// The logistic function of one logit (the classifier's output layer).
pub fn sigmoid_f32(z: f32) -> f32 {
    1.0 / (1.0 + (-z).exp())
}

/// The rank form of the dynamics score (a deviation from Eq. 4, training's
/// `dynamics_reference: rank`): `2 F(m) - 1`, `m` the window's mean classifier logit and `F` the
/// piecewise-linear CDF through `knots` (equally spaced quantiles of the training windows'
/// `m` under the balanced source/target mixture). A value equal to a run of tied knots reads
/// the middle of the run; values outside the knots read -1 or 1. An empty window scores 0.
/// Unlike Eq. 4 it keeps the order of windows the classifier is sure of (no `eps` cap), and a
/// separable pair of datasets spreads over `[-1, 0]` (source) and `[0, 1]` (target).
pub fn ranked_dynamics_score(logits: &[f32], knots: &[f32]) -> f32 {
    if logits.is_empty() || knots.len() < 2 {
        return 0.0;
    }
    let m = logits.iter().sum::<f32>() / logits.len() as f32;
    let k = (knots.len() - 1) as f32;
    let lo = knots.partition_point(|&v| v < m);
    let hi = knots.partition_point(|&v| v <= m);
    let f = if lo < hi {
        (lo + hi - 1) as f32 / 2.0 / k
    } else if lo == 0 {
        0.0
    } else if lo == knots.len() {
        1.0
    } else {
        let (a, b) = (knots[lo - 1], knots[lo]);
        ((lo - 1) as f32 + (m - a) / (b - a)) / k
    };
    (2.0 * f - 1.0).clamp(-1.0, 1.0)
}

/// The knots of [`ranked_dynamics_score`]: `n_knots` equally spaced quantiles (`0` to `1`) of
/// the values `source` and `target` (windows' mean logits) under the mixture that gives each
/// set half the weight. Empty sets are left out of the mixture; both empty give no knots.
pub fn dynamics_rank_knots(source: &[f32], target: &[f32], n_knots: usize) -> Vec<f32> {
    let mut all: Vec<(f32, f64)> = Vec::with_capacity(source.len() + target.len());
    let sets = [source, target];
    let used = sets.iter().filter(|v| !v.is_empty()).count();
    if used == 0 || n_knots < 2 {
        return Vec::new();
    }
    for set in sets.iter().filter(|v| !v.is_empty()) {
        let w = 1.0 / (used as f64 * set.len() as f64);
        all.extend(set.iter().map(|&v| (v, w)));
    }
    all.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut knots = Vec::with_capacity(n_knots);
    let (mut i, mut cum) = (0usize, 0.0f64);
    for j in 0..n_knots {
        let q = j as f64 / (n_knots - 1) as f64;
        // The smallest value whose cumulative weight reaches q (the first value for q = 0).
        while i + 1 < all.len() && cum + all[i].1 < q - 1e-12 {
            cum += all[i].1;
            i += 1;
        }
        knots.push(all[i].0);
    }
    knots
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
    /// Raw classifier logits (`p_phi = sigmoid(logit)`, [`sigmoid_f32`]) for `n` transitions
    /// (normalized `s`, `a`, `s'`, row-major).
    pub fn classifier_logits(
        &self,
        s: &[f32],
        a: &[f32],
        s2: &[f32],
        device: &Device,
    ) -> Result<Vec<f32>, ModelError> {
        let (o, act) = (self.obs_dim, self.act_dim);
        let input = || classifier_input(s, a, s2, o, act);
        self.over_rows(&self.classifier, s, 2 * o + act, input, |z| z, device)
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
