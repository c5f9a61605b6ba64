//! Policy evaluation: deterministic (mean-action) episodes in a variant, stepped together.

use std::sync::Arc;

use burn::prelude::*;
use offdyn_envs::{EnvKind, EnvModel, VecEnv, normalized_score};
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::nets::{Actor, tensor2};

/// Return statistics of a set of evaluation episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalStats {
    /// Number of episodes.
    pub episodes: usize,
    /// Mean undiscounted return.
    pub return_mean: f64,
    /// Population standard deviation of the return.
    pub return_std: f64,
    /// D4RL-normalized score of `return_mean` for the base env.
    pub normalized_mean: f64,
    /// Mean episode length.
    pub length_mean: f64,
    /// Every episode's return, in seed order.
    pub returns: Vec<f64>,
}

impl EvalStats {
    /// Statistics of `returns` and `lengths` in env `kind`.
    pub fn from_returns(kind: EnvKind, returns: Vec<f64>, lengths: &[usize]) -> Self {
        let n = returns.len().max(1) as f64;
        let mean = returns.iter().sum::<f64>() / n;
        let var = returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n;
        Self {
            episodes: returns.len(),
            return_mean: mean,
            return_std: var.sqrt(),
            normalized_mean: normalized_score(kind, mean),
            length_mean: lengths.iter().sum::<usize>() as f64 / n,
            returns,
        }
    }
}

/// Deterministic actions `tanh(mean(s))` for a batch of `f64` observations, by one batched
/// forward pass of a plain-device actor.
pub fn act_batch(actor: &Actor, obs: &[Vec<f64>], device: &Device) -> Vec<Vec<f64>> {
    let n = obs.len();
    if n == 0 {
        return Vec::new();
    }
    let o = obs[0].len();
    let flat: Vec<f32> = obs.iter().flatten().map(|&x| x as f32).collect();
    let out = actor.deterministic(tensor2(flat, n, o, device)).into_data();
    let v: Vec<f64> = out.iter::<f32>().map(f64::from).collect();
    let a = v.len() / n;
    v.chunks(a).map(<[f64]>::to_vec).collect()
}

/// Runs one deterministic episode per seed in `model`'s dynamics (all episodes stepped
/// together on `threads` threads) and returns their statistics.
pub fn evaluate(
    actor: &Actor,
    model: &Arc<EnvModel>,
    seeds: &[u64],
    threads: usize,
) -> Result<EvalStats> {
    let device = Device::flex();
    let kind = model.kind();
    let n = seeds.len();
    let mut venv = VecEnv::new(Arc::clone(model), n, threads);
    let mut obs = venv
        .reset(seeds)
        .map_err(|e| AgentError::Env(e.to_string()))?;
    let mut returns = vec![0.0; n];
    let mut lengths = vec![0usize; n];
    let mut alive = vec![true; n];
    while alive.iter().any(|&a| a) {
        let actions = act_batch(actor, &obs, &device);
        // Finished envs are reset and stepped along (lockstep keeps the batch simple); their
        // results are ignored.
        let steps = venv
            .step(&actions)
            .map_err(|e| AgentError::Env(e.to_string()))?;
        for (i, s) in steps.into_iter().enumerate() {
            if alive[i] {
                returns[i] += s.reward;
                lengths[i] += 1;
                if s.terminated || s.truncated {
                    alive[i] = false;
                }
            }
            obs[i] = if alive[i] {
                s.obs
            } else {
                venv.envs_mut()[i].reset(seeds[i])
            };
        }
    }
    Ok(EvalStats::from_returns(kind, returns, &lengths))
}
