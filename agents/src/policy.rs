//! Frozen behaviour policies: a SAC actor checkpoint (`<name>.ckpt`, a burnpack record of the
//! actor) plus its provenance (`<name>.json`), and picking the medium and expert snapshots of a
//! training run.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use burn::module::Module;
use burn::prelude::*;
use offdyn_envs::{EnvKind, EnvModel, variant};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::eval::{EvalStats, act_batch, evaluate};
use crate::io::{read_json, write_atomic, write_json};
use crate::nets::{Actor, tensor2};
use crate::train::{LogRecord, RunDir, TrainConfig, read_log};

/// First seed of the episodes that measure a picked policy (disjoint from the seeds used
/// during training, so the pick is not scored on the episodes it was chosen by).
pub const POLICY_EVAL_SEED: u64 = 20_000;

/// Where a policy came from and how good it is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// Policy name, e.g. `hopper-expert`.
    pub name: String,
    /// Source env it was trained in.
    pub env: String,
    /// `medium` or `expert`.
    pub level: String,
    /// Observation dimension.
    pub obs_dim: usize,
    /// Action dimension.
    pub act_dim: usize,
    /// Hidden widths of the actor.
    pub hidden: Vec<usize>,
    /// The training run's config (SAC hyperparameters, seed, schedule).
    pub train_config: TrainConfig,
    /// Env steps of training behind this snapshot.
    pub env_steps: u64,
    /// `git rev-parse HEAD` when the policy was picked.
    pub revision: String,
    /// Measured in the source env with deterministic actions, seeds from
    /// [`POLICY_EVAL_SEED`].
    pub eval: EvalStats,
    /// The evaluation during training that selected this snapshot (its mean return).
    pub selected_by_train_eval: f64,
    /// How it was chosen.
    pub selection: String,
    /// The command that produced it.
    pub command: String,
}

/// A loaded behaviour policy on the plain CPU device.
#[derive(Debug)]
pub struct Policy {
    actor: Actor,
    device: Device,
    /// Its provenance.
    pub provenance: Provenance,
}

/// The `.json` next to a `.ckpt`.
pub fn provenance_path(ckpt: &Path) -> PathBuf {
    ckpt.with_extension("json")
}

fn load_actor(path: &Path, obs_dim: usize, act_dim: usize, hidden: &[usize]) -> Result<Actor> {
    let device = Device::flex();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let actor = Actor::new(obs_dim, act_dim, hidden, &mut rng, &device);
    if !path.is_file() {
        return Err(AgentError::checkpoint(path, "no such file"));
    }
    let record = burn::store::ModuleRecord::load(path)
        .map_err(|e| AgentError::checkpoint(path, e.to_string()))?;
    actor
        .try_load_record(record)
        .map_err(|e| AgentError::checkpoint(path, format!("does not fit the actor: {e}")))
}

impl Policy {
    /// Loads `<name>.ckpt` and its `<name>.json`.
    pub fn load(ckpt: &Path) -> Result<Self> {
        let pj = provenance_path(ckpt);
        let provenance: Provenance = read_json(&pj)?;
        let v = variant(&provenance.env).map_err(|e| AgentError::Env(e.to_string()))?;
        if v.kind.obs_dim() != provenance.obs_dim || v.kind.act_dim() != provenance.act_dim {
            return Err(AgentError::checkpoint(
                &pj,
                format!(
                    "obs_dim {} / act_dim {} do not match env {} ({} / {})",
                    provenance.obs_dim,
                    provenance.act_dim,
                    provenance.env,
                    v.kind.obs_dim(),
                    v.kind.act_dim()
                ),
            ));
        }
        let actor = load_actor(
            ckpt,
            provenance.obs_dim,
            provenance.act_dim,
            &provenance.hidden,
        )?;
        Ok(Self {
            actor,
            device: Device::flex(),
            provenance,
        })
    }

    /// Base env kind the policy acts in.
    pub fn kind(&self) -> Result<EnvKind> {
        variant(&self.provenance.env)
            .map(|v| v.kind)
            .map_err(|e| AgentError::Env(e.to_string()))
    }

    /// The actor network.
    pub fn actor(&self) -> &Actor {
        &self.actor
    }

    /// Deterministic actions `tanh(mean)` for a batch of observations.
    pub fn act(&self, obs: &[Vec<f64>]) -> Vec<Vec<f64>> {
        act_batch(&self.actor, obs, &self.device)
    }

