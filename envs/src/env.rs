//! [`Env`]: one simulation (one `MjData`) with Gymnasium v4 step, reward, termination and reset.

use std::sync::Arc;

use mujoco_rs::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::{EnvError, EnvKind, EnvModel};

/// Episodes are cut (truncated, not terminated) after this many steps, as Gymnasium's
/// `TimeLimit` does for all three v4 envs.
pub const MAX_EPISODE_STEPS: usize = 1000;

/// What one [`Env::step`] returns.
#[derive(Clone, Debug, PartialEq)]
pub struct StepResult {
    /// Observation after the step.
    pub obs: Vec<f64>,
    /// Reward of the step.
    pub reward: f64,
    /// The robot became unhealthy (Hopper, Walker2d only); the episode is over.
    pub terminated: bool,
    /// The time limit ([`MAX_EPISODE_STEPS`]) was reached.
    pub truncated: bool,
}

/// One environment: a shared [`EnvModel`] and its own MuJoCo data.
///
/// Semantics follow Gymnasium's `Hopper-v4`, `Walker2d-v4`, `HalfCheetah-v4` (with the
/// `TimeLimit` of 1000 steps) exactly; `tests/oracle.rs` checks them against recorded
/// Gymnasium runs.
#[derive(Debug)]
pub struct Env {
    model: Arc<EnvModel>,
    data: MjData<Arc<MjModel>>,
    elapsed: usize,
}

impl Env {
    /// A new env on `model`, in the model's default pose (call [`Env::reset`] before use).
    pub fn new(model: Arc<EnvModel>) -> Self {
        let mut data = MjData::new(model.mj_model_arc());
        data.forward();
        Env {
            model,
            data,
            elapsed: 0,
        }
    }

    /// Build the model of a variant name (see [`crate::variant`]) and an env on it.
    ///
    /// # Errors
    /// As [`EnvModel::from_name`].
    pub fn from_name(name: &str) -> Result<Self, EnvError> {
        Ok(Env::new(Arc::new(EnvModel::from_name(name)?)))
    }

    /// The shared model.
    pub fn model(&self) -> &Arc<EnvModel> {
        &self.model
    }

    /// Base environment.
    pub fn kind(&self) -> EnvKind {
        self.model.kind()
    }

    /// Observation size.
    pub fn obs_dim(&self) -> usize {
        self.kind().obs_dim()
    }

    /// Action size.
    pub fn act_dim(&self) -> usize {
        self.kind().act_dim()
    }

    /// Steps taken since the last reset.
    pub fn elapsed_steps(&self) -> usize {
        self.elapsed
    }

