//! Soft Actor-Critic (Haarnoja et al. 2018, the "applications" version): a tanh-Gaussian actor,
//! twin Q critics with Polyak-averaged targets, and automatic entropy tuning.

use std::path::Path;

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::io::{read_json, write_json};
use crate::nets::{Actor, TwinCritic, tensor2};
use crate::replay::Batch;

/// SAC hyperparameters. Defaults are the standard ones (Haarnoja et al. 2018b).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SacConfig {
    /// Hidden layer widths of actor and critics.
    pub hidden: Vec<usize>,
    /// Discount factor.
    pub gamma: f64,
    /// Polyak coefficient of the target critics.
    pub tau: f64,
    /// Adam learning rate of actor, critics and temperature.
    pub lr: f64,
    /// Minibatch size.
    pub batch_size: usize,
    /// Replay buffer capacity (transitions).
    pub buffer_capacity: usize,
    /// Uniform-random environment steps before learning starts.
    pub warmup_steps: u64,
    /// Initial entropy temperature alpha.
    pub init_alpha: f64,
    /// Target entropy; `None` means `-act_dim`.
    pub target_entropy: Option<f64>,
    /// Gradient updates per environment step once learning has started.
    pub updates_per_step: usize,
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256],
            gamma: 0.99,
            tau: 0.005,
            lr: 3e-4,
            batch_size: 256,
            buffer_capacity: 1_000_000,
            warmup_steps: 5_000,
            init_alpha: 1.0,
            target_entropy: None,
            updates_per_step: 1,
        }
    }
}

impl SacConfig {
    /// Checks every field's range.
    pub fn validate(&self) -> Result<()> {
        let bad = |field, value: String, why| Err(AgentError::Config { field, value, why });
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return bad("hidden", format!("{:?}", self.hidden), "non-empty, all > 0");
        }
        if !(0.0..1.0).contains(&self.gamma) {
            return bad("gamma", self.gamma.to_string(), "in [0, 1)");
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return bad("tau", self.tau.to_string(), "in (0, 1]");
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return bad("lr", self.lr.to_string(), "positive and finite");
        }
        if self.batch_size == 0 {
            return bad("batch_size", "0".into(), "at least 1");
        }
        if self.buffer_capacity < self.batch_size {
            return bad(
                "buffer_capacity",
                self.buffer_capacity.to_string(),
                "at least batch_size",
            );
        }
        if !(self.init_alpha > 0.0 && self.init_alpha.is_finite()) {
            return bad("init_alpha", self.init_alpha.to_string(), "positive");
        }
        if self.target_entropy.is_some_and(|t| !t.is_finite()) {
            return bad(
                "target_entropy",
                format!("{:?}", self.target_entropy),
                "finite",
            );
        }
        if self.updates_per_step == 0 {
            return bad("updates_per_step", "0".into(), "at least 1");
        }
        Ok(())
    }
}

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

/// Losses and statistics of one gradient update.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct UpdateMetrics {
    /// `0.5 * (MSE(Q1, y) + MSE(Q2, y))`.
    pub critic_loss: f64,
    /// `E[alpha log pi - min Q]`.
    pub actor_loss: f64,
    /// Temperature after the update.
    pub alpha: f64,
    /// Policy entropy estimate `-E[log pi]`.
    pub entropy: f64,
    /// Mean of `Q1` on the batch.
    pub q_mean: f64,
}

/// The scalar state of a SAC learner that is not in burn records (`sac.json` in a checkpoint).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SacState {
    /// Hyperparameters.
    pub config: SacConfig,
    /// Observation dimension.
    pub obs_dim: usize,
    /// Action dimension.
    pub act_dim: usize,
    /// `ln alpha`.
    pub log_alpha: f64,
    /// Adam state of `ln alpha`.
    pub alpha_adam: ScalarAdam,
    /// Gradient updates done.
    pub updates: u64,
}

/// A SAC learner: online actor and critics on the autodiff device, target critics on the plain
/// device, Adam for each, and the temperature.
pub struct Sac {
    /// Hyperparameters.
    pub config: SacConfig,
    obs_dim: usize,
    act_dim: usize,
    device: Device,
    plain: Device,
    /// The policy network (autodiff device).
    pub actor: Actor,
    /// The online twin critics (autodiff device).
    pub critic: TwinCritic,
    /// The target twin critics (plain device).
    pub target: TwinCritic,
    actor_opt: ModuleOptimizer,
    critic_opt: ModuleOptimizer,
    log_alpha: f64,
    alpha_adam: ScalarAdam,
    updates: u64,
}