    /// Stochastic actions (a tanh-Gaussian sample per observation).
    pub fn act_stochastic(&self, obs: &[Vec<f64>], rng: &mut ChaCha8Rng) -> Vec<Vec<f64>> {
        let n = obs.len();
        if n == 0 {
            return Vec::new();
        }
        let (o, a) = (self.provenance.obs_dim, self.provenance.act_dim);
        let flat: Vec<f32> = obs.iter().flatten().map(|&x| x as f32).collect();
        let noise: Vec<f32> = (0..n * a).map(|_| StandardNormal.sample(rng)).collect();
        let s = self.actor.sample(
            tensor2(flat, n, o, &self.device),
            tensor2(noise, n, a, &self.device),
        );
        let v: Vec<f64> = s.action.into_data().iter::<f32>().map(f64::from).collect();
        v.chunks(a).map(<[f64]>::to_vec).collect()
    }
}

/// The two snapshots picked from a run, before re-evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct Pick {
    /// `(env step, training-eval mean return, snapshot path)` of the expert.
    pub expert: (u64, f64, PathBuf),
    /// The same for the medium policy.
    pub medium: (u64, f64, PathBuf),
}

/// Expert = the snapshot with the best training evaluation; medium = the snapshot whose
/// evaluation is closest to `medium_fraction` (D4RL: about 1/3) of the expert's, among those
/// taken before the expert.
pub fn pick_snapshots(run_dir: &Path, medium_fraction: f64) -> Result<Pick> {
    let run = RunDir::new(run_dir);
    let evals: Vec<(u64, f64, PathBuf)> = read_log(&run.log())?
        .into_iter()
        .filter_map(|r| match r {
            LogRecord::Eval {
                step,
                stats,
                snapshot,
            } => Some((step, stats.return_mean, run.root.join(snapshot))),
            _ => None,
        })
        .filter(|e| e.2.is_file())
        .collect();
    let expert = evals
        .iter()
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .cloned()
        .ok_or_else(|| AgentError::checkpoint(&run.log(), "no evaluation with a snapshot"))?;
    let goal = medium_fraction * expert.1;
    let medium = evals
        .iter()
        .filter(|e| e.0 <= expert.0)
        .min_by(|a, b| (a.1 - goal).abs().total_cmp(&(b.1 - goal).abs()))
        .cloned()
        .unwrap_or_else(|| expert.clone());
    Ok(Pick { expert, medium })
}

/// Picks the medium and expert snapshots of `run_dir`, measures each over `episodes`
/// deterministic episodes, and writes `<out_dir>/<env>-{medium,expert}.{ckpt,json}`.
/// Returns the two provenances (medium, expert).
pub fn pick_policies(
    run_dir: &Path,
    out_dir: &Path,
    episodes: usize,
    revision: &str,
    command: &str,
) -> Result<Vec<Provenance>> {
    let run = RunDir::new(run_dir);
    let config: TrainConfig = read_json(&run.config())?;
    let v = variant(&config.env).map_err(|e| AgentError::Env(e.to_string()))?;
    let model = Arc::new(EnvModel::new(&v).map_err(|e| AgentError::Env(e.to_string()))?);
    let pick = pick_snapshots(run_dir, 1.0 / 3.0)?;
    let seeds: Vec<u64> = (0..episodes as u64).map(|i| POLICY_EVAL_SEED + i).collect();
    let (o, a) = (v.kind.obs_dim(), v.kind.act_dim());
    let mut out = Vec::new();
    for (level, (step, train_ret, snap), selection) in [
        (
            "medium",
            pick.medium,
            "training evaluation closest to 1/3 of the expert's, at or before the expert step",
        ),
        ("expert", pick.expert, "best training evaluation"),
    ] {
        let actor = load_actor(&snap, o, a, &config.sac.hidden)?;
        let eval = evaluate(&actor, &model, &seeds, 2)?;
        let name = format!("{}-{level}", config.env);
        let prov = Provenance {
            name: name.clone(),
            env: config.env.clone(),
            level: level.to_string(),
            obs_dim: o,
            act_dim: a,
            hidden: config.sac.hidden.clone(),
            train_config: config.clone(),
            env_steps: step,
            revision: revision.to_string(),
            eval,
            selected_by_train_eval: train_ret,
            selection: selection.to_string(),
            command: command.to_string(),
        };
        let bytes = std::fs::read(&snap).map_err(|e| AgentError::io(&snap, e))?;
        let ckpt = out_dir.join(format!("{name}.ckpt"));
        write_atomic(&ckpt, &bytes)?;
        write_json(&provenance_path(&ckpt), &prov)?;
        out.push(prov);
    }
    Ok(out)
}
