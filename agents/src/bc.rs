//! Behaviour cloning: a deterministic ReLU MLP `tanh(f(s))` regressed onto the dataset's
//! actions by mean squared error. It is the reference every offline method should at least
//! match: on the target data it imitates the policy that collected that data, on source ∪
//! target it imitates their mixture.

use std::path::Path;

use burn::module::Module;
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

/// Behaviour-cloning hyperparameters (the BC baseline of the D4RL and TD3+BC papers: two
/// hidden layers of 256, Adam at 1e-3, batch 256).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BcConfig {
    /// Hidden widths of the policy network.
    pub hidden: Vec<usize>,
    /// Adam learning rate.
    pub lr: f64,
    /// Minibatch size.
    pub batch_size: usize,
}

impl Default for BcConfig {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256],
            lr: 1e-3,
            batch_size: 256,
        }
    }
}

impl BcConfig {
    /// Checks every field's range.
    pub fn validate(&self) -> Result<()> {
        let bad = |field, value: String, why| Err(AgentError::Config { field, value, why });
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return bad(
                "bc.hidden",
                format!("{:?}", self.hidden),
                "non-empty, all > 0",
            );
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return bad("bc.lr", self.lr.to_string(), "positive and finite");
        }
        if self.batch_size == 0 {
            return bad("bc.batch_size", "0".into(), "at least 1");
        }
        Ok(())
    }
}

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

/// The plain-device network BC acts with: `tanh(net(s))`.
#[derive(Module, Debug)]
pub struct BcPolicyNet {
    /// `obs_dim -> hidden.. -> act_dim`, tanh applied to the output.
    pub net: Mlp,
}

impl BcPolicyNet {
    /// A fresh network (weights to be loaded).
    pub fn new(config: &BcConfig, obs_dim: usize, act_dim: usize, device: &Device) -> Self {
        use rand_chacha::ChaCha8Rng;
        use rand_chacha::rand_core::SeedableRng;
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        Self {
            net: Mlp::new(
                &layer_sizes(obs_dim, &config.hidden, act_dim),
                &mut rng,
                device,
            ),
        }
    }

    /// Actions `[batch, act_dim]` in (-1, 1) for normalized states `[batch, obs_dim]`.
    pub fn forward(&self, obs: Tensor<2>) -> Tensor<2> {
        self.net.forward(obs).tanh()
    }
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
