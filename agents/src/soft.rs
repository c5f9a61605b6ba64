//! The maximum-entropy actor-critic learner that SAC ([`crate::sac::Sac`]) and CQL
//! ([`crate::cql::Cql`]) share: a tanh-Gaussian actor, twin critics with Polyak-averaged targets,
//! Adam for each, and the automatically tuned entropy temperature. Each algorithm adds its own
//! `update` on top; construction, the actor and temperature steps, the checkpoint layout and the
//! scalar state live here once.

use std::path::Path;

use burn::optim::ModuleOptimizer;
use burn::prelude::*;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::io::{read_json, write_json};
use crate::learner::{
    adam, adam_step, fresh, load_module, load_optim, save_module, save_optim, scalar,
};
use crate::nets::{Actor, TwinCritic};

/// Adam on one scalar (the log temperature), kept by hand so its state is plain numbers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScalarAdam {
    /// First moment.
    pub m: f64,
    /// Second moment.
    pub v: f64,
    /// Steps taken.
    pub t: u64,
}

impl ScalarAdam {
    /// Fresh state.
    pub fn new() -> Self {
        Self {
            m: 0.0,
            v: 0.0,
            t: 0,
        }
    }
    /// One Adam step (beta1 0.9, beta2 0.999, eps 1e-8) on `x` with gradient `g`.
    pub fn step(&mut self, x: f64, g: f64, lr: f64) -> f64 {
        let (b1, b2, eps) = (0.9, 0.999, 1e-8);
        self.t += 1;
        self.m = b1 * self.m + (1.0 - b1) * g;
        self.v = b2 * self.v + (1.0 - b2) * g * g;
        let mh = self.m / (1.0 - b1.powi(self.t as i32));
        let vh = self.v / (1.0 - b2.powi(self.t as i32));
        x - lr * mh / (vh.sqrt() + eps)
    }
}

impl Default for ScalarAdam {
    fn default() -> Self {
        Self::new()
    }
}

/// What the shared learner needs from an algorithm's hyperparameters.
pub trait SoftConfig: Clone + Serialize + DeserializeOwned {
    /// The learner's name in `Debug` output.
    const NAME: &'static str;
    /// The file of the scalar state in a checkpoint directory (`sac.json`, `cql.json`).
    const STATE_FILE: &'static str;
    /// Checks every field's range.
    fn check(&self) -> Result<()>;
    /// Hidden widths of the actor.
    fn actor_hidden(&self) -> &[usize];
    /// Hidden widths of each critic.
    fn critic_hidden(&self) -> &[usize];
    /// Initial entropy temperature.
    fn init_alpha(&self) -> f64;
    /// Target entropy; `None` means `-act_dim`.
    fn target_entropy(&self) -> Option<f64>;
}

/// The scalar state of a learner that is not in burn records (the checkpoint's
/// [`SoftConfig::STATE_FILE`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SoftState<C> {
    /// Hyperparameters.
    pub config: C,
    /// Observation dimension.
    pub obs_dim: usize,
    /// Action dimension.
    pub act_dim: usize,
    /// `ln alpha` (entropy temperature).
    pub log_alpha: f64,
    /// Adam state of `ln alpha`.
    pub alpha_adam: ScalarAdam,
    /// Gradient updates done.
    pub updates: u64,
}

/// A maximum-entropy actor-critic learner: online actor and critics on the autodiff device,
/// target critics on the plain device, Adam for each, and the temperature.
pub struct SoftLearner<C> {
    /// Hyperparameters.
    pub config: C,
    pub(crate) obs_dim: usize,
    pub(crate) act_dim: usize,
    pub(crate) device: Device,
    pub(crate) plain: Device,
    /// The policy network (autodiff device).
    pub actor: Actor,
    /// The online twin critics (autodiff device).
    pub critic: TwinCritic,
    /// The target twin critics (plain device).
    pub target: TwinCritic,
    pub(crate) actor_opt: ModuleOptimizer,
    pub(crate) critic_opt: ModuleOptimizer,
    pub(crate) log_alpha: f64,
    pub(crate) alpha_adam: ScalarAdam,
    pub(crate) updates: u64,
}

impl<C: SoftConfig> std::fmt::Debug for SoftLearner<C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct(C::NAME)
            .field("obs_dim", &self.obs_dim)
            .field("act_dim", &self.act_dim)
            .field("alpha", &self.alpha())
            .field("updates", &self.updates)
            .finish_non_exhaustive()
    }
}

