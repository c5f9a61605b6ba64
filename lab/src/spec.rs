//! A run's resolved definition ([`RunSpec`]) from its grid, budget and key.

use std::path::Path;

use crate::error::Result;
use crate::grid::{Grid, RunKey};
use crate::method::Trainer;
use crate::rundir::{RunSpec, TrainSpec};

/// The resolved definition of run `key` of `grid` in run directory `dir`.
pub(crate) fn resolve(grid: &Grid, key: &RunKey, dir: &Path) -> Result<RunSpec> {
    let (source, target) = grid.datasets(&key.setting)?;
    let train =
        match key.method.trainer() {
            Trainer::Diffuser(mode) => TrainSpec::Diffuser(Box::new(grid.budget.diffuser_config(
                &key.setting,
                mode,
                key.seed,
                &source,
                &target,
                &dir.join("train"),
            ))),
            Trainer::Diffusion(cs) => TrainSpec::Diffusion(Box::new(grid.budget.diffusion_config(
                &key.setting,
                cs,
                key.seed,
                &source,
                &target,
                &dir.join("train"),
            ))),
            Trainer::Offline(algo, mode) => TrainSpec::Offline(Box::new(
                grid.budget
                    .offline_config(algo, mode, &key.setting, key.seed),
            )),
        };
    let train = match grid.scale {
        Some(x) => scale_updates(train, x),
        None => train,
    };
    Ok(RunSpec {
        grid: grid.name.clone(),
        key: key.clone(),
        budget: grid.budget,
        source,
        target,
        train,
        eval: grid.budget.eval_for(key.method),
        variants: offdyn_envs::variant(&key.setting)
            .is_err()
            .then(|| grid.variants.clone())
            .flatten(),
    })
}

/// `n` training updates times `x`, rounded, at least 1 (0 stays 0).
fn scaled(n: u64, x: f64) -> u64 {
    if n == 0 {
        0
    } else {
        ((n as f64 * x).round() as u64).max(1)
    }
}

/// The grid's `scale` applied to a run's training updates ([`Grid::scale`]).
fn scale_updates(train: TrainSpec, x: f64) -> TrainSpec {
    match train {
        TrainSpec::Diffusion(mut c) => {
            c.denoiser.steps = scaled(c.denoiser.steps as u64, x) as usize;
            TrainSpec::Diffusion(c)
        }
        TrainSpec::Offline(mut c) => {
            c.updates = scaled(c.updates, x);
            c.finetune_updates = scaled(c.finetune_updates, x);
            TrainSpec::Offline(c)
        }
        TrainSpec::Diffuser(mut c) => {
            c.denoiser.steps = scaled(c.denoiser.steps as u64, x) as usize;
            c.denoiser.finetune_steps = scaled(c.denoiser.finetune_steps as u64, x) as usize;
            c.value.steps = scaled(c.value.steps as u64, x) as usize;
            c.value.finetune_steps = scaled(c.value.finetune_steps as u64, x) as usize;
            TrainSpec::Diffuser(c)
        }
    }
}
