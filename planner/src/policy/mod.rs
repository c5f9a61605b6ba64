//! Offline policies (CQL, BCQ, behaviour cloning) as the planning service serves them: the
//! exported directory's manifest ([`PolicyManifest`], `policy.json`), its networks, and
//! [`OfflinePolicy`], one action per state. Training and export are `offdyn_agents::offline`.
//!
//! Modules: [`nets`] (MLP, tanh-Gaussian actor, twin critics, BC's network), [`bcq`] (BCQ's
//! acting networks), [`config`] (the learners' hyperparameters the manifest carries), [`io`]
//! (reading JSON and module records), [`error`].

use std::path::Path;

use burn::prelude::*;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::normalize::Normalizer;

pub mod bcq;
pub mod config;
pub mod error;
pub mod io;
pub mod nets;

pub use bcq::BcqActingNets;
pub use config::{BcConfig, BcqConfig, CqlConfig};
pub use error::PolicyError;
pub use nets::BcPolicyNet;

use error::Result;
use io::{load_module, read_json};
use nets::{Actor, tensor2};

/// Which offline algorithm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Algo {
    /// Conservative Q-Learning.
    Cql,
    /// Batch-Constrained Q-learning.
    Bcq,
    /// Behaviour cloning (a deterministic MLP regressed onto the data's actions).
    Bc,
}

impl Algo {
    /// `cql` or `bcq`.
    pub fn name(self) -> &'static str {
        match self {
            Algo::Cql => "cql",
            Algo::Bcq => "bcq",
            Algo::Bc => "bc",
        }
    }
}

/// Which data the learner sees, in which order (Table 1's protocols).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Source data only.
    Source,
    /// Target data only.
    Target,
    /// Source pre-training, then target fine-tuning.
    Finetune,
    /// Source ∪ target with DARA-corrected source rewards.
    Joint,
    /// Source ∪ target as they are (no reward correction), each batch holding
    /// `target_fraction` target rows.
    Union,
}

/// Format tag of `policy.json`.
pub const POLICY_FORMAT: &str = "offdyn-offline-policy/1";

/// `policy.json` of an exported policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyManifest {
    /// [`POLICY_FORMAT`].
    pub format: String,
    /// Algorithm.
    pub algo: Algo,
    /// Training protocol.
    pub mode: Mode,
    /// Env variant the policy is for.
    pub env: String,
    /// Observation dimension.
    pub obs_dim: usize,
    /// Action dimension.
    pub act_dim: usize,
    /// Observation standardization applied before the networks (`None`: raw observations).
    pub obs_norm: Option<Normalizer>,
    /// Network shapes and acting settings (CQL).
    pub cql: Option<CqlConfig>,
    /// Network shapes and acting settings (BCQ).
    pub bcq: Option<BcqConfig>,
    /// Network shape (BC); absent in policies written before BC existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bc: Option<BcConfig>,
    /// Gradient updates behind the weights.
    pub updates: u64,
    /// Provenance: the run config, dataset fingerprints, phase.
    pub provenance: serde_json::Value,
}

enum PolicyNets {
    Cql(Actor),
    Bcq(Box<BcqActingNets>),
    Bc(BcPolicyNet),
}

/// A trained CQL, BCQ or BC policy on the plain CPU device: one action per state (a one-step
/// planner, horizon 1).
pub struct OfflinePolicy {
    manifest: PolicyManifest,
    nets: PolicyNets,
    device: Device,
}

impl std::fmt::Debug for OfflinePolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OfflinePolicy")
            .field("algo", &self.manifest.algo)
            .field("env", &self.manifest.env)
            .finish_non_exhaustive()
    }
}

