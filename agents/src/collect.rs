//! Offline dataset collection with frozen behaviour policies, the way D4RL built its files:
//! deterministic (mean-action) rollouts, several episodes stepped together, transitions in
//! episode order.
//!
//! - Source, medium-expert: medium-policy rollouts followed by expert-policy rollouts in the
//!   source dynamics (half the transitions each, as D4RL's medium-expert).
//! - Target: 10,000 transitions of the source-trained expert in a shifted variant.
//!
//! Determinism: episode `i` of segment `k` starts from the reset seed
//! [`episode_seed`]`(seed + k, i)`, episodes are handed out to `n_envs` lockstep slots in index
//! order and concatenated in index order, so the same seed and `n_envs` give the same
//! transitions (and, through the data crate's deterministic writer, the same bytes).

use std::sync::Arc;

use offdyn_data::Dataset;
use offdyn_envs::{EnvModel, Variant, VecEnv, normalized_score};
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::policy::Policy;
use crate::train::episode_seed;

/// Transitions of the paper's target datasets.
pub const TARGET_TRANSITIONS: usize = 10_000;

/// How to collect one dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CollectConfig {
    /// Base seed.
    pub seed: u64,
    /// Episodes stepped together.
    pub n_envs: usize,
    /// Threads stepping them.
    pub threads: usize,
    /// `git rev-parse HEAD`, recorded in the metadata.
    pub revision: String,
}

/// Statistics of one policy's part of a dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegmentStats {
    /// Policy name.
    pub policy: String,
    /// Transitions contributed.
    pub transitions: usize,
    /// Episodes contributed (the last one may be cut by the size limit).
    pub episodes: usize,
    /// Episodes that ended by termination or the time limit (not cut by the size).
    pub complete_episodes: usize,
    /// Mean return of the complete episodes.
    pub return_mean: f64,
    /// Standard deviation of the complete episodes' returns.
    pub return_std: f64,
    /// D4RL-normalized score of `return_mean`.
    pub normalized_score: f64,
}

/// One recorded episode.
#[derive(Debug, Default)]
struct EpisodeBuf {
    obs: Vec<f32>,
    act: Vec<f32>,
    rew: Vec<f32>,
    next_obs: Vec<f32>,
    terminal: bool,
    ret: f64,
}

impl EpisodeBuf {
    fn len(&self) -> usize {
        self.rew.len()
    }
}

/// Rolls out `policy` deterministically in `model` until `n` transitions of complete-prefix
/// episodes exist; returns the episodes (in index order) covering at least `n` transitions.
fn rollout(
    policy: &Policy,
    model: &Arc<EnvModel>,
    n: usize,
    seed: u64,
    cfg: &CollectConfig,
) -> Result<Vec<EpisodeBuf>> {
    let slots = cfg.n_envs.max(1);
    let env_err = |e: offdyn_envs::EnvError| AgentError::Env(e.to_string());
    let mut venv = VecEnv::new(Arc::clone(model), slots, cfg.threads.max(1));
    let mut next_episode = 0u64;
    let mut slot_episode = vec![0u64; slots];
    let mut slot_buf: Vec<EpisodeBuf> = (0..slots).map(|_| EpisodeBuf::default()).collect();
    let mut obs = Vec::with_capacity(slots);
    for (j, env) in venv.envs_mut().iter_mut().enumerate() {
        slot_episode[j] = next_episode;
        obs.push(env.reset(episode_seed(seed, next_episode)));
        next_episode += 1;
    }
    let mut done: std::collections::BTreeMap<u64, EpisodeBuf> = Default::default();
    let mut prefix: Vec<EpisodeBuf> = Vec::new();
    let mut prefix_len = 0usize;
    while prefix_len < n {
        let actions = policy.act(&obs);
        let steps = venv.step(&actions).map_err(env_err)?;
        for (j, s) in steps.into_iter().enumerate() {
            let b = &mut slot_buf[j];
            b.obs.extend(obs[j].iter().map(|&x| x as f32));
            b.act.extend(actions[j].iter().map(|&x| x as f32));
            b.rew.push(s.reward as f32);
            b.next_obs.extend(s.obs.iter().map(|&x| x as f32));
            b.ret += s.reward;
            if s.terminated || s.truncated {
                b.terminal = s.terminated;
                let finished = std::mem::take(b);
                done.insert(slot_episode[j], finished);
                slot_episode[j] = next_episode;
                obs[j] = venv.envs_mut()[j].reset(episode_seed(seed, next_episode));
                next_episode += 1;
            } else {
                obs[j] = s.obs;
            }
        }
        // Move finished episodes that extend the complete prefix.
        while let Some(ep) = done.remove(&(prefix.len() as u64)) {
            prefix_len += ep.len();
            prefix.push(ep);
        }
    }
    Ok(prefix)
}

