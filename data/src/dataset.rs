//! The in-memory dataset (D4RL's flat layout) and its episode segmentation.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{DataError, Result};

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

/// One episode: the transitions `start..start + len` of a [`Dataset`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Episode {
    /// Index of the episode's first transition.
    pub start: usize,
    /// Number of transitions (at least 1).
    pub len: usize,
}

impl Episode {
    /// One past the index of the episode's last transition.
    pub fn end(&self) -> usize {
        self.start + self.len
    }
}

/// The path used in errors about a dataset that lives only in memory.
pub(crate) const MEMORY: &str = "<memory>";

impl Dataset {
    /// An empty dataset with the given dimensions and `{}` metadata.
    pub fn new(obs_dim: usize, act_dim: usize) -> Self {
        Self {
            obs_dim,
            act_dim,
            metadata: serde_json::Value::Object(Default::default()),
            ..Self::default()
        }
    }

    /// Appends one transition (for collectors). Errors if a slice has the wrong length.
    pub fn push(
        &mut self,
        obs: &[f32],
        action: &[f32],
        reward: f32,
        next_obs: &[f32],
        terminal: bool,
        timeout: bool,
    ) -> Result<()> {
        for (what, got, want) in [
            ("observation", obs.len(), self.obs_dim),
            ("action", action.len(), self.act_dim),
            ("next observation", next_obs.len(), self.obs_dim),
        ] {
            if got != want {
                return Err(DataError::Invalid(format!(
                    "pushed {what} has {got} values, dataset dimension is {want}"
                )));
            }
        }
        self.observations.extend_from_slice(obs);
        self.actions.extend_from_slice(action);
        self.rewards.push(reward);
        self.next_observations.extend_from_slice(next_obs);
        self.terminals.push(terminal);
        self.timeouts.push(timeout);
        Ok(())
    }