impl std::fmt::Debug for Sac {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Sac")
            .field("obs_dim", &self.obs_dim)
            .field("act_dim", &self.act_dim)
            .field("alpha", &self.alpha())
            .field("updates", &self.updates)
            .finish_non_exhaustive()
    }
}

/// Standard normal draws as a `[rows, cols]` tensor.
fn normal_tensor(rng: &mut ChaCha8Rng, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    let v: Vec<f32> = (0..rows * cols)
        .map(|_| StandardNormal.sample(rng))
        .collect();
    tensor2(v, rows, cols, device)
}

fn scalar(t: Tensor<1>) -> f64 {
    t.into_data()
        .iter::<f32>()
        .next()
        .map_or(f64::NAN, f64::from)
}

fn adam(eps: f32) -> ModuleOptimizer {
    AdamConfig::new().with_epsilon(eps).init()
}

impl Sac {
    /// A fresh learner; `seed` fixes every initial weight.
    pub fn new(config: SacConfig, obs_dim: usize, act_dim: usize, seed: u64) -> Result<Self> {
        config.validate()?;
        if obs_dim == 0 || act_dim == 0 {
            return Err(AgentError::Config {
                field: "obs_dim/act_dim",
                value: format!("{obs_dim}/{act_dim}"),
                why: "both at least 1",
            });
        }
        let plain = Device::flex();
        let device = plain.clone().autodiff();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let actor = Actor::new(obs_dim, act_dim, &config.hidden, &mut rng, &device);
        let critic = TwinCritic::new(obs_dim, act_dim, &config.hidden, &mut rng, &device);
        let target = critic.plain_copy();
        Ok(Self {
            log_alpha: config.init_alpha.ln(),
            config,
            obs_dim,
            act_dim,
            device,
            plain,
            actor,
            critic,
            target,
            actor_opt: adam(1e-8),
            critic_opt: adam(1e-8),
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
    /// Current temperature.
    pub fn alpha(&self) -> f64 {
        self.log_alpha.exp()
    }
    /// Gradient updates done so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }
    /// Target entropy in use.
    pub fn target_entropy(&self) -> f64 {
        self.config.target_entropy.unwrap_or(-(self.act_dim as f64))
    }

    /// One SAC update on `batch`; `rng` supplies the reparameterisation noise.
    pub fn update(&mut self, batch: &Batch, rng: &mut ChaCha8Rng) -> UpdateMetrics {
        let (n, o, a) = (batch.len, self.obs_dim, self.act_dim);
        let gamma = self.config.gamma;
        let alpha = self.alpha();
        let plain = &self.plain;

        // Critic target: y = r + gamma (1 - done) (min_j Q'_j(s', a') - alpha log pi(a'|s')).
        let next_obs_p = tensor2(batch.next_obs.clone(), n, o, plain);
        let actor_p = self.actor.valid();
        let next = actor_p.sample(next_obs_p.clone(), normal_tensor(rng, n, a, plain));
        let (tq1, tq2) = self.target.forward(next_obs_p, next.action);
        let soft_v = tq1.min_pair(tq2) - next.log_prob.mul_scalar(alpha);
        let rew = tensor2(batch.rew.clone(), n, 1, plain);
        let not_done = tensor2(batch.done.iter().map(|d| 1.0 - d).collect(), n, 1, plain);
        let y = (rew + not_done * soft_v.mul_scalar(gamma))
            .detach()
            .autodiff();

        // Critic step.
        let obs = tensor2(batch.obs.clone(), n, o, &self.device);
        let act = tensor2(batch.act.clone(), n, a, &self.device);
        let (q1, q2) = self.critic.forward(obs.clone(), act);
        let q_mean = scalar(q1.clone().inner().mean());
        let critic_loss =
            ((q1 - y.clone()).square().mean() + (q2 - y).square().mean()).mul_scalar(0.5);
        let critic_loss_v = scalar(critic_loss.clone().inner());
        let grads = GradientsParams::from_grads(critic_loss.backward(), &self.critic);
        self.critic = self
            .critic_opt
            .step(self.config.lr, self.critic.clone(), grads);

        // Actor step: minimise E[alpha log pi(a|s) - min_j Q_j(s, a)], a reparameterised.
        let pi = self
            .actor
            .sample(obs.clone(), normal_tensor(rng, n, a, &self.device));
        let (pq1, pq2) = self.critic.forward(obs, pi.action);
        let actor_loss = (pi.log_prob.clone().mul_scalar(alpha) - pq1.min_pair(pq2)).mean();
        let actor_loss_v = scalar(actor_loss.clone().inner());
        let grads = GradientsParams::from_grads(actor_loss.backward(), &self.actor);
        self.actor = self
            .actor_opt
            .step(self.config.lr, self.actor.clone(), grads);

        // Temperature step: J(alpha) = E[-ln alpha (log pi + target_entropy)], so
        // dJ / d ln alpha = -(E[log pi] + target_entropy).
        let mean_log_pi = scalar(pi.log_prob.inner().mean());
        let g = -(mean_log_pi + self.target_entropy());
        self.log_alpha = self.alpha_adam.step(self.log_alpha, g, self.config.lr);

        // Polyak averaging of the targets.
        self.target = self
            .target
            .clone()
            .soft_update(&self.critic, self.config.tau);
        self.updates += 1;
        UpdateMetrics {
            critic_loss: critic_loss_v,
            actor_loss: actor_loss_v,
            alpha: self.alpha(),
            entropy: -mean_log_pi,
            q_mean,
        }
    }

    /// A plain-device copy of the actor, for acting.
    pub fn acting_actor(&self) -> Actor {
        self.actor.plain_copy()
    }

    /// Writes the learner into the directory `dir` (created if missing): `actor.bpk`,
    /// `critic.bpk`, `target.bpk`, `actor_optim.bpk`, `critic_optim.bpk` (burnpack records,
    /// including Adam moments) and `sac.json` (config, temperature and its Adam state).
    /// Atomicity is the caller's: write into a fresh directory, then rename it.
    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| AgentError::io(dir, e))?;
        let rec = |r: std::result::Result<(), burn::store::RecordError>, name: &str| {
            r.map_err(|e| AgentError::checkpoint(&dir.join(name), e.to_string()))
        };
        rec(
            self.actor.clone().save_file(dir.join("actor.bpk")),
            "actor.bpk",
        )?;
        rec(
            self.critic.clone().save_file(dir.join("critic.bpk")),
            "critic.bpk",
        )?;
        rec(
            self.target.clone().save_file(dir.join("target.bpk")),
            "target.bpk",
        )?;
        rec(
            self.actor_opt.save(dir.join("actor_optim.bpk")),
            "actor_optim.bpk",
        )?;
        rec(
            self.critic_opt.save(dir.join("critic_optim.bpk")),
            "critic_optim.bpk",
        )?;
        write_json(&dir.join("sac.json"), &self.state())
    }

    /// The scalar state written to `sac.json`.
    pub fn state(&self) -> SacState {
        SacState {
            config: self.config.clone(),
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            log_alpha: self.log_alpha,
            alpha_adam: self.alpha_adam,
            updates: self.updates,
        }
    }

    /// Reads a learner written by [`Sac::save`].
    pub fn load(dir: &Path) -> Result<Self> {
        let state: SacState = read_json(&dir.join("sac.json"))?;
        let mut sac = Self::new(state.config.clone(), state.obs_dim, state.act_dim, 0)?;
        let rec = |name: &str| {
            let p = dir.join(name);
            burn::store::ModuleRecord::load(&p)
                .map_err(|e| AgentError::checkpoint(&p, e.to_string()))
        };
        let fit = |name: &str, e: burn::store::RecordError| {
            AgentError::checkpoint(&dir.join(name), e.to_string())
        };
        sac.actor = sac
            .actor
            .try_load_record(rec("actor.bpk")?)
            .map_err(|e| fit("actor.bpk", e))?;
        sac.critic = sac
            .critic
            .try_load_record(rec("critic.bpk")?)
            .map_err(|e| fit("critic.bpk", e))?;
        sac.target = sac
            .target
            .try_load_record(rec("target.bpk")?)
            .map_err(|e| fit("target.bpk", e))?;
        sac.actor_opt = adam(1e-8)
            .load(dir.join("actor_optim.bpk"))
            .map_err(|e| fit("actor_optim.bpk", e))?;
        sac.critic_opt = adam(1e-8)
            .load(dir.join("critic_optim.bpk"))
            .map_err(|e| fit("critic_optim.bpk", e))?;
        sac.log_alpha = state.log_alpha;
        sac.alpha_adam = state.alpha_adam;
        sac.updates = state.updates;
        Ok(sac)
    }
}
