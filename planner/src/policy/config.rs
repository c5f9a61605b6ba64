//! The hyperparameters of the offline learners that a policy's manifest carries: network shapes
//! and acting settings, and the training settings they were trained with.

use serde::{Deserialize, Serialize};

use super::error::{PolicyError, Result};

/// CQL hyperparameters (Kumar et al. 2020; CORL's defaults where the paper is silent).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CqlConfig {
    /// Hidden widths of the actor.
    pub actor_hidden: Vec<usize>,
    /// Hidden widths of each critic.
    pub critic_hidden: Vec<usize>,
    /// Discount factor.
    pub gamma: f64,
    /// Polyak coefficient of the target critics.
    pub tau: f64,
    /// Adam learning rate of the actor and the temperature.
    pub actor_lr: f64,
    /// Adam learning rate of the critics.
    pub critic_lr: f64,
    /// Minibatch size.
    pub batch_size: usize,
    /// Weight of the conservative penalty (the paper's alpha: 5 or 10).
    pub cql_alpha: f64,
    /// Sampled actions per state and per proposal (uniform, policy at `s`, policy at `s'`).
    pub n_actions: usize,
    /// Temperature of the log-sum-exp.
    pub temperature: f64,
    /// Initial entropy temperature.
    pub init_alpha: f64,
    /// Target entropy; `None` means `-act_dim`.
    pub target_entropy: Option<f64>,
}

impl Default for CqlConfig {
    fn default() -> Self {
        Self {
            actor_hidden: vec![256, 256, 256],
            critic_hidden: vec![256, 256, 256],
            gamma: 0.99,
            tau: 0.005,
            actor_lr: 1e-4,
            critic_lr: 3e-4,
            batch_size: 256,
            cql_alpha: 10.0,
            n_actions: 10,
            temperature: 1.0,
            init_alpha: 1.0,
            target_entropy: None,
        }
    }
}

impl CqlConfig {
    /// Checks every field's range.
    pub fn validate(&self) -> Result<()> {
        let bad = |field, value: String, why| Err(PolicyError::Config { field, value, why });
        for (field, h) in [
            ("cql.actor_hidden", &self.actor_hidden),
            ("cql.critic_hidden", &self.critic_hidden),
        ] {
            if h.is_empty() || h.contains(&0) {
                return bad(field, format!("{h:?}"), "non-empty, all > 0");
            }
        }
        if !(0.0..1.0).contains(&self.gamma) {
            return bad("cql.gamma", self.gamma.to_string(), "in [0, 1)");
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return bad("cql.tau", self.tau.to_string(), "in (0, 1]");
        }
        for (field, lr) in [
            ("cql.actor_lr", self.actor_lr),
            ("cql.critic_lr", self.critic_lr),
        ] {
            if !(lr > 0.0 && lr.is_finite()) {
                return bad(field, lr.to_string(), "positive and finite");
            }
        }
        if self.batch_size == 0 {
            return bad("cql.batch_size", "0".into(), "at least 1");
        }
        if !(self.cql_alpha >= 0.0 && self.cql_alpha.is_finite()) {
            return bad(
                "cql.cql_alpha",
                self.cql_alpha.to_string(),
                "non-negative and finite",
            );
        }
        if self.n_actions == 0 {
            return bad("cql.n_actions", "0".into(), "at least 1");
        }
        if !(self.temperature > 0.0 && self.temperature.is_finite()) {
            return bad(
                "cql.temperature",
                self.temperature.to_string(),
                "positive and finite",
            );
        }
        if !(self.init_alpha > 0.0 && self.init_alpha.is_finite()) {
            return bad(
                "cql.init_alpha",
                self.init_alpha.to_string(),
                "positive and finite",
            );
        }
        if self.target_entropy.is_some_and(|t| !t.is_finite()) {
            return bad(
                "cql.target_entropy",
                format!("{:?}", self.target_entropy),
                "finite",
            );
        }
        Ok(())
    }
}

