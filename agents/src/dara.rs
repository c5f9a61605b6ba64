//! DARA (Liu et al. 2022), offline dynamics-aware reward augmentation: two domain classifiers,
//! `q_sas(target | s, a, s')` and `q_sa(target | s, a)` (labels source 0, target 1), give the
//! log-ratio of target to source dynamics, and source rewards are corrected by it
//! (the DARA paper; `eta` 0.1 and the `delta_r` clip of 10 as in ODRL's re-implementation).
//!
//! The classifiers mirror the method's dynamics classifier (`offdyn-models` `context`, Eq. 6):
//! a single logit trained with binary cross-entropy on balanced batches, half source and half
//! target. They are separate MLPs here (ReLU, this crate's [`Mlp`]) because this crate does
//! not depend on `offdyn-models`; inputs are standardized with statistics of source ∪ target,
//! and Gaussian noise (std 1.0 by default) is added to the standardized inputs while training,
//! none when scoring.

use std::path::Path;

use burn::prelude::*;
use burn::tensor::activation::softplus;
use offdyn_data::{Dataset, Normalizer};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use offdyn_planner::policy::PolicyError;

use crate::error::{AgentError, Result};
use crate::io::{read_json, write_json};
use crate::learner::{adam, adam_step, load_module, save_module, scalar};
use crate::nets::{Mlp, layer_sizes, tensor2};

/// DARA settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DaraConfig {
    /// Hidden widths of both classifiers.
    pub hidden: Vec<usize>,
    /// Adam learning rate of the classifiers.
    pub lr: f64,
    /// Classifier minibatch (half source, half target).
    pub batch_size: usize,
    /// Classifier gradient steps.
    pub steps: u64,
    /// Std of the Gaussian noise added to the standardized inputs while training.
    pub noise_std: f64,
    /// Reward correction scale `eta` (DARA offline: 0.1).
    pub eta: f64,
    /// `delta_r` is clipped to `[-clip, clip]`.
    pub clip: f64,
}

impl Default for DaraConfig {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256],
            lr: 3e-4,
            batch_size: 256,
            steps: 10_000,
            noise_std: 1.0,
            eta: 0.1,
            clip: 10.0,
        }
    }
}

impl DaraConfig {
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
            return bad(
                "dara.hidden",
                format!("{:?}", self.hidden),
                "non-empty, all > 0",
            );
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return bad("dara.lr", self.lr.to_string(), "positive and finite");
        }
        if self.batch_size < 2 {
            return bad("dara.batch_size", self.batch_size.to_string(), "at least 2");
        }
        if !(self.noise_std >= 0.0 && self.noise_std.is_finite()) {
            return bad(
                "dara.noise_std",
                self.noise_std.to_string(),
                "non-negative and finite",
            );
        }
        if !(self.eta >= 0.0 && self.eta.is_finite()) {
            return bad("dara.eta", self.eta.to_string(), "non-negative and finite");
        }
        if !(self.clip > 0.0 && self.clip.is_finite()) {
            return bad("dara.clip", self.clip.to_string(), "positive and finite");
        }
        Ok(())
    }
}

// DARA: reward correction delta_r
/// `delta_r = log q_sas(tgt) - log q_sas(src) - log q_sa(tgt) + log q_sa(src)` from the two
/// classifiers' target probabilities (`q(src) = 1 - q(tgt)`).
pub fn delta_r(p_sas_target: f64, p_sa_target: f64) -> f64 {
    p_sas_target.ln() - (1.0 - p_sas_target).ln() - p_sa_target.ln() + (1.0 - p_sa_target).ln()
}

/// [`delta_r`] from the classifiers' logits: for a sigmoid classifier
/// `log q(tgt) - log q(src) = logit`, so `delta_r = logit_sas - logit_sa` (exact and stable).
pub fn delta_r_from_logits(logit_sas: f32, logit_sa: f32) -> f32 {
    logit_sas - logit_sa
}

/// DARA's corrected source reward `r' = r + eta * clip(delta_r, -clip, clip)`.
pub fn corrected_reward(reward: f32, delta: f32, eta: f64, clip: f64) -> f32 {
    let c = clip as f32;
    reward + eta as f32 * delta.clamp(-c, c)
}