impl OfflinePolicy {
    /// Loads a policy directory written by `offdyn_agents::offline::train_offline` (`policy.json` plus `actor.bpk`
    /// for CQL, `bcq.bpk` for BCQ or `bc.bpk` for BC), checking the manifest against the weights.
    pub fn load(dir: &Path) -> Result<Self> {
        let mp = dir.join("policy.json");
        let manifest: PolicyManifest = read_json(&mp)?;
        let bad = |why: String| PolicyError::checkpoint(&mp, why);
        if manifest.format != POLICY_FORMAT {
            return Err(bad(format!(
                "format `{}`, expected `{POLICY_FORMAT}`",
                manifest.format
            )));
        }
        let (o, a) = (manifest.obs_dim, manifest.act_dim);
        if o == 0 || a == 0 {
            return Err(bad(format!("obs_dim {o} / act_dim {a} must be positive")));
        }
        if let Some(n) = &manifest.obs_norm {
            n.validate().map_err(|e| bad(format!("obs_norm: {e}")))?;
            if n.dim != o {
                return Err(bad(format!("obs_norm has dim {}, obs_dim is {o}", n.dim)));
            }
        }
        let device = Device::flex();
        let nets = match manifest.algo {
            Algo::Cql => {
                let c = manifest
                    .cql
                    .as_ref()
                    .ok_or_else(|| bad("algo cql without a `cql` section".into()))?;
                c.validate()?;
                let mut rng = ChaCha8Rng::seed_from_u64(0);
                let actor = Actor::new(o, a, &c.actor_hidden, &mut rng, &device);
                PolicyNets::Cql(load_module(actor, &dir.join("actor.bpk"))?)
            }
            Algo::Bcq => {
                let c = manifest
                    .bcq
                    .as_ref()
                    .ok_or_else(|| bad("algo bcq without a `bcq` section".into()))?;
                c.validate()?;
                let fresh = BcqActingNets::fresh(c, o, a, &device);
                PolicyNets::Bcq(Box::new(load_module(fresh, &dir.join("bcq.bpk"))?))
            }
            Algo::Bc => {
                let c = manifest
                    .bc
                    .as_ref()
                    .ok_or_else(|| bad("algo bc without a `bc` section".into()))?;
                c.validate()?;
                let fresh = BcPolicyNet::new(c, o, a, &device);
                PolicyNets::Bc(load_module(fresh, &dir.join("bc.bpk"))?)
            }
        };
        Ok(Self {
            manifest,
            nets,
            device,
        })
    }

    /// The manifest.
    pub fn manifest(&self) -> &PolicyManifest {
        &self.manifest
    }
    /// Observation dimension.
    pub fn obs_dim(&self) -> usize {
        self.manifest.obs_dim
    }
    /// Action dimension.
    pub fn act_dim(&self) -> usize {
        self.manifest.act_dim
    }

    /// Actions for `n` raw (unnormalized) states, row-major `n * obs_dim` in,
    /// `n * act_dim` out. CQL acts with `tanh(mean)`, BC with its network's output; BCQ ranks `candidates` (default: the
    /// config's `act_candidates`) perturbed VAE samples by Q1, drawing latents from `seed`.
    pub fn act(&self, states: &[f32], candidates: Option<usize>, seed: u64) -> Result<Vec<f32>> {
        let o = self.obs_dim();
        if !states.len().is_multiple_of(o) {
            return Err(PolicyError::Config {
                field: "states",
                value: states.len().to_string(),
                why: "a multiple of obs_dim values",
            });
        }
        if states.iter().any(|v| !v.is_finite()) {
            return Err(PolicyError::Config {
                field: "states",
                value: "non-finite".into(),
                why: "finite values",
            });
        }
        if candidates == Some(0) {
            return Err(PolicyError::Config {
                field: "candidates",
                value: "0".into(),
                why: "at least 1",
            });
        }
        let n = states.len() / o;
        if n == 0 {
            return Ok(Vec::new());
        }
        let mut s = states.to_vec();
        if let Some(norm) = &self.manifest.obs_norm {
            norm.normalize(&mut s);
        }
        Ok(match &self.nets {
            PolicyNets::Cql(actor) => actor
                .deterministic(tensor2(s, n, o, &self.device))
                .into_data()
                .iter::<f32>()
                .collect(),
            PolicyNets::Bc(net) => net
                .forward(tensor2(s, n, o, &self.device))
                .into_data()
                .iter::<f32>()
                .collect(),
            PolicyNets::Bcq(nets) => {
                let c = self
                    .manifest
                    .bcq
                    .as_ref()
                    .map_or_else(BcqConfig::default, Clone::clone);
                let k = candidates.unwrap_or(c.act_candidates);
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                nets.act(&s, o, &c, k, &mut rng, &self.device)
            }
        })
    }
}
