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

/// Clamp of the VAE encoder's log standard deviation (BCQ's code).
const VAE_LOG_STD: (f64, f64) = (-4.0, 15.0);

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
        let bad = |field, value: String, why| Err(AgentError::Config { field, value, why });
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

/// The perturbation actor `xi_phi(s, a)`: `clip(a + phi * max_action * tanh(f([s | a])))`.
#[derive(Module, Debug)]
pub struct Perturbation {
    /// `f`, `obs_dim + act_dim -> hidden.. -> act_dim`.
    pub net: Mlp,
}

impl Perturbation {
    /// The perturbed actions, `[batch, act_dim]`, within `phi * max_action` of `act` and
    /// clipped to `[-max_action, max_action]`.
    pub fn forward(&self, obs: Tensor<2>, act: Tensor<2>, phi: f64, max_action: f64) -> Tensor<2> {
        let x = Tensor::cat(vec![obs, act.clone()], 1);
        let delta = self.net.forward(x).tanh().mul_scalar(phi * max_action);
        (act + delta).clamp(-max_action, max_action)
    }

    fn plain_copy(&self) -> Self {
        Self {
            net: self.net.plain_copy(),
        }
    }
}

/// The conditional VAE of the behaviour policy: encoder `[s | a] -> (mean, log_std)` of the
/// latent, decoder `[s | z] -> max_action * tanh(.)`.
#[derive(Module, Debug)]
pub struct Vae {
    /// Encoder, `obs_dim + act_dim -> hidden.. -> 2 * latent` (`[mean | log_std]`).
    pub encoder: Mlp,
    /// Decoder, `obs_dim + latent -> hidden.. -> act_dim`.
    pub decoder: Mlp,
}

impl Vae {
    fn latent(&self) -> usize {
        self.encoder
            .layers
            .last()
            .map(|l| l.weight.shape().dims::<2>()[1] / 2)
            .unwrap_or(0)
    }

    /// Decodes latents `z` (`[batch, latent]`) at `obs` into actions.
    pub fn decode(&self, obs: Tensor<2>, z: Tensor<2>, max_action: f64) -> Tensor<2> {
        self.decoder
            .forward(Tensor::cat(vec![obs, z], 1))
            .tanh()
            .mul_scalar(max_action)
    }

    /// Reconstruction, latent mean and latent std for `[s | a]`, with `noise` standard normal
    /// draws `[batch, latent]` for the reparameterisation.
    pub fn forward(
        &self,
        obs: Tensor<2>,
        act: Tensor<2>,
        noise: Tensor<2>,
        max_action: f64,
    ) -> (Tensor<2>, Tensor<2>, Tensor<2>) {
        let l = self.latent();
        let h = self.encoder.forward(Tensor::cat(vec![obs.clone(), act], 1));
        let mean = h.clone().narrow(1, 0, l);
        let std = h.narrow(1, l, l).clamp(VAE_LOG_STD.0, VAE_LOG_STD.1).exp();
        let z = mean.clone() + std.clone() * noise;
        (self.decode(obs, z, max_action), mean, std)
    }
}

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

/// Latent draws `N(0, 1)` clipped to `[-clip, clip]`, `[rows, latent]`.
fn clipped_latent(
    rng: &mut ChaCha8Rng,
    rows: usize,
    latent: usize,
    clip: f64,
    device: &Device,
) -> Tensor<2> {
    normal_tensor(rng, rows, latent, device).clamp(-clip, clip)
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

/// The plain-device networks BCQ acts with.
#[derive(Module, Debug)]
pub struct BcqActingNets {
    /// Perturbation actor.
    pub actor: Perturbation,
    /// Twin critics (only `q1` ranks candidates).
    pub critic: TwinCritic,
    /// Behaviour VAE (only the decoder is used).
    pub vae: Vae,
}

impl BcqActingNets {
    /// Actions for `n` states (`obs`, row-major `n * obs_dim`): per state, `candidates`
    /// perturbed VAE samples ranked by `Q1`, the best returned. `n * act_dim` values.
    pub fn act(
        &self,
        obs: &[f32],
        obs_dim: usize,
        config: &BcqConfig,
        candidates: usize,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Vec<f32> {
        let n = obs.len() / obs_dim.max(1);
        let k = candidates.max(1);
        if n == 0 {
            return Vec::new();
        }
        let l = self.vae.latent();
        let s = tensor2(repeat_rows(obs, obs_dim, k), n * k, obs_dim, device);
        let z = clipped_latent(rng, n * k, l, config.latent_clip, device);
        let sampled = self.vae.decode(s.clone(), z, config.max_action);
        let pert = self
            .actor
            .forward(s.clone(), sampled, config.phi, config.max_action);
        let (q1, _) = self.critic.forward(s, pert.clone());
        let best: Vec<i64> = q1
            .reshape([n, k])
            .argmax(1)
            .into_data()
            .iter::<i64>()
            .collect();
        let acts: Vec<f32> = pert.into_data().iter::<f32>().collect();
        let a = acts.len() / (n * k);
        let mut out = Vec::with_capacity(n * a);
        for (i, &j) in best.iter().enumerate() {
            let row = i * k + (j.max(0) as usize).min(k - 1);
            out.extend_from_slice(&acts[row * a..(row + 1) * a]);
        }
        out
    }
}