/// The two trained domain classifiers with their input standardization.
#[derive(Debug)]
pub struct DomainClassifiers {
    /// `q_sas`: logit of "target" from `[s | a | s']`.
    pub sas: Mlp,
    /// `q_sa`: logit of "target" from `[s | a]`.
    pub sa: Mlp,
    /// Standardization of `s` and `s'`.
    pub obs_norm: Normalizer,
    /// Standardization of `a`.
    pub act_norm: Normalizer,
    device: Device,
}

/// What `dara.json` holds next to the classifier weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DaraState {
    /// The config the classifiers were trained with.
    pub config: DaraConfig,
    /// Observation dimension.
    pub obs_dim: usize,
    /// Action dimension.
    pub act_dim: usize,
    /// Standardization of `s` and `s'`.
    pub obs_norm: Normalizer,
    /// Standardization of `a`.
    pub act_norm: Normalizer,
    /// Last training losses `(sas, sa)`.
    pub final_loss: (f64, f64),
}

/// Summary of a correction applied to a source dataset.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CorrectionStats {
    /// Mean `delta_r` (before clipping) over the source transitions.
    pub delta_mean: f64,
    /// Its standard deviation.
    pub delta_std: f64,
    /// Fraction of transitions whose `delta_r` was clipped.
    pub clipped_fraction: f64,
    /// Mean `P(target)` of `q_sas` on the source transitions.
    pub p_sas_source: f64,
    /// Mean `P(target)` of `q_sas` on the target transitions.
    pub p_sas_target: f64,
}

fn gather(data: &[f32], dim: usize, idx: &[usize], out: &mut Vec<f32>) {
    for &i in idx {
        out.extend_from_slice(&data[i * dim..(i + 1) * dim]);
    }
}

/// `mean(softplus(l) - y l)`: binary cross-entropy with logits.
fn bce_with_logits(logits: Tensor<2>, labels: Tensor<2>) -> Tensor<1> {
    (softplus(logits.clone(), 1.0) - logits * labels).mean()
}

