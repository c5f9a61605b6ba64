//! Conservative Q-Learning (Kumar et al. 2020), the `CQL(H)` variant with importance-sampled
//! log-sum-exp as in the authors' code and CORL: a tanh-Gaussian actor with automatic entropy
//! tuning, twin critics (3 x 256 in the paper preset) with Polyak-averaged targets, and the
//! conservative penalty that pushes Q down on sampled actions and up on dataset actions.
//!
//! Observations fed to a [`Cql`] are whatever the caller gives (the offline loop normalizes
//! them); actions are in `[-1, 1]`.

use burn::module::Module;
use burn::prelude::*;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::learner::{adam_step, normal_tensor, repeat_rows, scalar, td_target};
use crate::nets::tensor2;

use crate::replay::Batch;
use crate::soft::{SoftConfig, SoftLearner, SoftState};
pub use offdyn_planner::policy::CqlConfig;

/// Losses and statistics of one CQL update.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CqlMetrics {
    /// `MSE(Q1, y) + MSE(Q2, y)`.
    pub td_loss: f64,
    /// Mean over both critics of the conservative penalty (before the `cql_alpha` weight).
    pub cql_penalty: f64,
    /// `td_loss + cql_alpha * (penalty_1 + penalty_2)`.
    pub critic_loss: f64,
    /// `E[alpha log pi - min Q]`.
    pub actor_loss: f64,
    /// Temperature after the update.
    pub alpha: f64,
    /// `-E[log pi]`.
    pub entropy: f64,
    /// Mean `Q1` on dataset actions.
    pub q_data: f64,
}

// CQL(H) conservative penalty
/// The conservative penalty of CQL(H) for one critic, averaged over the batch:
/// `mean_i [ T * logsumexp_j(q_ood[i, j] / T) - q_data[i] ]`.
///
/// `q_ood` is `[batch, m]`: Q of the sampled actions minus their log proposal densities
/// (importance sampling), `q_data` is `[batch, 1]`: Q of the dataset actions. Minimising it
/// lowers Q on sampled (out-of-distribution) actions and raises it on dataset actions.
pub fn conservative_penalty(q_ood: Tensor<2>, q_data: Tensor<2>, temperature: f64) -> Tensor<1> {
    let x = q_ood.div_scalar(temperature);
    // Stable log-sum-exp: the shift is a constant, so gradients are unchanged.
    let m = x.clone().max_dim(1).detach();
    let lse = (x - m.clone()).exp().sum_dim(1).log() + m;
    (lse.mul_scalar(temperature) - q_data).mean()
}

/// The scalar state of a CQL learner that is not in burn records (`cql.json`).
pub type CqlState = SoftState<CqlConfig>;

/// A CQL learner: actor and critics on the autodiff device, target critics on the plain device
/// ([`SoftLearner`]); checkpoints hold `cql.json`.
pub type Cql = SoftLearner<CqlConfig>;

impl SoftConfig for CqlConfig {
    const NAME: &'static str = "Cql";
    const STATE_FILE: &'static str = "cql.json";
    fn check(&self) -> Result<()> {
        Ok(self.validate()?)
    }
    fn actor_hidden(&self) -> &[usize] {
        &self.actor_hidden
    }
    fn critic_hidden(&self) -> &[usize] {
        &self.critic_hidden
    }
    fn init_alpha(&self) -> f64 {
        self.init_alpha
    }
    fn target_entropy(&self) -> Option<f64> {
        self.target_entropy
    }
}

impl Cql {
    /// `Q1(s, a)` of the online critic for `n` rows (plain device, no gradients).
    pub fn q1_values(&self, obs: &[f32], act: &[f32]) -> Vec<f32> {
        let n = obs.len() / self.obs_dim;
        let critic = self.critic.valid();
        let (q1, _) = critic.forward(
            tensor2(obs.to_vec(), n, self.obs_dim, &self.plain),
            tensor2(act.to_vec(), n, self.act_dim, &self.plain),
        );
        q1.into_data().iter::<f32>().collect()
    }

