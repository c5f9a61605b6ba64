//! Offline datasets in the D4RL HDF5 layout: reading, writing, episodes, horizon windows and
//! normalizers.
#![deny(missing_docs)]

/// A dataset of transitions in D4RL's flat layout. Arrays are row-major:
/// `observations[i * obs_dim .. (i + 1) * obs_dim]` is the observation of transition `i`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Dataset {
    /// Observation dimension.
    pub obs_dim: usize,
    /// Action dimension.
    pub act_dim: usize,
    /// `len * obs_dim` observations.
    pub observations: Vec<f32>,
    /// `len * act_dim` actions.
    pub actions: Vec<f32>,
    /// `len` rewards.
    pub rewards: Vec<f32>,
    /// `len * obs_dim` next observations.
    pub next_observations: Vec<f32>,
    /// `len` termination flags (true end of an episode: unhealthy).
    pub terminals: Vec<bool>,
    /// `len` time-limit flags (episode cut, not terminated).
    pub timeouts: Vec<bool>,
    /// Free-form metadata (env, variant parameters, policy, seed, revision, return stats).
    pub metadata: serde_json::Value,
}

impl Dataset {
    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }
    /// Whether the dataset holds no transitions.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }
    /// Observation of transition `i`.
    pub fn obs(&self, i: usize) -> &[f32] {
        &self.observations[i * self.obs_dim..(i + 1) * self.obs_dim]
    }
    /// Action of transition `i`.
    pub fn action(&self, i: usize) -> &[f32] {
        &self.actions[i * self.act_dim..(i + 1) * self.act_dim]
    }
    /// Next observation of transition `i`.
    pub fn next_obs(&self, i: usize) -> &[f32] {
        &self.next_observations[i * self.obs_dim..(i + 1) * self.obs_dim]
    }
}