impl<C: SoftConfig> SoftLearner<C> {
    /// A fresh learner; `seed` fixes every initial weight (actor first, then the critics).
    pub fn new(config: C, obs_dim: usize, act_dim: usize, seed: u64) -> Result<Self> {
        config.check()?;
        let mut init = fresh(obs_dim, act_dim, seed)?;
        let (rng, device) = (&mut init.rng, &init.device);
        let actor = Actor::new(obs_dim, act_dim, config.actor_hidden(), rng, device);
        let critic = TwinCritic::new(obs_dim, act_dim, config.critic_hidden(), rng, device);
        let target = critic.plain_copy();
        Ok(Self {
            log_alpha: config.init_alpha().ln(),
            config,
            obs_dim,
            act_dim,
            device: init.device,
            plain: init.plain,
            actor,
            critic,
            target,
            actor_opt: adam(),
            critic_opt: adam(),
            alpha_adam: ScalarAdam::new(),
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
    /// Current entropy temperature.
    pub fn alpha(&self) -> f64 {
        self.log_alpha.exp()
    }
    /// Gradient updates done so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }
    /// Target entropy in use.
    pub fn target_entropy(&self) -> f64 {
        self.config
            .target_entropy()
            .unwrap_or(-(self.act_dim as f64))
    }

    /// The actor step, then the temperature step, both at learning rate `lr`.
    ///
    /// Actor: minimise `E[alpha log pi(a|s) - min_j Q_j(s, a)]` with `a` reparameterised by
    /// `noise` (standard normal, `[batch, act_dim]`). Temperature: `J(alpha) = E[-ln alpha (log pi
    /// + target_entropy)]`, so `dJ / d ln alpha = -(E[log pi] + target_entropy)`. Returns the
    /// actor loss and `E[log pi]`.
    pub(crate) fn actor_and_temperature_step(
        &mut self,
        obs: Tensor<2>,
        noise: Tensor<2>,
        lr: f64,
    ) -> (f64, f64) {
        let pi = self.actor.sample(obs.clone(), noise);
        let (pq1, pq2) = self.critic.forward(obs, pi.action);
        let loss = (pi.log_prob.clone().mul_scalar(self.alpha()) - pq1.min_pair(pq2)).mean();
        let loss_v = scalar(loss.clone().inner());
        self.actor = adam_step(&mut self.actor_opt, lr, &self.actor, loss);
        let mean_log_pi = scalar(pi.log_prob.inner().mean());
        let g = -(mean_log_pi + self.target_entropy());
        self.log_alpha = self.alpha_adam.step(self.log_alpha, g, lr);
        (loss_v, mean_log_pi)
    }

    /// Polyak averaging of the targets towards the online critics, and one more update counted.
    pub(crate) fn finish_update(&mut self, tau: f64) {
        self.target = self.target.clone().soft_update(&self.critic, tau);
        self.updates += 1;
    }

    /// A plain-device copy of the actor, for acting (`tanh(mean)`).
    pub fn acting_actor(&self) -> Actor {
        self.actor.plain_copy()
    }

    /// The scalar state written to [`SoftConfig::STATE_FILE`].
    pub fn state(&self) -> SoftState<C> {
        SoftState {
            config: self.config.clone(),
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            log_alpha: self.log_alpha,
            alpha_adam: self.alpha_adam,
            updates: self.updates,
        }
    }

    /// Writes the learner into the directory `dir` (created if missing): `actor.bpk`,
    /// `critic.bpk`, `target.bpk`, `actor_optim.bpk`, `critic_optim.bpk` (burnpack records,
    /// including Adam moments) and the scalar state ([`SoftConfig::STATE_FILE`]: config,
    /// temperature and its Adam state). Atomicity is the caller's: write into a fresh directory,
    /// then rename it.
    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| AgentError::io(dir, e))?;
        save_module(&self.actor, &dir.join("actor.bpk"))?;
        save_module(&self.critic, &dir.join("critic.bpk"))?;
        save_module(&self.target, &dir.join("target.bpk"))?;
        save_optim(&self.actor_opt, &dir.join("actor_optim.bpk"))?;
        save_optim(&self.critic_opt, &dir.join("critic_optim.bpk"))?;
        write_json(&dir.join(C::STATE_FILE), &self.state())
    }

    /// Reads a learner written by [`SoftLearner::save`].
    pub fn load(dir: &Path) -> Result<Self> {
        let state: SoftState<C> = read_json(&dir.join(C::STATE_FILE))?;
        let mut l = Self::new(state.config.clone(), state.obs_dim, state.act_dim, 0)?;
        l.actor = load_module(l.actor, &dir.join("actor.bpk"))?;
        l.critic = load_module(l.critic, &dir.join("critic.bpk"))?;
        l.target = load_module(l.target, &dir.join("target.bpk"))?;
        l.actor_opt = load_optim(&dir.join("actor_optim.bpk"))?;
        l.critic_opt = load_optim(&dir.join("critic_optim.bpk"))?;
        l.log_alpha = state.log_alpha;
        l.alpha_adam = state.alpha_adam;
        l.updates = state.updates;
        Ok(l)
    }
}
