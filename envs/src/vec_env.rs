//! [`VecEnv`]: many envs stepped in parallel on scoped threads, models shared.

use std::sync::Arc;

use crate::{Env, EnvError, EnvModel, StepResult};

/// A batch of [`Env`]s (one `MjData` each) stepped together. Envs may share one model or use
/// different ones (e.g. source and target dynamics side by side).
///
/// Each call to [`VecEnv::reset`] / [`VecEnv::step`] splits the envs into `threads` contiguous
/// chunks and runs each chunk on its own scoped thread (`std::thread::scope`); results come
/// back in env order, so a batch is deterministic whatever the thread count.
#[derive(Debug)]
pub struct VecEnv {
    envs: Vec<Env>,
    threads: usize,
}

impl VecEnv {
    /// `n` envs on one shared model, stepped on up to `threads` threads (at least 1).
    pub fn new(model: Arc<EnvModel>, n: usize, threads: usize) -> Self {
        let envs = (0..n).map(|_| Env::new(Arc::clone(&model))).collect();
        VecEnv {
            envs,
            threads: threads.max(1),
        }
    }

    /// A batch from already-built envs.
    pub fn from_envs(envs: Vec<Env>, threads: usize) -> Self {
        VecEnv {
            envs,
            threads: threads.max(1),
        }
    }

    /// Number of envs.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Whether the batch has no envs.
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// Threads used per call.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// The envs, in order.
    pub fn envs(&self) -> &[Env] {
        &self.envs
    }

    /// The envs, mutably (e.g. to reset one env after its episode ended).
    pub fn envs_mut(&mut self) -> &mut [Env] {
        &mut self.envs
    }

    /// Reset env `i` with seed `seeds[i]`; returns the observations in env order.
    ///
    /// # Errors
    /// [`EnvError::BatchSize`] unless there is one seed per env.
    pub fn reset(&mut self, seeds: &[u64]) -> Result<Vec<Vec<f64>>, EnvError> {
        if seeds.len() != self.envs.len() {
            return Err(EnvError::BatchSize {
                envs: self.envs.len(),
                got: seeds.len(),
                what: "seeds",
            });
        }
        let mut work: Vec<(&mut Env, &u64)> = self.envs.iter_mut().zip(seeds).collect();
        Ok(par_map(&mut work, self.threads, |(env, seed)| {
            env.reset(**seed)
        }))
    }

    /// Step env `i` with `actions[i]`. Every action is checked before any env moves, so on
    /// error no env has been stepped.
    ///
    /// # Errors
    /// [`EnvError::BatchSize`] unless there is one action per env; the first
    /// [`EnvError::ActionLength`] / [`EnvError::ActionNotFinite`] of the batch.
    pub fn step<A: AsRef<[f64]> + Sync>(
        &mut self,
        actions: &[A],
    ) -> Result<Vec<StepResult>, EnvError> {
        if actions.len() != self.envs.len() {
            return Err(EnvError::BatchSize {
                envs: self.envs.len(),
                got: actions.len(),
                what: "actions",
            });
        }
        for (env, a) in self.envs.iter().zip(actions) {
            crate::env::check_action(env.kind(), a.as_ref())?;
        }
        let mut work: Vec<(&mut Env, &A)> = self.envs.iter_mut().zip(actions).collect();
        par_map(&mut work, self.threads, |(env, a)| env.step(a.as_ref()))
            .into_iter()
            .collect()
    }
}

/// Apply `f` to every item, `threads` contiguous chunks in parallel, results in item order.
fn par_map<T: Send, R: Send>(
    items: &mut [T],
    threads: usize,
    f: impl Fn(&mut T) -> R + Sync,
) -> Vec<R> {
    let threads = threads.min(items.len()).max(1);
    if threads == 1 {
        return items.iter_mut().map(&f).collect();
    }
    let chunk = items.len().div_ceil(threads);
    let f = &f;
    std::thread::scope(|s| {
        let mut chunks = items.chunks_mut(chunk);
        let first = chunks.next();
        let handles: Vec<_> = chunks
            .map(|c| s.spawn(move || c.iter_mut().map(f).collect::<Vec<R>>()))
            .collect();
        let mut out: Vec<R> = first
            .map(|c| c.iter_mut().map(f).collect())
            .unwrap_or_default();
        for h in handles {
            match h.join() {
                Ok(part) => out.extend(part),
                Err(panic) => std::panic::resume_unwind(panic),
            }
        }
        out
    })
}