/// BCQ hyperparameters (Fujimoto et al. 2019 and its code, sfujim/BCQ).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BcqConfig {
    /// Hidden widths of the perturbation actor.
    pub actor_hidden: Vec<usize>,
    /// Hidden widths of each critic.
    pub critic_hidden: Vec<usize>,
    /// Hidden widths of the VAE encoder and decoder.
    pub vae_hidden: Vec<usize>,
    /// Latent size; `None` means `2 * act_dim`.
    pub latent_dim: Option<usize>,
    /// Latent samples are clipped to `[-latent_clip, latent_clip]` when decoding without an
    /// encoder.
    pub latent_clip: f64,
    /// Largest perturbation as a fraction of `max_action`.
    pub phi: f64,
    /// Weight of `min` in the soft clipped double-Q target.
    pub lambda: f64,
    /// Actions lie in `[-max_action, max_action]`.
    pub max_action: f64,
    /// Discount factor.
    pub gamma: f64,
    /// Polyak coefficient of the target actor and critics.
    pub tau: f64,
    /// Adam learning rate of actor, critics and VAE.
    pub lr: f64,
    /// Minibatch size.
    pub batch_size: usize,
    /// Candidate actions per next state in the critic target (BCQ: 10).
    pub target_candidates: usize,
    /// Candidate actions per state when acting (BCQ: 100).
    pub act_candidates: usize,
}

impl Default for BcqConfig {
    fn default() -> Self {
        Self {
            actor_hidden: vec![400, 300],
            critic_hidden: vec![400, 300],
            vae_hidden: vec![750, 750],
            latent_dim: None,
            latent_clip: 0.5,
            phi: 0.05,
            lambda: 0.75,
            max_action: 1.0,
            gamma: 0.99,
            tau: 0.005,
            lr: 1e-3,
            batch_size: 100,
            target_candidates: 10,
            act_candidates: 100,
        }
    }
}

impl BcqConfig {
    /// Checks every field's range.
    pub fn validate(&self) -> Result<()> {
        let bad = |field, value: String, why| Err(PolicyError::Config { field, value, why });
        for (field, h) in [
            ("bcq.actor_hidden", &self.actor_hidden),
            ("bcq.critic_hidden", &self.critic_hidden),
            ("bcq.vae_hidden", &self.vae_hidden),
        ] {
            if h.is_empty() || h.contains(&0) {
                return bad(field, format!("{h:?}"), "non-empty, all > 0");
            }
        }
        if self.latent_dim == Some(0) {
            return bad(
                "bcq.latent_dim",
                "0".into(),
                "at least 1 (or null for 2 * act_dim)",
            );
        }
        if !(self.latent_clip > 0.0 && self.latent_clip.is_finite()) {
            return bad(
                "bcq.latent_clip",
                self.latent_clip.to_string(),
                "positive and finite",
            );
        }
        if !(0.0..=1.0).contains(&self.phi) {
            return bad("bcq.phi", self.phi.to_string(), "in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.lambda) {
            return bad("bcq.lambda", self.lambda.to_string(), "in [0, 1]");
        }
        if !(self.max_action > 0.0 && self.max_action.is_finite()) {
            return bad(
                "bcq.max_action",
                self.max_action.to_string(),
                "positive and finite",
            );
        }
        if !(0.0..1.0).contains(&self.gamma) {
            return bad("bcq.gamma", self.gamma.to_string(), "in [0, 1)");
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return bad("bcq.tau", self.tau.to_string(), "in (0, 1]");
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return bad("bcq.lr", self.lr.to_string(), "positive and finite");
        }
        for (field, v) in [
            ("bcq.batch_size", self.batch_size),
            ("bcq.target_candidates", self.target_candidates),
            ("bcq.act_candidates", self.act_candidates),
        ] {
            if v == 0 {
                return bad(field, "0".into(), "at least 1");
            }
        }
        Ok(())
    }

    /// The latent size in use for `act_dim`.
    pub fn latent(&self, act_dim: usize) -> usize {
        self.latent_dim.unwrap_or(2 * act_dim)
    }
}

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
        let bad = |field, value: String, why| Err(PolicyError::Config { field, value, why });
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
