//! Offline policies behind the planning service's [`Planner`] trait, and the loader that
//! serves every kind of model directory (diffusion planner, value-guided Diffuser, policy).
//!
//! A policy is a one-step planner: its "plan" is the single action it takes now (horizon 1,
//! the planned states are the current state), and [`ModelInfo::kind`] is
//! [`PlannerKind::Policy`], which the service reports in every Plan response and in
//! `GetModel`. Contexts and guidance weights in a request are ignored (a policy has none);
//! `candidates` sets BCQ's number of ranked VAE samples.

use std::path::Path;

use crate::api::{PlanJob, refuse_options_and_warm};
use crate::policy::{Algo, Mode, OfflinePolicy, PolicyError};
use crate::{Backend, ModelError, ModelInfo, Plan, PlanRequest, Planner, PlannerKind};

/// File that marks a diffusion planner bundle ([`crate::bundle`]).
pub const BUNDLE_MANIFEST: &str = crate::bundle::MANIFEST_FILE;
/// File that marks an exported offline policy ([`OfflinePolicy`]).
pub const POLICY_MANIFEST: &str = "policy.json";

/// An [`OfflinePolicy`] (CQL or BCQ) served as a one-step [`Planner`].
pub struct PolicyPlanner {
    policy: OfflinePolicy,
    info: ModelInfo,
    /// Noise seed of the next request that brings none (BCQ's latent draws).
    next_seed: u64,
}

impl std::fmt::Debug for PolicyPlanner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PolicyPlanner")
            .field("info", &self.info)
            .finish_non_exhaustive()
    }
}

fn mode_name(mode: Mode) -> &'static str {
    match mode {
        Mode::Source => "source",
        Mode::Target => "target",
        Mode::Finetune => "finetune",
        Mode::Joint => "joint",
        Mode::Union => "union",
    }
}

impl PolicyPlanner {
    /// Wraps a loaded policy under the service name `name`.
    pub fn new(policy: OfflinePolicy, name: &str) -> Self {
        let m = policy.manifest();
        let info = ModelInfo {
            name: name.to_string(),
            kind: PlannerKind::Policy,
            env: m.env.clone(),
            obs_dim: m.obs_dim,
            act_dim: m.act_dim,
            horizon: 1,
            default_steps: 0,
            max_steps: 0,
            default_guidance: 0.0,
            default_noise_scale: 0.0,
            default_candidate_rule: None,
            // A policy has no size preset; the algorithm and protocol name it instead.
            preset: format!("{}-{}", m.algo.name(), mode_name(m.mode)),
            context_set: "none".into(),
            provenance: serde_json::json!({
                "format": m.format,
                "algo": m.algo,
                "mode": m.mode,
                "updates": m.updates,
                "training": m.provenance,
            }),
            state_bounds: m.obs_norm.as_ref().map(crate::StateBounds::of_normalizer),
        };
        Self {
            policy,
            info,
            next_seed: 0,
        }
    }

    /// Loads the policy directory `dir` (see [`OfflinePolicy::load`]) under the name `name`.
    pub fn load(dir: &Path, name: &str) -> Result<Self, ModelError> {
        let policy = OfflinePolicy::load(dir).map_err(|e| ModelError::Bundle {
            path: dir.display().to_string(),
            message: e.to_string(),
        })?;
        Ok(Self::new(policy, name))
    }

    /// The wrapped policy.
    pub fn policy(&self) -> &OfflinePolicy {
        &self.policy
    }
}

impl Planner for PolicyPlanner {
    fn info(&self) -> &ModelInfo {
        &self.info
    }

    fn plan(&mut self, jobs: &[PlanJob]) -> Result<Vec<Plan>, ModelError> {
        refuse_options_and_warm(jobs, &self.info.name)?;
        let requests: Vec<&PlanRequest> = jobs.iter().map(|j| &j.request).collect();
        let o = self.info.obs_dim;
        for (i, r) in requests.iter().enumerate() {
            if r.state.len() != o {
                return Err(ModelError::Request(format!(
                    "request {i}: state has {} values, the policy observes {o}",
                    r.state.len()
                )));
            }
        }
        let act_err = |e: PolicyError| ModelError::Request(e.to_string());
        let actions: Vec<Vec<f32>> = match self.policy.manifest().algo {
            // CQL (tanh of the mean) and BC act deterministically: one batched call.
            Algo::Cql | Algo::Bc => {
                let states: Vec<f32> = requests.iter().flat_map(|r| r.state.clone()).collect();
                let flat = self.policy.act(&states, None, 0).map_err(act_err)?;
                flat.chunks_exact(self.info.act_dim.max(1))
                    .map(<[f32]>::to_vec)
                    .collect()
            }
            // BCQ draws latents: each request gets its own seed, so its action does not
            // depend on the batch it lands in.
            Algo::Bcq => requests
                .iter()
                .map(|r| {
                    let seed = r.seed.unwrap_or_else(|| {
                        self.next_seed = self.next_seed.wrapping_add(1);
                        self.next_seed
                    });
                    self.policy
                        .act(&r.state, r.candidates, seed)
                        .map_err(act_err)
                })
                .collect::<Result<_, _>>()?,
        };
        if actions.len() != requests.len() {
            return Err(ModelError::Request(format!(
                "policy returned {} actions for {} requests",
                actions.len(),
                requests.len()
            )));
        }
        Ok(requests
            .iter()
            .zip(actions)
            .map(|(r, action)| Plan {
                states: r.state.clone(),
                actions: action.clone(),
                action,
                kind: PlannerKind::Policy,
            })
            .collect())
    }
}

/// Loads any servable model directory under the service name `name`, dispatching on what it
/// holds: a `manifest.json` is read for its `kind` — `conditional_diffusion` (the paper's
/// planner, [`crate::load_planner`]) or `value_guided_diffuser` (the Diffuser baseline,
/// [`crate::diffuser::ValueGuidedPlanner`], which ignores request contexts) — and a
/// `policy.json` is an exported offline policy ([`PolicyPlanner`]). A directory with neither
/// is refused, naming both. Diffusion planners run on `backend`; a policy (a small MLP) always
/// runs on flex.
pub fn load_servable(
    dir: &Path,
    name: &str,
    backend: Backend,
) -> Result<Box<dyn Planner>, ModelError> {
    if dir.join(BUNDLE_MANIFEST).is_file() {
        match crate::diffuser::manifest_kind(dir)? {
            PlannerKind::ValueGuidedDiffuser => Ok(Box::new(
                crate::diffuser::ValueGuidedPlanner::load_on(dir, name, backend)?,
            )),
            PlannerKind::ConditionalDiffusion => crate::load_planner_on(dir, name, backend),
            PlannerKind::Policy => Err(ModelError::Bundle {
                path: dir.join(BUNDLE_MANIFEST).display().to_string(),
                message: format!(
                    "kind `policy` is not a bundle kind; a policy directory holds {POLICY_MANIFEST}"
                ),
            }),
        }
    } else if dir.join(POLICY_MANIFEST).is_file() {
        Ok(Box::new(PolicyPlanner::load(dir, name)?))
    } else {
        Err(ModelError::Bundle {
            path: dir.display().to_string(),
            message: format!(
                "neither {BUNDLE_MANIFEST} (diffusion planner or value-guided Diffuser bundle) \
                 nor {POLICY_MANIFEST} (offline policy) found"
            ),
        })
    }
}
