//! Batch-Constrained deep Q-learning (Fujimoto et al. 2019), continuous-action BCQ: a
//! conditional VAE of the behaviour policy, a perturbation actor that nudges its samples by at
//! most `phi * max_action`, and twin critics trained with the soft clipped double-Q target
//! `lambda min(Q1', Q2') + (1 - lambda) max(Q1', Q2')`. Acting takes the argmax-Q1 over
//! perturbed VAE candidates.

use std::path::Path;

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::prelude::*;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::io::{read_json, write_json};
use crate::learner::{
    adam, adam_step, fresh, load_module, load_optim, normal_tensor, repeat_rows, save_module,
    save_optim, scalar, td_target,
};
use crate::nets::{Mlp, TwinCritic, layer_sizes, tensor2};

use crate::replay::Batch;
pub use offdyn_planner::policy::BcqConfig;
use offdyn_planner::policy::bcq::clipped_latent;
pub use offdyn_planner::policy::bcq::{BcqActingNets, Perturbation, Vae};

/// Losses and statistics of one BCQ update.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BcqMetrics {
    /// `MSE(recon, a) + 0.5 KL`.
    pub vae_loss: f64,
    /// `MSE(Q1, y) + MSE(Q2, y)`.
    pub critic_loss: f64,
    /// `-E[Q1(s, xi(s, a~VAE))]`.
    pub actor_loss: f64,
    /// Mean `Q1` on dataset actions.
    pub q_data: f64,
}

/// The scalar state of a BCQ learner (`bcq.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BcqState {
    /// Hyperparameters.
    pub config: BcqConfig,
    /// Observation dimension.
    pub obs_dim: usize,
    /// Action dimension.
    pub act_dim: usize,
    /// Gradient updates done.
    pub updates: u64,
}

/// A BCQ learner: actor, critics and VAE on the autodiff device, target actor and critics on
/// the plain device.
pub struct Bcq {
    /// Hyperparameters.
    pub config: BcqConfig,
    obs_dim: usize,
    act_dim: usize,
    device: Device,
    plain: Device,
    /// The perturbation actor (autodiff device).
    pub actor: Perturbation,
    /// Its target (plain device).
    pub actor_target: Perturbation,
    /// The twin critics (autodiff device).
    pub critic: TwinCritic,
    /// Their targets (plain device).
    pub critic_target: TwinCritic,
    /// The behaviour VAE (autodiff device).
    pub vae: Vae,
    actor_opt: ModuleOptimizer,
    critic_opt: ModuleOptimizer,
    vae_opt: ModuleOptimizer,
    updates: u64,
}

impl std::fmt::Debug for Bcq {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bcq")
            .field("obs_dim", &self.obs_dim)
            .field("act_dim", &self.act_dim)
            .field("updates", &self.updates)
            .finish_non_exhaustive()
    }
}