    /// Appends all transitions of `other` (e.g. expert data after medium data, as D4RL's
    /// medium-expert). Metadata of `self` is kept. Errors if the dimensions differ.
    pub fn append(&mut self, other: &Dataset) -> Result<()> {
        if (other.obs_dim, other.act_dim) != (self.obs_dim, self.act_dim) {
            return Err(DataError::Invalid(format!(
                "cannot append a dataset of dims ({}, {}) to one of dims ({}, {})",
                other.obs_dim, other.act_dim, self.obs_dim, self.act_dim
            )));
        }
        self.observations.extend_from_slice(&other.observations);
        self.actions.extend_from_slice(&other.actions);
        self.rewards.extend_from_slice(&other.rewards);
        self.next_observations
            .extend_from_slice(&other.next_observations);
        self.terminals.extend_from_slice(&other.terminals);
        self.timeouts.extend_from_slice(&other.timeouts);
        Ok(())
    }

    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }
    /// Whether the dataset holds no transitions.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }
    /// Number of transitions (same as [`Dataset::len`]; named for the dataset table).
    pub fn transition_count(&self) -> usize {
        self.len()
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
    /// Whether transition `i` ends an episode (`terminals[i] || timeouts[i]`).
    pub fn ends_episode(&self, i: usize) -> bool {
        self.terminals[i] || self.timeouts[i]
    }

    /// Splits the transitions into episodes. An episode ends at every transition with
    /// `terminals[i] || timeouts[i]` (inclusive); a trailing run that never ends is an episode
    /// too. Episodes are in order, non-empty, and tile `0..len()` exactly.
    ///
    /// Assumes [`Dataset::validate`] holds (flag vectors as long as `rewards`).
    pub fn episodes(&self) -> Vec<Episode> {
        let mut out = Vec::new();
        let mut start = 0;
        for i in 0..self.len() {
            if self.ends_episode(i) {
                out.push(Episode {
                    start,
                    len: i + 1 - start,
                });
                start = i + 1;
            }
        }
        if start < self.len() {
            out.push(Episode {
                start,
                len: self.len() - start,
            });
        }
        out
    }

    /// Undiscounted return (sum of rewards, accumulated in f64) of each episode of
    /// [`Dataset::episodes`], in order.
    pub fn episode_returns(&self) -> Vec<f64> {
        self.episodes()
            .iter()
            .map(|e| self.episode_return(e))
            .collect()
    }

    /// Undiscounted return (sum of rewards, accumulated in f64) of episode `e`.
    pub fn episode_return(&self, e: &Episode) -> f64 {
        self.rewards[e.start..e.end()]
            .iter()
            .map(|&r| f64::from(r))
            .sum()
    }

    /// SHA-256 (hex) of the dataset's content: the dimensions and the arrays as decoded (every
    /// float's little-endian bits, every flag as one byte), in a fixed order, without the
    /// metadata. Two files with equal transitions have equal content hashes whatever the HDF5
    /// library, the write options or the metadata (the collector's revision, for one), which
    /// change the file's bytes; one changed bit of one value changes it.
    pub fn content_sha256(&self) -> String {
        use sha2::{Digest, Sha256};
        let mut h = Sha256::new();
        h.update(b"offdyn-dataset-content-v1");
        for n in [self.obs_dim, self.act_dim, self.len()] {
            h.update((n as u64).to_le_bytes());
        }
        for (name, xs) in [
            ("observations", &self.observations),
            ("actions", &self.actions),
            ("rewards", &self.rewards),
            ("next_observations", &self.next_observations),
        ] {
            h.update(name.as_bytes());
            h.update((xs.len() as u64).to_le_bytes());
            for x in xs {
                h.update(x.to_bits().to_le_bytes());
            }
        }
        for (name, flags) in [("terminals", &self.terminals), ("timeouts", &self.timeouts)] {
            h.update(name.as_bytes());
            h.update((flags.len() as u64).to_le_bytes());
            h.update(flags.iter().map(|&f| f as u8).collect::<Vec<u8>>());
        }
        h.finalize().iter().map(|b| format!("{b:02x}")).collect()
    }

    /// Checks the invariants every other function relies on: positive dimensions, every array
    /// as long as `rewards` says, and every float finite. Errors name the field and, for a
    /// non-finite value, its row and column.
    pub fn validate(&self) -> Result<()> {
        self.validate_at(Path::new(MEMORY))
    }

    /// [`Dataset::validate`] with errors attributed to the file `path`.
    pub(crate) fn validate_at(&self, path: &Path) -> Result<()> {
        let n = self.len();
        let p = || path.to_path_buf();
        for (field, dim) in [("observations", self.obs_dim), ("actions", self.act_dim)] {
            if dim == 0 {
                return Err(DataError::BadShape {
                    path: p(),
                    field: field.into(),
                    shape: vec![n, 0],
                    why: "the feature dimension must be positive".into(),
                });
            }
        }
        let rows = [
            ("observations", self.observations.len(), self.obs_dim),
            ("actions", self.actions.len(), self.act_dim),
            (
                "next_observations",
                self.next_observations.len(),
                self.obs_dim,
            ),
            ("terminals", self.terminals.len(), 1),
            ("timeouts", self.timeouts.len(), 1),
        ];
        for (field, flat, dim) in rows {
            if flat % dim != 0 || flat / dim != n {
                return Err(DataError::LengthMismatch {
                    path: p(),
                    field: field.into(),
                    reference: "rewards".into(),
                    expected: n,
                    found: flat / dim,
                });
            }
        }
        let floats: [(&str, &[f32], usize); 4] = [
            ("observations", &self.observations, self.obs_dim),
            ("actions", &self.actions, self.act_dim),
            ("rewards", &self.rewards, 1),
            ("next_observations", &self.next_observations, self.obs_dim),
        ];
        for (field, data, dim) in floats {
            check_finite(path, field, data, dim)?;
        }
        Ok(())
    }
}

/// Errors on the first NaN or infinity in `data` (rows of width `dim`).
pub(crate) fn check_finite(path: &Path, field: &str, data: &[f32], dim: usize) -> Result<()> {
    match data.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(k) => Err(DataError::NonFinite {
            path: path.to_path_buf(),
            field: field.into(),
            row: k / dim,
            col: k % dim,
            value: data[k],
        }),
    }
}