    /// One CQL update: actor and temperature on the current critics, then the critics with the
    /// TD loss plus the conservative penalty, then the targets.
    pub fn update(&mut self, batch: &Batch, rng: &mut ChaCha8Rng) -> CqlMetrics {
        let (n, o, a) = (batch.len, self.obs_dim, self.act_dim);
        let k = self.config.n_actions;
        let obs = tensor2(batch.obs.clone(), n, o, &self.device);

        // Actor and temperature, both at the actor's learning rate.
        let noise = normal_tensor(rng, n, a, &self.device);
        let (actor_loss_v, mean_log_pi) =
            self.actor_and_temperature_step(obs.clone(), noise, self.config.actor_lr);

        // TD target without entropy backup (CORL's default): y = r + gamma (1 - d) min Q'(s', a').
        let plain = &self.plain;
        let actor_p = self.actor.valid();
        let next_obs_p = tensor2(batch.next_obs.clone(), n, o, plain);
        let next = actor_p.sample(next_obs_p.clone(), normal_tensor(rng, n, a, plain));
        let (tq1, tq2) = self.target.forward(next_obs_p, next.action);
        let y = td_target(batch, tq1.min_pair(tq2), self.config.gamma, plain);

        // Proposals for the penalty, rows grouped per state: k uniform actions, k policy actions
        // at s, k policy actions at s' (all evaluated at s), each with its log density.
        let obs_k = repeat_rows(&batch.obs, o, k);
        let next_k = repeat_rows(&batch.next_obs, o, k);
        let cur = actor_p.sample(
            tensor2(obs_k.clone(), n * k, o, plain),
            normal_tensor(rng, n * k, a, plain),
        );
        let nxt = actor_p.sample(
            tensor2(next_k, n * k, o, plain),
            normal_tensor(rng, n * k, a, plain),
        );
        let cur_a: Vec<f32> = cur.action.into_data().iter::<f32>().collect();
        let cur_lp: Vec<f32> = cur.log_prob.into_data().iter::<f32>().collect();
        let nxt_a: Vec<f32> = nxt.action.into_data().iter::<f32>().collect();
        let nxt_lp: Vec<f32> = nxt.log_prob.into_data().iter::<f32>().collect();
        let uniform_lp = -(a as f32) * std::f32::consts::LN_2; // log density of U(-1, 1)^a
        let m = 3 * k;
        let mut p_obs = Vec::with_capacity(n * m * o);
        let mut p_act = Vec::with_capacity(n * m * a);
        let mut p_lp = Vec::with_capacity(n * m);
        for i in 0..n {
            let s = &batch.obs[i * o..(i + 1) * o];
            for _ in 0..m {
                p_obs.extend_from_slice(s);
            }
            for _ in 0..k * a {
                p_act.push(rng.random_range(-1.0f32..1.0));
            }
            p_lp.extend(std::iter::repeat_n(uniform_lp, k));
            p_act.extend_from_slice(&cur_a[i * k * a..(i + 1) * k * a]);
            p_lp.extend_from_slice(&cur_lp[i * k..(i + 1) * k]);
            p_act.extend_from_slice(&nxt_a[i * k * a..(i + 1) * k * a]);
            p_lp.extend_from_slice(&nxt_lp[i * k..(i + 1) * k]);
        }
        let (oq1, oq2) = self.critic.forward(
            tensor2(p_obs, n * m, o, &self.device),
            tensor2(p_act, n * m, a, &self.device),
        );
        let log_density = tensor2(p_lp, n, m, &self.device);
        let q_ood1 = oq1.reshape([n, m]) - log_density.clone();
        let q_ood2 = oq2.reshape([n, m]) - log_density;

        // Critic: TD loss plus the weighted penalty.
        let act = tensor2(batch.act.clone(), n, a, &self.device);
        let (q1, q2) = self.critic.forward(obs, act);
        let q_data = scalar(q1.clone().inner().mean());
        let td = (q1.clone() - y.clone()).square().mean() + (q2.clone() - y).square().mean();
        let t = self.config.temperature;
        let pen = conservative_penalty(q_ood1, q1, t) + conservative_penalty(q_ood2, q2, t);
        let td_v = scalar(td.clone().inner());
        let pen_v = scalar(pen.clone().inner());
        let critic_loss = td + pen.mul_scalar(self.config.cql_alpha);
        let critic_loss_v = scalar(critic_loss.clone().inner());
        let lr = self.config.critic_lr;
        self.critic = adam_step(&mut self.critic_opt, lr, &self.critic, critic_loss);

        self.finish_update(self.config.tau);
        CqlMetrics {
            td_loss: td_v,
            cql_penalty: pen_v / 2.0,
            critic_loss: critic_loss_v,
            actor_loss: actor_loss_v,
            alpha: self.alpha(),
            entropy: -mean_log_pi,
            q_data,
        }
    }
}
