//! A fixed-capacity FIFO replay buffer of transitions, stored flat in `f32`, with a compact
//! binary file format for checkpoints.

use std::io::{Read, Write};
use std::path::Path;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use offdyn_planner::policy::PolicyError;

use crate::error::{AgentError, Result};
use crate::io::write_atomic;

const MAGIC: &[u8; 8] = b"ODREPLAY";

/// A batch of transitions, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    /// Number of transitions.
    pub len: usize,
    /// `len * obs_dim` observations.
    pub obs: Vec<f32>,
    /// `len * act_dim` actions.
    pub act: Vec<f32>,
    /// `len` rewards.
    pub rew: Vec<f32>,
    /// `len * obs_dim` next observations.
    pub next_obs: Vec<f32>,
    /// `len` flags: 1.0 where the episode terminated (no bootstrap), else 0.0.
    pub done: Vec<f32>,
}

/// A ring buffer of `(s, a, r, s', terminated)`. Time-limit truncations are stored as
/// non-terminal, so the critic bootstraps through them.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayBuffer {
    obs_dim: usize,
    act_dim: usize,
    capacity: usize,
    /// Next write position.
    head: usize,
    len: usize,
    obs: Vec<f32>,
    act: Vec<f32>,
    rew: Vec<f32>,
    next_obs: Vec<f32>,
    done: Vec<f32>,
}

impl ReplayBuffer {
    /// An empty buffer; memory grows as transitions arrive, up to `capacity`.
    pub fn new(obs_dim: usize, act_dim: usize, capacity: usize) -> Self {
        Self {
            obs_dim,
            act_dim,
            capacity: capacity.max(1),
            head: 0,
            len: 0,
            obs: Vec::new(),
            act: Vec::new(),
            rew: Vec::new(),
            next_obs: Vec::new(),
            done: Vec::new(),
        }
    }

    /// Number of stored transitions.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Appends one transition, overwriting the oldest when full.
    pub fn push(&mut self, obs: &[f32], act: &[f32], rew: f32, next_obs: &[f32], terminated: bool) {
        let (o, a) = (self.obs_dim, self.act_dim);
        let done = if terminated { 1.0 } else { 0.0 };
        if self.len < self.capacity {
            self.obs.extend_from_slice(obs);
            self.act.extend_from_slice(act);
            self.rew.push(rew);
            self.next_obs.extend_from_slice(next_obs);
            self.done.push(done);
            self.len += 1;
        } else {
            let i = self.head;
            self.obs[i * o..(i + 1) * o].copy_from_slice(obs);
            self.act[i * a..(i + 1) * a].copy_from_slice(act);
            self.rew[i] = rew;
            self.next_obs[i * o..(i + 1) * o].copy_from_slice(next_obs);
            self.done[i] = done;
        }
        self.head = (self.head + 1) % self.capacity;
    }

    /// `n` transitions drawn uniformly with replacement.
    pub fn sample(&self, n: usize, rng: &mut ChaCha8Rng) -> Batch {
        let (o, a) = (self.obs_dim, self.act_dim);
        let mut b = Batch {
            len: n,
            obs: Vec::with_capacity(n * o),
            act: Vec::with_capacity(n * a),
            rew: Vec::with_capacity(n),
            next_obs: Vec::with_capacity(n * o),
            done: Vec::with_capacity(n),
        };
        for _ in 0..n {
            let i = rng.random_range(0..self.len.max(1));
            b.obs.extend_from_slice(&self.obs[i * o..(i + 1) * o]);
            b.act.extend_from_slice(&self.act[i * a..(i + 1) * a]);
            b.rew.push(self.rew[i]);
            b.next_obs
                .extend_from_slice(&self.next_obs[i * o..(i + 1) * o]);
            b.done.push(self.done[i]);
        }
        b
    }

    /// Writes the buffer to `path` atomically (little-endian binary with a header).
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut buf = Vec::with_capacity(64 + 4 * self.len * (2 * self.obs_dim + self.act_dim + 2));
        buf.write_all(MAGIC)?;
        for v in [
            self.obs_dim,
            self.act_dim,
            self.capacity,
            self.head,
            self.len,
        ] {
            buf.write_all(&(v as u64).to_le_bytes())?;
        }
        for field in [&self.obs, &self.act, &self.rew, &self.next_obs, &self.done] {
            for x in field.iter() {
                buf.write_all(&x.to_le_bytes())?;
            }
        }
        write_atomic(path, &buf)
    }

    /// Reads a buffer written by [`ReplayBuffer::save`], checking its dimensions.
    pub fn load(path: &Path, obs_dim: usize, act_dim: usize) -> Result<Self> {
        let bad = |why: String| {
            AgentError::Policy(PolicyError::Checkpoint {
                path: path.to_path_buf(),
                why,
            })
        };
        let mut f = std::fs::File::open(path).map_err(|e| AgentError::io(path, e))?;
        let mut bytes = Vec::new();
        f.read_to_end(&mut bytes)
            .map_err(|e| AgentError::io(path, e))?;
        if bytes.len() < 48 || &bytes[..8] != MAGIC {
            return Err(bad("not a replay buffer file (bad magic)".into()));
        }
        let word = |k: usize| {
            let mut w = [0u8; 8];
            w.copy_from_slice(&bytes[8 + 8 * k..16 + 8 * k]);
            u64::from_le_bytes(w) as usize
        };
        let (o, a, capacity, head, len) = (word(0), word(1), word(2), word(3), word(4));
        if o != obs_dim || a != act_dim {
            return Err(bad(format!(
                "dimensions obs {o} act {a}, expected obs {obs_dim} act {act_dim}"
            )));
        }
        let expect = 48 + 4 * len * (2 * o + a + 2);
        if bytes.len() != expect || len > capacity || head >= capacity.max(1) {
            return Err(bad(format!(
                "{} bytes for {len} transitions (expected {expect}), head {head}, capacity {capacity}",
                bytes.len()
            )));
        }
        let mut pos = 48;
        let mut take = |n: usize| {
            let v: Vec<f32> = bytes[pos..pos + 4 * n]
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            pos += 4 * n;
            v
        };
        let obs = take(len * o);
        let act = take(len * a);
        let rew = take(len);
        let next_obs = take(len * o);
        let done = take(len);
        Ok(Self {
            obs_dim: o,
            act_dim: a,
            capacity,
            head,
            len,
            obs,
            act,
            rew,
            next_obs,
            done,
        })
    }
}