impl Bcq {
    /// A fresh learner; `seed` fixes every initial weight.
    pub fn new(config: BcqConfig, obs_dim: usize, act_dim: usize, seed: u64) -> Result<Self> {
        config.validate()?;
        let mut init = fresh(obs_dim, act_dim, seed)?;
        let (rng, device) = (&mut init.rng, &init.device);
        let l = config.latent(act_dim);
        let actor = Perturbation {
            net: Mlp::new(
                &layer_sizes(obs_dim + act_dim, &config.actor_hidden, act_dim),
                rng,
                device,
            ),
        };
        let critic = TwinCritic::new(obs_dim, act_dim, &config.critic_hidden, rng, device);
        let vae = Vae {
            encoder: Mlp::new(
                &layer_sizes(obs_dim + act_dim, &config.vae_hidden, 2 * l),
                rng,
                device,
            ),
            decoder: Mlp::new(
                &layer_sizes(obs_dim + l, &config.vae_hidden, act_dim),
                rng,
                device,
            ),
        };
        Ok(Self {
            actor_target: actor.plain_copy(),
            critic_target: critic.plain_copy(),
            config,
            obs_dim,
            act_dim,
            device: init.device,
            plain: init.plain,
            actor,
            critic,
            vae,
            actor_opt: adam(),
            critic_opt: adam(),
            vae_opt: adam(),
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

    /// One BCQ update: VAE, then critics, then actor, then both targets.
    pub fn update(&mut self, batch: &Batch, rng: &mut ChaCha8Rng) -> BcqMetrics {
        let (n, o, a) = (batch.len, self.obs_dim, self.act_dim);
        let c = self.config.clone();
        let (phi, max_a, l) = (c.phi, c.max_action, c.latent(a));
        let obs = tensor2(batch.obs.clone(), n, o, &self.device);
        let act = tensor2(batch.act.clone(), n, a, &self.device);

        // VAE: reconstruction + 0.5 KL(N(mean, std) || N(0, 1)).
        let (recon, mean, std) = self.vae.forward(
            obs.clone(),
            act.clone(),
            normal_tensor(rng, n, l, &self.device),
            max_a,
        );
        let recon_loss = (recon - act.clone()).square().mean();
        let kl = (std.clone().square().log().add_scalar(1.0) - mean.square() - std.square())
            .mean()
            .mul_scalar(-0.5);
        let vae_loss = recon_loss + kl.mul_scalar(0.5);
        let vae_loss_v = scalar(vae_loss.clone().inner());
        self.vae = adam_step(&mut self.vae_opt, c.lr, &self.vae, vae_loss);

        // Critic target over `target_candidates` perturbed VAE samples per next state:
        // y = r + gamma (1 - d) max_j [lambda min(Q1', Q2') + (1 - lambda) max(Q1', Q2')].
        let k = c.target_candidates;
        let plain = &self.plain;
        let vae_p = self.vae.valid();
        let next_k = tensor2(repeat_rows(&batch.next_obs, o, k), n * k, o, plain);
        let sampled = vae_p.decode(
            next_k.clone(),
            clipped_latent(rng, n * k, l, c.latent_clip, plain),
            max_a,
        );
        let pert = self
            .actor_target
            .forward(next_k.clone(), sampled, phi, max_a);
        let (tq1, tq2) = self.critic_target.forward(next_k, pert);
        let soft = tq1.clone().min_pair(tq2.clone()).mul_scalar(c.lambda)
            + tq1.max_pair(tq2).mul_scalar(1.0 - c.lambda);
        let best = soft.reshape([n, k]).max_dim(1);
        let y = td_target(batch, best, c.gamma, plain);
        let (q1, q2) = self.critic.forward(obs.clone(), act);
        let q_data = scalar(q1.clone().inner().mean());
        let critic_loss = (q1 - y.clone()).square().mean() + (q2 - y).square().mean();
        let critic_loss_v = scalar(critic_loss.clone().inner());
        self.critic = adam_step(&mut self.critic_opt, c.lr, &self.critic, critic_loss);

        // Actor: maximise Q1(s, xi(s, a)) for a drawn from the (updated) VAE.
        let sampled = self
            .vae
            .valid()
            .decode(
                tensor2(batch.obs.clone(), n, o, plain),
                clipped_latent(rng, n, l, c.latent_clip, plain),
                max_a,
            )
            .autodiff();
        let pert = self.actor.forward(obs.clone(), sampled, phi, max_a);
        let (aq1, _) = self.critic.forward(obs, pert);
        let actor_loss = aq1.mean().neg();
        let actor_loss_v = scalar(actor_loss.clone().inner());
        self.actor = adam_step(&mut self.actor_opt, c.lr, &self.actor, actor_loss);

        self.critic_target = self.critic_target.clone().soft_update(&self.critic, c.tau);
        self.actor_target = Perturbation {
            net: self
                .actor_target
                .net
                .clone()
                .soft_update(&self.actor.net, c.tau),
        };
        self.updates += 1;
        BcqMetrics {
            vae_loss: vae_loss_v,
            critic_loss: critic_loss_v,
            actor_loss: actor_loss_v,
            q_data,
        }
    }

    /// Plain-device copies of the networks used for acting.
    pub fn acting_nets(&self) -> BcqActingNets {
        BcqActingNets {
            actor: self.actor.plain_copy(),
            critic: self.critic.plain_copy(),
            vae: Vae {
                encoder: self.vae.encoder.plain_copy(),
                decoder: self.vae.decoder.plain_copy(),
            },
        }
    }

    /// The scalar state written to `bcq.json`.
    pub fn state(&self) -> BcqState {
        BcqState {
            config: self.config.clone(),
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            updates: self.updates,
        }
    }

    /// Writes the learner into `dir`: the five networks, three Adam states and `bcq.json`.
    /// Atomicity is the caller's.
    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| AgentError::io(dir, e))?;
        save_module(&self.actor, &dir.join("actor.bpk"))?;
        save_module(&self.actor_target, &dir.join("actor_target.bpk"))?;
        save_module(&self.critic, &dir.join("critic.bpk"))?;
        save_module(&self.critic_target, &dir.join("critic_target.bpk"))?;
        save_module(&self.vae, &dir.join("vae.bpk"))?;
        for (opt, name) in [
            (&self.actor_opt, "actor_optim.bpk"),
            (&self.critic_opt, "critic_optim.bpk"),
            (&self.vae_opt, "vae_optim.bpk"),
        ] {
            save_optim(opt, &dir.join(name))?;
        }
        write_json(&dir.join("bcq.json"), &self.state())
    }

    /// Reads a learner written by [`Bcq::save`].
    pub fn load(dir: &Path) -> Result<Self> {
        let state: BcqState = read_json(&dir.join("bcq.json"))?;
        let mut b = Self::new(state.config.clone(), state.obs_dim, state.act_dim, 0)?;
        b.actor = load_module(b.actor, &dir.join("actor.bpk"))?;
        b.actor_target = load_module(b.actor_target, &dir.join("actor_target.bpk"))?;
        b.critic = load_module(b.critic, &dir.join("critic.bpk"))?;
        b.critic_target = load_module(b.critic_target, &dir.join("critic_target.bpk"))?;
        b.vae = load_module(b.vae, &dir.join("vae.bpk"))?;
        b.actor_opt = load_optim(&dir.join("actor_optim.bpk"))?;
        b.critic_opt = load_optim(&dir.join("critic_optim.bpk"))?;
        b.vae_opt = load_optim(&dir.join("vae_optim.bpk"))?;
        b.updates = state.updates;
        Ok(b)
    }
}