    /// Current joint positions.
    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    /// Current joint velocities.
    pub fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }

    /// Seeded reset: the same `seed` always gives the same start state.
    ///
    /// Noise distributions are Gymnasium's: Hopper and Walker2d add U(-5e-3, 5e-3) to every
    /// `qpos` and `qvel` entry; HalfCheetah adds U(-0.1, 0.1) to `qpos` and 0.1 N(0, 1) to
    /// `qvel`; `qpos` noise is drawn first. The generator is ChaCha8 seeded with `seed`, not
    /// numpy's PCG64, so the draws differ from Gymnasium's for the same seed.
    pub fn reset(&mut self, seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let m = self.model.mj_model();
        let nq = self.data.qpos().len();
        let nv = self.data.qvel().len();
        let mut qpos = m.qpos0().to_vec();
        let mut qvel = vec![0.0; nv];
        match self.kind() {
            EnvKind::Hopper | EnvKind::Walker2d => {
                let s = 5e-3;
                for q in qpos.iter_mut().take(nq) {
                    *q += rng.random_range(-s..s);
                }
                for q in &mut qvel {
                    *q += rng.random_range(-s..s);
                }
            }
            EnvKind::HalfCheetah => {
                let s = 0.1;
                for q in qpos.iter_mut().take(nq) {
                    *q += rng.random_range(-s..s);
                }
                for q in &mut qvel {
                    let z: f64 = rng.sample(StandardNormal);
                    *q += s * z;
                }
            }
        }
        self.set_state(&qpos, &qvel);
        self.observation()
    }

    /// Reset to an exact state (Gymnasium's `reset` followed by `set_state`): `mj_resetData`,
    /// copy `qpos` and `qvel`, `mj_forward`.
    ///
    /// # Errors
    /// [`EnvError::InvalidState`] if a slice has the wrong length or a non-finite entry.
    pub fn reset_to(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<Vec<f64>, EnvError> {
        let env = self.kind().name();
        let (nq, nv) = (self.data.qpos().len(), self.data.qvel().len());
        if qpos.len() != nq || qvel.len() != nv {
            return Err(EnvError::InvalidState {
                env,
                reason: format!(
                    "qpos has {} entries (want {nq}), qvel {} (want {nv})",
                    qpos.len(),
                    qvel.len()
                ),
            });
        }
        if let Some(i) = qpos.iter().chain(qvel).position(|x| !x.is_finite()) {
            return Err(EnvError::InvalidState {
                env,
                reason: format!("entry {i} of qpos ++ qvel is not finite"),
            });
        }
        self.set_state(qpos, qvel);
        Ok(self.observation())
    }

    fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) {
        self.data.reset();
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
        self.elapsed = 0;
    }

    /// Advance by one env step (`frame_skip` MuJoCo steps) with `action` as the control.
    ///
    /// Actions are single precision, as Gymnasium's action spaces (`Box(float32)`) declare:
    /// each component is rounded to `f32` first, MuJoCo clamps the control to each actuator's
    /// range, and the control cost is computed in `f32` on the unclamped action, exactly as
    /// Gymnasium does for a float32 action (`ctrl_cost_weight * np.sum(np.square(action))`).
    ///
    /// # Errors
    /// [`EnvError::ActionLength`] or [`EnvError::ActionNotFinite`] (NaN, infinite, or beyond
    /// the `f32` range); the state is then unchanged.
    pub fn step(&mut self, action: &[f64]) -> Result<StepResult, EnvError> {
        let kind = self.kind();
        check_action(kind, action)?;
        let x_before = self.data.qpos()[0];
        let mut sum_sq = 0.0f32;
        for (c, &a) in self.data.ctrl_mut().iter_mut().zip(action) {
            let a = a as f32;
            // Sequential f32 sum, as numpy's float32 np.sum does for fewer than 8 elements.
            sum_sq += a * a;
            *c = f64::from(a);
        }
        for _ in 0..kind.frame_skip() {
            self.data.step();
        }
        // Gymnasium computes cacc/cfrc_int/cfrc_ext after stepping; keep the data identical.
        self.data.rne_post_constraint();
        self.elapsed += 1;

        let x_velocity = (self.data.qpos()[0] - x_before) / self.model.dt();
        let (reward, terminated) = match kind {
            EnvKind::Hopper | EnvKind::Walker2d => {
                let ctrl_cost = 1e-3f32 * sum_sq;
                // v4 pays the healthy reward on every step, the terminating one included.
                let healthy_reward = 1.0;
                (
                    (x_velocity + healthy_reward) - f64::from(ctrl_cost),
                    !self.is_healthy(),
                )
            }
            EnvKind::HalfCheetah => {
                let ctrl_cost = 0.1f32 * sum_sq;
                (x_velocity - f64::from(ctrl_cost), false)
            }
        };
        Ok(StepResult {
            obs: self.observation(),
            reward,
            terminated,
            truncated: self.elapsed >= MAX_EPISODE_STEPS,
        })
    }

    /// Gymnasium v4 health check (all inequalities strict; NaN is unhealthy).
    pub fn is_healthy(&self) -> bool {
        let qpos = self.data.qpos();
        let (z, angle) = (qpos[1], qpos[2]);
        match self.kind() {
            EnvKind::Hopper => {
                let state_ok = qpos[2..]
                    .iter()
                    .chain(self.data.qvel())
                    .all(|&s| -100.0 < s && s < 100.0);
                state_ok && 0.7 < z && z < f64::INFINITY && -0.2 < angle && angle < 0.2
            }
            EnvKind::Walker2d => 0.8 < z && z < 2.0 && -1.0 < angle && angle < 1.0,
            EnvKind::HalfCheetah => true,
        }
    }

    /// The current observation: `qpos[1..]` then `qvel` (clipped to +-10 for Hopper and
    /// Walker2d, unclipped for HalfCheetah).
    pub fn observation(&self) -> Vec<f64> {
        let mut obs = Vec::with_capacity(self.obs_dim());
        self.observation_into(&mut obs);
        obs
    }

    /// Write the current observation into `obs` (cleared first).
    pub fn observation_into(&self, obs: &mut Vec<f64>) {
        obs.clear();
        obs.extend_from_slice(&self.data.qpos()[1..]);
        match self.kind() {
            EnvKind::Hopper | EnvKind::Walker2d => {
                obs.extend(self.data.qvel().iter().map(|v| v.clamp(-10.0, 10.0)));
            }
            EnvKind::HalfCheetah => obs.extend_from_slice(self.data.qvel()),
        }
    }
}

/// Check an action's length and that every component is a finite `f32`.
pub(crate) fn check_action(kind: EnvKind, action: &[f64]) -> Result<(), EnvError> {
    if action.len() != kind.act_dim() {
        return Err(EnvError::ActionLength {
            env: kind.name(),
            got: action.len(),
            expected: kind.act_dim(),
        });
    }
    if let Some(index) = action.iter().position(|&a| !(a as f32).is_finite()) {
        return Err(EnvError::ActionNotFinite {
            env: kind.name(),
            index,
            value: action[index],
        });
    }
    Ok(())
}
