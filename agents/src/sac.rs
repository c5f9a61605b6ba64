//! Soft Actor-Critic (Haarnoja et al. 2018, the "applications" version): a tanh-Gaussian actor,
//! twin Q critics with Polyak-averaged targets, and automatic entropy tuning.

use burn::module::Module;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use offdyn_planner::policy::PolicyError;

use crate::error::{AgentError, Result};
use crate::learner::{adam_step, normal_tensor, scalar, td_target};
use crate::nets::tensor2;
use crate::replay::Batch;
use crate::soft::{SoftConfig, SoftLearner, SoftState};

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
        let bad = |field, value: String, why| {
            Err(AgentError::Policy(PolicyError::Config {
                field,
                value,
                why,
            }))
        };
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
pub type SacState = SoftState<SacConfig>;

/// A SAC learner: online actor and critics on the autodiff device, target critics on the plain
/// device, Adam for each, and the temperature ([`SoftLearner`]); checkpoints hold `sac.json`.
pub type Sac = SoftLearner<SacConfig>;

impl SoftConfig for SacConfig {
    const NAME: &'static str = "Sac";
    const STATE_FILE: &'static str = "sac.json";
    fn check(&self) -> Result<()> {
        self.validate()
    }
    fn actor_hidden(&self) -> &[usize] {
        &self.hidden
    }
    fn critic_hidden(&self) -> &[usize] {
        &self.hidden
    }
    fn init_alpha(&self) -> f64 {
        self.init_alpha
    }
    fn target_entropy(&self) -> Option<f64> {
        self.target_entropy
    }
}

impl Sac {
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
        let y = td_target(batch, soft_v, gamma, plain);

        // Critic step.
        let obs = tensor2(batch.obs.clone(), n, o, &self.device);
        let act = tensor2(batch.act.clone(), n, a, &self.device);
        let (q1, q2) = self.critic.forward(obs.clone(), act);
        let q_mean = scalar(q1.clone().inner().mean());
        let critic_loss =
            ((q1 - y.clone()).square().mean() + (q2 - y).square().mean()).mul_scalar(0.5);
        let critic_loss_v = scalar(critic_loss.clone().inner());
        self.critic = adam_step(
            &mut self.critic_opt,
            self.config.lr,
            &self.critic,
            critic_loss,
        );

        // Actor step, then the temperature step.
        let noise = normal_tensor(rng, n, a, &self.device);
        let (actor_loss_v, mean_log_pi) =
            self.actor_and_temperature_step(obs, noise, self.config.lr);

        // Polyak averaging of the targets.
        self.finish_update(self.config.tau);
        UpdateMetrics {
            critic_loss: critic_loss_v,
            actor_loss: actor_loss_v,
            alpha: self.alpha(),
            entropy: -mean_log_pi,
            q_mean,
        }
    }
}
