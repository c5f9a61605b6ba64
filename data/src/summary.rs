//! Per-dataset statistics for the dataset table.

use serde::Serialize;

use crate::dataset::Dataset;

/// The episode time limit of the locomotion tasks (Gymnasium v4 Hopper, Walker2d,
/// HalfCheetah): an episode that ends on a timeout flag after this many steps is complete.
pub const TIME_LIMIT: usize = 1000;

/// Size and return statistics of one dataset. Returns are undiscounted episode returns; the
/// trailing unfinished run, if any, counts as an episode (as in [`Dataset::episodes`]) in
/// `episodes` and `return_*`. The `complete_*` fields count only complete episodes (ended by
/// a terminal, or by a timeout at [`TIME_LIMIT`] steps), which measure the behaviour policy:
/// a run cut off by the dataset's size reads low.
/// Normalized (D4RL) scores need the environment's reference returns and are computed by the
/// caller from these raw numbers.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DatasetSummary {
    /// Number of transitions.
    pub transitions: usize,
    /// Number of episodes.
    pub episodes: usize,
    /// Transitions flagged `terminals`.
    pub terminals: usize,
    /// Transitions flagged `timeouts`.
    pub timeouts: usize,
    /// Observation dimension.
    pub obs_dim: usize,
    /// Action dimension.
    pub act_dim: usize,
    /// Mean episode length (0 for an empty dataset).
    pub mean_episode_len: f64,
    /// Mean episode return (0 for an empty dataset).
    pub return_mean: f64,
    /// Population standard deviation of episode returns.
    pub return_std: f64,
    /// Smallest episode return.
    pub return_min: f64,
    /// Largest episode return.
    pub return_max: f64,
    /// Number of complete episodes.
    pub complete_episodes: usize,
    /// Mean return of the complete episodes (0 when there are none).
    pub complete_return_mean: f64,
    /// Population standard deviation of the complete episodes' returns.
    pub complete_return_std: f64,
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (0.0, 0.0);
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|r| (r - mean) * (r - mean)).sum::<f64>() / n;
    (mean, var.sqrt())
}

/// Returns of the complete episodes of `ds` (ended by a terminal, or by a timeout after
/// [`TIME_LIMIT`] steps), in order.
pub fn complete_episode_returns(ds: &Dataset) -> Vec<f64> {
    ds.episodes()
        .iter()
        .filter(|e| {
            let last = e.end() - 1;
            ds.terminals[last] || (ds.timeouts[last] && e.len == TIME_LIMIT)
        })
        .map(|e| ds.episode_return(e))
        .collect()
}

/// Computes the [`DatasetSummary`] of `ds`.
pub fn summary(ds: &Dataset) -> DatasetSummary {
    let returns = ds.episode_returns();
    let n = returns.len();
    let (mean, std) = mean_std(&returns);
    let (min, max) = if n == 0 {
        (0.0, 0.0)
    } else {
        (
            returns.iter().copied().fold(f64::INFINITY, f64::min),
            returns.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        )
    };
    let complete = complete_episode_returns(ds);
    let (cmean, cstd) = mean_std(&complete);
    DatasetSummary {
        transitions: ds.len(),
        episodes: n,
        terminals: ds.terminals.iter().filter(|&&t| t).count(),
        timeouts: ds.timeouts.iter().filter(|&&t| t).count(),
        obs_dim: ds.obs_dim,
        act_dim: ds.act_dim,
        mean_episode_len: if n == 0 {
            0.0
        } else {
            ds.len() as f64 / n as f64
        },
        return_mean: mean,
        return_std: std,
        return_min: min,
        return_max: max,
        complete_episodes: complete.len(),
        complete_return_mean: cmean,
        complete_return_std: cstd,
    }
}
