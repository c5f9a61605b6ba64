//! MuJoCo Hopper, Walker2d and HalfCheetah with Gymnasium v4 semantics, the dynamics variants
//! of the paper's Table 1, and D4RL normalized scores.
//!
//! # What this crate owns
//! - The MJCF models (`envs/assets/*.xml`, embedded), physically identical to Gymnasium's v4
//!   assets (`scripts/oracle/compare_models.py` checks this field by field).
//! - [`Env`]: one simulation with Gymnasium v4 observation, reward, termination, frame skip,
//!   reset noise and the 1000-step time limit; `tests/oracle.rs` replays Gymnasium runs and
//!   matches them to 1e-9.
//! - [`Variant`] = a base [`EnvKind`] plus [`ParamEdit`]s; the registry of the three source
//!   envs and the nine Table 1 settings lives in `envs/variants.json` (every number and
//!   every reading of the table, with rationale), plus the continuous `halfcheetah-mass-<kg>`.
//! - [`EnvModel`]: the compiled model of a variant, shared (`Arc`) by many envs;
//!   [`VecEnv`] steps many envs on scoped threads.
//! - [`normalized_score`]: D4RL's normalization.
//!
//! # What it must never do
//! Panic on user input (names, edits, actions, states: all return [`EnvError`]), or let
//! MuJoCo write `MUJOCO_LOG.TXT` (its messages go to `tracing`).
//!
//! ```
//! use std::sync::Arc;
//! use offdyn_envs::{Env, EnvModel, variant};
//! let model = Arc::new(EnvModel::new(&variant("hopper-foot-friction")?)?);
//! let mut env = Env::new(model);
//! let obs = env.reset(0);
//! assert_eq!(obs.len(), env.obs_dim());
//! let step = env.step(&[0.5, 0.5, 0.5])?;
//! assert!(step.reward.is_finite());
//! # Ok::<(), offdyn_envs::EnvError>(())
//! ```
#![deny(missing_docs)]

mod env;
mod error;
mod kind;
mod logging;
mod model;
mod registry;
mod score;
mod variant;
mod vec_env;

pub use env::{Env, MAX_EPISODE_STEPS, StepResult};
pub use error::EnvError;
pub use kind::EnvKind;
pub use model::{EnvModel, Obj};
pub use registry::{MAX_VARIANT_NAME, Registry, variant_in};
pub use score::{normalized_score, reference_returns};
pub use variant::{
    Family, HALFCHEETAH_MASS_PREFIX, ParamEdit, Variant, VariantInfo, family_variant,
    halfcheetah_mass, registry, table1_names, variant, variant_names,
};
pub use vec_env::VecEnv;

/// The MuJoCo binding, re-exported so tools can read [`EnvModel::mj_model`] fields without
/// depending on `mujoco-rs` themselves.
pub use mujoco_rs;
