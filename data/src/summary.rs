//! Per-dataset statistics for the dataset table.

use serde::Serialize;

use crate::dataset::Dataset;

/// Size and return statistics of one dataset. Returns are undiscounted episode returns; the
/// trailing unfinished run, if any, counts as an episode (as in [`Dataset::episodes`]).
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
}

/// Computes the [`DatasetSummary`] of `ds`.
pub fn summary(ds: &Dataset) -> DatasetSummary {
    let returns = ds.episode_returns();
    let n = returns.len();
    let (mean, std, min, max) = if n == 0 {
        (0.0, 0.0, 0.0, 0.0)
    } else {
        let mean = returns.iter().sum::<f64>() / n as f64;
        let var = returns.iter().map(|r| (r - mean) * (r - mean)).sum::<f64>() / n as f64;
        let min = returns.iter().copied().fold(f64::INFINITY, f64::min);
        let max = returns.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        (mean, var.sqrt(), min, max)
    };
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
    }
}
