//! Building blocks shared by the learners (SAC, CQL, BCQ and DARA's classifiers): devices and
//! seeding of a fresh learner, Adam and its records, module records, the draws and targets their
//! updates share.

use std::path::Path;

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

use offdyn_planner::policy::PolicyError;

use crate::error::{AgentError, Result};
use crate::nets::tensor2;
use crate::replay::Batch;

/// What a fresh learner starts from: its plain device, its autodiff device and the RNG that
/// draws its initial weights.
pub(crate) struct Fresh {
    /// The plain device (targets, acting).
    pub plain: Device,
    /// The autodiff device (online networks).
    pub device: Device,
    /// Seeded with the learner's seed.
    pub rng: ChaCha8Rng,
}

/// Checks the dimensions of a new learner and gives its devices and weight RNG.
pub(crate) fn fresh(obs_dim: usize, act_dim: usize, seed: u64) -> Result<Fresh> {
    if obs_dim == 0 || act_dim == 0 {
        return Err(AgentError::Policy(PolicyError::Config {
            field: "obs_dim/act_dim",
            value: format!("{obs_dim}/{act_dim}"),
            why: "both at least 1",
        }));
    }
    let plain = Device::flex();
    let device = plain.clone().autodiff();
    Ok(Fresh {
        plain,
        device,
        rng: ChaCha8Rng::seed_from_u64(seed),
    })
}

/// Adam with epsilon 1e-8, the optimizer of every learner here.
pub(crate) fn adam() -> ModuleOptimizer {
    AdamConfig::new().with_epsilon(1e-8).init()
}

/// One optimizer step of `module` on the gradients of `loss`; returns the updated module.
pub(crate) fn adam_step<M: Module + Clone>(
    opt: &mut ModuleOptimizer,
    lr: f64,
    module: &M,
    loss: Tensor<1>,
) -> M {
    let grads = GradientsParams::from_grads(loss.backward(), module);
    opt.step(lr, module.clone(), grads)
}

/// Restores an optimizer written by `ModuleOptimizer::save`.
pub(crate) fn load_optim(path: &Path) -> Result<ModuleOptimizer> {
    adam()
        .load(path)
        .map_err(|e| AgentError::checkpoint(path, e.to_string()))
}

/// Writes an optimizer's state (burnpack) to `path`.
pub(crate) fn save_optim(opt: &ModuleOptimizer, path: &Path) -> Result<()> {
    opt.save(path)
        .map_err(|e| AgentError::checkpoint(path, e.to_string()))
}

/// Writes a module's record (burnpack) to `path`.
pub(crate) fn save_module<M: Module + Clone>(m: &M, path: &Path) -> Result<()> {
    m.clone()
        .save_file(path)
        .map_err(|e| AgentError::checkpoint(path, e.to_string()))
}

/// Loads a record written by [`save_module`] into `m`, checking that it fits.
pub(crate) fn load_module<M: Module>(m: M, path: &Path) -> Result<M> {
    Ok(offdyn_planner::policy::io::load_module(m, path)?)
}

pub(crate) use offdyn_planner::policy::nets::{normal_tensor, repeat_rows};

/// The single value of a one-element tensor.
pub(crate) fn scalar(t: Tensor<1>) -> f64 {
    t.into_data()
        .iter::<f32>()
        .next()
        .map_or(f64::NAN, f64::from)
}

/// The TD target `y = r + gamma (1 - done) next_value` of `batch` on the plain device, detached
/// and moved to the autodiff device; `next_value` is `[batch, 1]`.
pub(crate) fn td_target(
    batch: &Batch,
    next_value: Tensor<2>,
    gamma: f64,
    plain: &Device,
) -> Tensor<2> {
    let n = batch.len;
    let rew = tensor2(batch.rew.clone(), n, 1, plain);
    let not_done = tensor2(batch.done.iter().map(|d| 1.0 - d).collect(), n, 1, plain);
    (rew + not_done * next_value.mul_scalar(gamma))
        .detach()
        .autodiff()
}
