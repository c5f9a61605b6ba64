//! The networks BCQ acts with (Fujimoto et al. 2019): the behaviour VAE, the perturbation
//! actor and the twin critics that rank candidates. The learner that trains them is
//! `offdyn_agents::bcq`.

use burn::module::Module;
use burn::prelude::*;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

use super::config::BcqConfig;
use super::nets::{Mlp, TwinCritic, layer_sizes, normal_tensor, repeat_rows, tensor2};

/// Clamp of the VAE encoder's log standard deviation (BCQ's code).
pub const VAE_LOG_STD: (f64, f64) = (-4.0, 15.0);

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

    /// A copy on the plain (non-autodiff) device, sharing no state with `self`.
    pub fn plain_copy(&self) -> Self {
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
    /// The latent size (half the encoder's output width).
    pub fn latent(&self) -> usize {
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

/// Latent draws `N(0, 1)` clipped to `[-clip, clip]`, `[rows, latent]`.
pub fn clipped_latent(
    rng: &mut ChaCha8Rng,
    rows: usize,
    latent: usize,
    clip: f64,
    device: &Device,
) -> Tensor<2> {
    normal_tensor(rng, rows, latent, device).clamp(-clip, clip)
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
    /// Fresh networks of the shapes of `config` on `device` (weights to be loaded): the
    /// perturbation actor, the twin critics and the VAE, in the learner's order of draws.
    pub fn fresh(config: &BcqConfig, obs_dim: usize, act_dim: usize, device: &Device) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let l = config.latent(act_dim);
        let actor = Perturbation {
            net: Mlp::new(
                &layer_sizes(obs_dim + act_dim, &config.actor_hidden, act_dim),
                &mut rng,
                device,
            ),
        };
        let critic = TwinCritic::new(obs_dim, act_dim, &config.critic_hidden, &mut rng, device);
        let vae = Vae {
            encoder: Mlp::new(
                &layer_sizes(obs_dim + act_dim, &config.vae_hidden, 2 * l),
                &mut rng,
                device,
            ),
            decoder: Mlp::new(
                &layer_sizes(obs_dim + l, &config.vae_hidden, act_dim),
                &mut rng,
                device,
            ),
        };
        Self { actor, critic, vae }
    }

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