impl DomainClassifiers {
    /// Classifiers with the given layer widths and standardization (fresh weights from `seed`).
    pub fn new(
        obs_dim: usize,
        act_dim: usize,
        hidden: &[usize],
        obs_norm: Normalizer,
        act_norm: Normalizer,
        seed: u64,
        device: &Device,
    ) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mk = |input: usize, rng: &mut ChaCha8Rng| {
            Mlp::new(&layer_sizes(input, hidden, 1), rng, device)
        };
        let sas = mk(2 * obs_dim + act_dim, &mut rng);
        let sa = mk(obs_dim + act_dim, &mut rng);
        Self {
            sas,
            sa,
            obs_norm,
            act_norm,
            device: device.clone(),
        }
    }

    fn dims(&self) -> (usize, usize) {
        (self.obs_norm.dim, self.act_norm.dim)
    }

    /// Standardized `[s | a | s']` and `[s | a]` rows for `n` transitions.
    fn inputs(&self, s: &[f32], a: &[f32], s2: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let (o, ad) = self.dims();
        let (mut s, mut a, mut s2) = (s.to_vec(), a.to_vec(), s2.to_vec());
        self.obs_norm.normalize(&mut s);
        self.obs_norm.normalize(&mut s2);
        self.act_norm.normalize(&mut a);
        let n = s.len() / o;
        let mut sas = Vec::with_capacity(n * (2 * o + ad));
        let mut sa = Vec::with_capacity(n * (o + ad));
        for i in 0..n {
            sas.extend_from_slice(&s[i * o..(i + 1) * o]);
            sas.extend_from_slice(&a[i * ad..(i + 1) * ad]);
            sas.extend_from_slice(&s2[i * o..(i + 1) * o]);
            sa.extend_from_slice(&s[i * o..(i + 1) * o]);
            sa.extend_from_slice(&a[i * ad..(i + 1) * ad]);
        }
        (sas, sa)
    }

    /// Logits `(sas, sa)` of `n` transitions (row-major slices), scored without noise.
    pub fn logits(&self, s: &[f32], a: &[f32], s2: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let (o, ad) = self.dims();
        let n = s.len() / o;
        if n == 0 {
            return (Vec::new(), Vec::new());
        }
        let (x_sas, x_sa) = self.inputs(s, a, s2);
        let sas = self
            .sas
            .forward(tensor2(x_sas, n, 2 * o + ad, &self.device));
        let sa = self.sa.forward(tensor2(x_sa, n, o + ad, &self.device));
        (
            sas.into_data().iter::<f32>().collect(),
            sa.into_data().iter::<f32>().collect(),
        )
    }

    /// Unclipped `delta_r` of `n` transitions.
    pub fn delta_r(&self, s: &[f32], a: &[f32], s2: &[f32]) -> Vec<f32> {
        let (l_sas, l_sa) = self.logits(s, a, s2);
        l_sas
            .iter()
            .zip(&l_sa)
            .map(|(&x, &y)| delta_r_from_logits(x, y))
            .collect()
    }

    /// DARA-corrected rewards of every transition of `source`, in order, and statistics of the
    /// correction (`target` only feeds the statistics).
    pub fn correct_rewards(
        &self,
        source: &Dataset,
        target: &Dataset,
        config: &DaraConfig,
    ) -> Result<(Vec<f32>, CorrectionStats)> {
        let (o, a) = self.dims();
        for (name, d) in [("source", source), ("target", target)] {
            if (d.obs_dim, d.act_dim) != (o, a) {
                return Err(AgentError::Data(format!(
                    "{name} dataset dims ({}, {}) differ from the classifiers' ({o}, {a})",
                    d.obs_dim, d.act_dim
                )));
            }
        }
        let chunk = 4096;
        let mut rewards = Vec::with_capacity(source.len());
        let (mut sum, mut sq, mut clipped, mut p_src) = (0.0f64, 0.0f64, 0usize, 0.0f64);
        for start in (0..source.len()).step_by(chunk) {
            let end = (start + chunk).min(source.len());
            let (l_sas, l_sa) = self.logits(
                &source.observations[start * o..end * o],
                &source.actions[start * a..end * a],
                &source.next_observations[start * o..end * o],
            );
            for (i, (&x, &y)) in l_sas.iter().zip(&l_sa).enumerate() {
                let d = delta_r_from_logits(x, y);
                sum += f64::from(d);
                sq += f64::from(d) * f64::from(d);
                if f64::from(d.abs()) > config.clip {
                    clipped += 1;
                }
                p_src += 1.0 / (1.0 + (-f64::from(x)).exp());
                rewards.push(corrected_reward(
                    source.rewards[start + i],
                    d,
                    config.eta,
                    config.clip,
                ));
            }
        }
        let mut p_tgt = 0.0f64;
        for start in (0..target.len()).step_by(chunk) {
            let end = (start + chunk).min(target.len());
            let (l_sas, _) = self.logits(
                &target.observations[start * o..end * o],
                &target.actions[start * a..end * a],
                &target.next_observations[start * o..end * o],
            );
            p_tgt += l_sas
                .iter()
                .map(|&x| 1.0 / (1.0 + (-f64::from(x)).exp()))
                .sum::<f64>();
        }
        let n = source.len().max(1) as f64;
        let mean = sum / n;
        Ok((
            rewards,
            CorrectionStats {
                delta_mean: mean,
                delta_std: (sq / n - mean * mean).max(0.0).sqrt(),
                clipped_fraction: clipped as f64 / n,
                p_sas_source: p_src / n,
                p_sas_target: p_tgt / target.len().max(1) as f64,
            },
        ))
    }

    /// Writes `sas.bpk`, `sa.bpk` and `dara.json` into `dir`. Atomicity is the caller's.
    pub fn save(&self, dir: &Path, config: &DaraConfig, final_loss: (f64, f64)) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| AgentError::io(dir, e))?;
        save_module(&self.sas, &dir.join("sas.bpk"))?;
        save_module(&self.sa, &dir.join("sa.bpk"))?;
        let (obs_dim, act_dim) = self.dims();
        write_json(
            &dir.join("dara.json"),
            &DaraState {
                config: config.clone(),
                obs_dim,
                act_dim,
                obs_norm: self.obs_norm.clone(),
                act_norm: self.act_norm.clone(),
                final_loss,
            },
        )
    }

    /// Reads classifiers written by [`DomainClassifiers::save`] onto the plain device.
    pub fn load(dir: &Path) -> Result<(Self, DaraState)> {
        let p = dir.join("dara.json");
        let state: DaraState = read_json(&p)?;
        for n in [&state.obs_norm, &state.act_norm] {
            n.validate()
                .map_err(|e| AgentError::checkpoint(&p, e.to_string()))?;
        }
        let device = Device::flex();
        let mut c = Self::new(
            state.obs_dim,
            state.act_dim,
            &state.config.hidden,
            state.obs_norm.clone(),
            state.act_norm.clone(),
            0,
            &device,
        );
        c.sas = load_module(c.sas, &dir.join("sas.bpk"))?;
        c.sa = load_module(c.sa, &dir.join("sa.bpk"))?;
        Ok((c, state))
    }
}