fn mean_std(xs: &[f64]) -> (f64, f64) {
    if xs.is_empty() {
        return (0.0, 0.0);
    }
    let n = xs.len() as f64;
    let m = xs.iter().sum::<f64>() / n;
    let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
    (m, v.sqrt())
}

/// Collects a dataset in `variant` from consecutive segments, each `(policy, transitions)`.
/// Terminals mark MuJoCo terminations, timeouts the 1000-step limit and the cut at the end of
/// a segment. The metadata holds the env, variant edits, seed, revision, n_envs, every
/// segment's policy provenance and statistics, and `kind` as given.
pub fn collect(
    variant: &Variant,
    segments: &[(&Policy, usize)],
    kind: &str,
    cfg: &CollectConfig,
) -> Result<(Dataset, Vec<SegmentStats>)> {
    let model = Arc::new(EnvModel::new(variant).map_err(|e| AgentError::Env(e.to_string()))?);
    let (o, a) = (variant.kind.obs_dim(), variant.kind.act_dim());
    let mut ds = Dataset {
        obs_dim: o,
        act_dim: a,
        ..Dataset::default()
    };
    let mut stats = Vec::new();
    for (k, (policy, n)) in segments.iter().enumerate() {
        if policy.provenance.obs_dim != o || policy.provenance.act_dim != a {
            return Err(AgentError::Data(format!(
                "policy {} acts in {}x{} spaces, variant {} is {o}x{a}",
                policy.provenance.name,
                policy.provenance.obs_dim,
                policy.provenance.act_dim,
                variant.name
            )));
        }
        let episodes = rollout(policy, &model, *n, cfg.seed.wrapping_add(k as u64), cfg)?;
        let mut left = *n;
        let mut complete = Vec::new();
        let mut count = 0;
        for ep in &episodes {
            if left == 0 {
                break;
            }
            let take = ep.len().min(left);
            count += 1;
            ds.observations.extend_from_slice(&ep.obs[..take * o]);
            ds.actions.extend_from_slice(&ep.act[..take * a]);
            ds.rewards.extend_from_slice(&ep.rew[..take]);
            ds.next_observations
                .extend_from_slice(&ep.next_obs[..take * o]);
            for t in 0..take {
                let last = t + 1 == ep.len();
                ds.terminals.push(last && ep.terminal);
                // The time limit, or the segment's size cut.
                ds.timeouts
                    .push((last && !ep.terminal) || (t + 1 == take && take < ep.len()));
            }
            if take == ep.len() {
                complete.push(ep.ret);
            }
            left -= take;
        }
        let (m, s) = mean_std(&complete);
        stats.push(SegmentStats {
            policy: policy.provenance.name.clone(),
            transitions: *n,
            episodes: count,
            complete_episodes: complete.len(),
            return_mean: m,
            return_std: s,
            normalized_score: normalized_score(variant.kind, m),
        });
    }
    let returns = ds.episode_returns();
    let (m, s) = mean_std(&returns);
    ds.metadata = serde_json::json!({
        "format": "offdyn-dataset-v1",
        "kind": kind,
        "env": variant.kind.name(),
        "variant": variant,
        "seed": cfg.seed,
        "n_envs": cfg.n_envs,
        "revision": cfg.revision,
        "transitions": ds.len(),
        "episodes": returns.len(),
        "return_mean": m,
        "return_std": s,
        "normalized_score": normalized_score(variant.kind, m),
        "segments": stats,
        "policies": segments.iter().map(|(p, _)| &p.provenance).collect::<Vec<_>>(),
        "created_by": "offdyn collect",
    });
    Ok((ds, stats))
}
