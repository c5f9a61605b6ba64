//! Behaviour cloning: a deterministic ReLU MLP `tanh(f(s))` regressed onto the dataset's
//! actions by mean squared error. It is the reference every offline method should at least
//! match: on the target data it imitates the policy that collected that data, on source ∪
//! target it imitates their mixture.

use std::path::Path;

use burn::optim::ModuleOptimizer;
use burn::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::io::{read_json, write_json};
use crate::learner::{
    adam, adam_step, fresh, load_module, load_optim, save_module, save_optim, scalar,
};
use crate::nets::{Mlp, layer_sizes, tensor2};

use crate::replay::Batch;
pub use offdyn_planner::policy::{BcConfig, BcPolicyNet};

/// Metrics of one update.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BcMetrics {
    /// Mean squared error between the predicted and the dataset actions.
    pub loss: f64,
}

/// The scalar state written to `bc.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BcState {
    /// Hyperparameters.
    pub config: BcConfig,
    /// Observation dimension.
    pub obs_dim: usize,
    /// Action dimension.
    pub act_dim: usize,
    /// Updates done.
    pub updates: u64,
}

/// A behaviour-cloning learner.
pub struct Bc {
    /// Hyperparameters.
    pub config: BcConfig,
    obs_dim: usize,
    act_dim: usize,
    device: Device,
    policy: BcPolicyNet,
    opt: ModuleOptimizer,
    updates: u64,
}

impl std::fmt::Debug for Bc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bc")
            .field("config", &self.config)
            .field("updates", &self.updates)
            .finish_non_exhaustive()
    }
}

impl Bc {
    /// A fresh learner; `seed` fixes every initial weight.
    pub fn new(config: BcConfig, obs_dim: usize, act_dim: usize, seed: u64) -> Result<Self> {
        config.validate()?;
        let mut init = fresh(obs_dim, act_dim, seed)?;
        let net = Mlp::new(
            &layer_sizes(obs_dim, &config.hidden, act_dim),
            &mut init.rng,
            &init.device,
        );
        Ok(Self {
            config,
            obs_dim,
            act_dim,
            device: init.device,
            policy: BcPolicyNet { net },
            opt: adam(),
            updates: 0,
        })
    }

    /// Observation dimension.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    /// Action dimension.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }
    /// Gradient updates done so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// One Adam step on `mean((tanh(f(s)) - a)^2)`.
    pub fn update(&mut self, batch: &Batch) -> BcMetrics {
        let (n, o, a) = (batch.len, self.obs_dim, self.act_dim);
        let obs = tensor2(batch.obs.clone(), n, o, &self.device);
        let act = tensor2(batch.act.clone(), n, a, &self.device);
        let loss = (self.policy.forward(obs) - act).square().mean();
        let v = scalar(loss.clone().inner());
        self.policy = adam_step(&mut self.opt, self.config.lr, &self.policy, loss);
        self.updates += 1;
        BcMetrics { loss: v }
    }

    /// A plain-device copy of the policy network for acting.
    pub fn acting_net(&self) -> BcPolicyNet {
        BcPolicyNet {
            net: self.policy.net.plain_copy(),
        }
    }

    /// Writes the learner into `dir`: the network, its Adam state and `bc.json`. Atomicity is
    /// the caller's.
    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| AgentError::io(dir, e))?;
        save_module(&self.policy, &dir.join("policy.bpk"))?;
        save_optim(&self.opt, &dir.join("policy_optim.bpk"))?;
        write_json(
            &dir.join("bc.json"),
            &BcState {
                config: self.config.clone(),
                obs_dim: self.obs_dim,
                act_dim: self.act_dim,
                updates: self.updates,
            },
        )
    }

    /// Reads a learner written by [`Bc::save`].
    pub fn load(dir: &Path) -> Result<Self> {
        let state: BcState = read_json(&dir.join("bc.json"))?;
        let mut b = Self::new(state.config.clone(), state.obs_dim, state.act_dim, 0)?;
        b.policy = load_module(b.policy, &dir.join("policy.bpk"))?;
        b.opt = load_optim(&dir.join("policy_optim.bpk"))?;
        b.updates = state.updates;
        Ok(b)
    }
}