/// Trains both domain classifiers on `source` (label 0) and `target` (label 1) with balanced
/// batches and input noise; returns them on the plain device with their last losses
/// `(sas, sa)`.
pub fn train_classifiers(
    source: &Dataset,
    target: &Dataset,
    config: &DaraConfig,
    seed: u64,
) -> Result<(DomainClassifiers, (f64, f64))> {
    config.validate()?;
    let (o, a) = (source.obs_dim, source.act_dim);
    if (target.obs_dim, target.act_dim) != (o, a) {
        return Err(AgentError::Data(format!(
            "target dims ({}, {}) differ from source dims ({o}, {a})",
            target.obs_dim, target.act_dim
        )));
    }
    if source.is_empty() || target.is_empty() {
        return Err(AgentError::Data(
            "DARA needs non-empty source and target datasets".into(),
        ));
    }
    let data_err = |e: offdyn_data::NormalizerError| AgentError::Data(e.to_string());
    let mut all_obs = source.observations.clone();
    all_obs.extend_from_slice(&target.observations);
    all_obs.extend_from_slice(&source.next_observations);
    all_obs.extend_from_slice(&target.next_observations);
    let mut all_act = source.actions.clone();
    all_act.extend_from_slice(&target.actions);
    let obs_norm = Normalizer::fit(&all_obs, o).map_err(data_err)?;
    let act_norm = Normalizer::fit(&all_act, a).map_err(data_err)?;

    let plain = Device::flex();
    let device = plain.clone().autodiff();
    let mut c = DomainClassifiers::new(o, a, &config.hidden, obs_norm, act_norm, seed, &device);
    let (mut opt_sas, mut opt_sa) = (adam(), adam());
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xDA7A_DA7A);
    let noise = Normal::new(0.0f32, config.noise_std as f32).map_err(|e| {
        AgentError::Policy(PolicyError::Config {
            field: "dara.noise_std",
            value: e.to_string(),
            why: "a valid std",
        })
    })?;
    let b = config.batch_size;
    let half = b / 2;
    let labels: Vec<f32> = (0..b).map(|i| if i < half { 0.0 } else { 1.0 }).collect();
    let mut last = (f64::NAN, f64::NAN);
    for _ in 0..config.steps {
        let si: Vec<usize> = (0..half)
            .map(|_| rng.random_range(0..source.len()))
            .collect();
        let ti: Vec<usize> = (0..b - half)
            .map(|_| rng.random_range(0..target.len()))
            .collect();
        let (mut s, mut ac, mut s2) = (Vec::new(), Vec::new(), Vec::new());
        for (d, idx) in [(source, &si), (target, &ti)] {
            gather(&d.observations, o, idx, &mut s);
            gather(&d.actions, a, idx, &mut ac);
            gather(&d.next_observations, o, idx, &mut s2);
        }
        let (mut x_sas, mut x_sa) = c.inputs(&s, &ac, &s2);
        if config.noise_std > 0.0 {
            for v in x_sas.iter_mut().chain(x_sa.iter_mut()) {
                *v += noise.sample(&mut rng);
            }
        }
        let y = tensor2(labels.clone(), b, 1, &device);
        let loss_sas = bce_with_logits(
            c.sas.forward(tensor2(x_sas, b, 2 * o + a, &device)),
            y.clone(),
        );
        let loss_sa = bce_with_logits(c.sa.forward(tensor2(x_sa, b, o + a, &device)), y);
        last = (
            scalar(loss_sas.clone().inner()),
            scalar(loss_sa.clone().inner()),
        );
        c.sas = adam_step(&mut opt_sas, config.lr, &c.sas, loss_sas);
        c.sa = adam_step(&mut opt_sa, config.lr, &c.sa, loss_sa);
    }
    Ok((
        DomainClassifiers {
            sas: c.sas.plain_copy(),
            sa: c.sa.plain_copy(),
            obs_norm: c.obs_norm,
            act_norm: c.act_norm,
            device: plain,
        },
        last,
    ))
}
