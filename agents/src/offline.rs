//! Offline training of the model-free baselines (CQL, BCQ, behaviour cloning) in the modes of Table 1, with a run
//! directory that makes it resumable, and the exported policy the planning service can load.
//!
//! # Modes
//! - [`Mode::Source`] / [`Mode::Target`]: `updates` updates on one dataset.
//! - [`Mode::Finetune`]: `updates` updates on source, then `finetune_updates` (the paper:
//!   10,000) on target, continuing the same networks and optimizers.
//! - [`Mode::Joint`]: DARA's classifiers are fitted first, then `updates` updates on source ∪
//!   target with DARA-corrected source rewards; each batch holds `target_fraction` target rows.
//! - [`Mode::Union`]: `updates` updates on source ∪ target as they are, batches mixed as in
//!   joint mode (behaviour cloning on both datasets).
//!
//! # Run directory
//! - `config.json`: the [`OfflineConfig`]; `data.json`: fingerprints of the datasets.
//! - `log.jsonl`: one [`OfflineLog`] per line.
//! - `dara/` (joint mode): the classifiers ([`DomainClassifiers::save`]), written once.
//! - `checkpoint/`: the learner, its optimizers and `loop.json` (phase, step, RNG position, log
//!   length); written to `.checkpoint.tmp/`, then swapped in by renames (`checkpoint.old/` is
//!   kept until the swap is done, and resume falls back to it).
//! - `policy-<phase>/` after each phase and `policy/` at the end: an [`OfflinePolicy`].
//! - `summary.json`: the [`OfflineSummary`].
//!
//! Resume restores weights, targets, optimizer moments, the entropy temperature and the RNG
//! position, and cuts `log.jsonl` back to the checkpoint, so an interrupted run ends with the
//! same weights as an uninterrupted one.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use offdyn_data::{Dataset, Normalizer};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use serde::{Deserialize, Serialize};

use offdyn_planner::policy::PolicyError;

use crate::bc::{Bc, BcConfig};
use crate::bcq::{Bcq, BcqConfig};
use crate::cql::{Cql, CqlConfig};
use crate::dara::{CorrectionStats, DaraConfig, DomainClassifiers, train_classifiers};
use crate::error::{AgentError, Result};
use crate::io::{read_json, replace_dir, replaced_dir, write_json};
use crate::learner::save_module;
use crate::replay::{Batch, ReplayBuffer};

pub use offdyn_planner::policy::{Algo, Mode, OfflinePolicy, POLICY_FORMAT, PolicyManifest};

// ---------------------------------------------------------------------------------------------
// Configuration.

/// Settings of one offline run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OfflineConfig {
    /// Algorithm.
    pub algo: Algo,
    /// Training protocol.
    pub mode: Mode,
    /// Env variant the policy is for (the target setting), for the exported manifest.
    pub env: String,
    /// Seed of weights, minibatches and noise.
    pub seed: u64,
    /// Updates of the main phase (source, target, joint, or the pre-training of finetune).
    pub updates: u64,
    /// Target fine-tuning updates ([`Mode::Finetune`] only).
    pub finetune_updates: u64,
    /// Fraction of each joint batch drawn from target ([`Mode::Joint`] only).
    pub target_fraction: f64,
    /// Standardize observations with statistics of the datasets in use (stored in the policy).
    pub normalize_obs: bool,
    /// Write an update record to the log every this many updates.
    pub log_every: u64,
    /// Write a checkpoint every this many updates (and at each phase end).
    pub checkpoint_every: u64,
    /// CQL hyperparameters (used when `algo` is `cql`).
    #[serde(default)]
    pub cql: CqlConfig,
    /// BCQ hyperparameters (used when `algo` is `bcq`).
    #[serde(default)]
    pub bcq: BcqConfig,
    /// Behaviour-cloning hyperparameters (used when `algo` is `bc`).
    #[serde(default)]
    pub bc: BcConfig,
    /// DARA settings (used in [`Mode::Joint`]).
    #[serde(default)]
    pub dara: DaraConfig,
}

impl OfflineConfig {
    /// The paper preset: the CQL and BCQ papers' hyperparameters, 1M updates (the original
    /// repos' budget), 10,000 fine-tuning updates, DARA classifiers for 100,000 steps.
    pub fn paper(algo: Algo, mode: Mode, env: &str, seed: u64) -> Self {
        Self {
            algo,
            mode,
            env: env.to_string(),
            seed,
            updates: 1_000_000,
            finetune_updates: 10_000,
            target_fraction: 0.5,
            normalize_obs: true,
            log_every: 1_000,
            checkpoint_every: 50_000,
            cql: CqlConfig::default(),
            bcq: BcqConfig::default(),
            bc: BcConfig::default(),
            dara: DaraConfig {
                steps: 100_000,
                ..DaraConfig::default()
            },
        }
    }

    /// The CPU preset: the paper's networks and hyperparameters with step counts this 2-core
    /// machine can afford. Measured here (`examples/offline_update_speed`, dev profile, shared
    /// machine under load): a CQL update 538 ms, a BCQ update 107 ms (hopper sizes). So CQL
    /// gets 5,000 main and 1,000 fine-tuning updates (about 55 min), BCQ 10,000 and 2,000
    /// (about 21 min); DARA's classifiers 2,000 steps.
    pub fn cpu(algo: Algo, mode: Mode, env: &str, seed: u64) -> Self {
        let (updates, finetune_updates) = match algo {
            Algo::Cql => (5_000, 1_000),
            Algo::Bcq => (10_000, 2_000),
            Algo::Bc => (20_000, 2_000),
        };
        Self {
            updates,
            finetune_updates,
            log_every: 250,
            checkpoint_every: 1_000,
            dara: DaraConfig {
                steps: 2_000,
                ..DaraConfig::default()
            },
            ..Self::paper(algo, mode, env, seed)
        }
    }

    /// Checks every field (and the chosen algorithm's and DARA's configs).
    pub fn validate(&self) -> Result<()> {
        let bad = |field, value: String, why| {
            Err(AgentError::Policy(PolicyError::Config {
                field,
                value,
                why,
            }))
        };
        match self.algo {
            Algo::Cql => self.cql.validate()?,
            Algo::Bcq => self.bcq.validate()?,
            Algo::Bc => self.bc.validate()?,
        }
        if self.mode == Mode::Joint {
            self.dara.validate()?;
        }
        if matches!(self.mode, Mode::Joint | Mode::Union)
            && !(self.target_fraction > 0.0 && self.target_fraction < 1.0)
        {
            return bad(
                "target_fraction",
                self.target_fraction.to_string(),
                "in (0, 1)",
            );
        }
        if self.updates == 0 {
            return bad("updates", "0".into(), "at least 1");
        }
        if self.mode == Mode::Finetune && self.finetune_updates == 0 {
            return bad(
                "finetune_updates",
                "0".into(),
                "at least 1 in finetune mode",
            );
        }
        if self.log_every == 0 {
            return bad("log_every", "0".into(), "at least 1");
        }
        if self.checkpoint_every == 0 {
            return bad("checkpoint_every", "0".into(), "at least 1");
        }
        if self.env.is_empty() {
            return bad("env", String::new(), "a variant name");
        }
        Ok(())
    }

    fn batch_size(&self) -> usize {
        match self.algo {
            Algo::Cql => self.cql.batch_size,
            Algo::Bcq => self.bcq.batch_size,
            Algo::Bc => self.bc.batch_size,
        }
    }

    /// Whether `other` describes the same run (only the update counts may grow).
    fn same_run(&self, other: &OfflineConfig) -> bool {
        let mut a = self.clone();
        a.updates = other.updates;
        a.finetune_updates = other.finetune_updates;
        a == *other
    }

    /// The phases of this mode: `(name, data, updates)`.
    fn phases(&self) -> Vec<(&'static str, PhaseData, u64)> {
        match self.mode {
            Mode::Source => vec![("source", PhaseData::Source, self.updates)],
            Mode::Target => vec![("target", PhaseData::Target, self.updates)],
            Mode::Finetune => vec![
                ("pretrain", PhaseData::Source, self.updates),
                ("finetune", PhaseData::Target, self.finetune_updates),
            ],
            Mode::Joint => vec![("joint", PhaseData::Mixed, self.updates)],
            Mode::Union => vec![("union", PhaseData::Mixed, self.updates)],
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PhaseData {
    Source,
    Target,
    Mixed,
}

// ---------------------------------------------------------------------------------------------
// Log, state, summary.

/// One line of `log.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum OfflineLog {
    /// DARA's classifiers were fitted and the source rewards corrected.
    Dara {
        /// Last classifier losses `(sas, sa)`.
        final_loss: (f64, f64),
        /// Statistics of the correction.
        stats: CorrectionStats,
        /// Seconds spent fitting (`None` when the classifiers were loaded from `dara/`).
        fit_s: Option<f64>,
    },
    /// Learner statistics.
    Update {
        /// Phase name.
        phase: String,
        /// Updates done in this phase.
        step: u64,
        /// Updates done in the run.
        total: u64,
        /// The last update's metrics ([`crate::cql::CqlMetrics`], [`crate::bcq::BcqMetrics`] or
        /// [`crate::bc::BcMetrics`]).
        metrics: serde_json::Value,
        /// Updates per wall-clock second since the previous record.
        updates_per_s: f64,
    },
    /// A phase finished and its policy was exported.
    PhaseDone {
        /// Phase name.
        phase: String,
        /// Updates in the phase.
        updates: u64,
        /// The exported policy, relative to the run directory.
        policy: String,
    },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct LoopState {
    phase: usize,
    step: u64,
    total: u64,
    rng_word_pos: String,
    log_bytes: u64,
    wall_s: f64,
}

/// Fingerprints of the datasets a run was trained on (`data.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataFingerprint {
    /// Source transitions.
    pub source_len: usize,
    /// FNV-1a 64 of the source arrays.
    pub source_hash: String,
    /// Target transitions.
    pub target_len: usize,
    /// FNV-1a 64 of the target arrays.
    pub target_hash: String,
}

fn fnv(ds: &Dataset) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |x: u32| {
        for b in x.to_le_bytes() {
            h = (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3);
        }
    };
    for arr in [
        &ds.observations,
        &ds.actions,
        &ds.rewards,
        &ds.next_observations,
    ] {
        for v in arr.iter() {
            eat(v.to_bits());
        }
    }
    for t in &ds.terminals {
        eat(u32::from(*t));
    }
    format!("{h:016x}")
}

/// The outcome of [`train_offline`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OfflineSummary {
    /// Whether every phase finished (false when the call's budget ran out first).
    pub complete: bool,
    /// Updates done in the run.
    pub updates: u64,
    /// Updates done in this call.
    pub updates_this_call: u64,
    /// Updates per second in this call.
    pub updates_per_s: f64,
    /// Wall-clock seconds over all calls.
    pub wall_s: f64,
    /// The final policy directory (when complete).
    pub policy: Option<PathBuf>,
}

// ---------------------------------------------------------------------------------------------
// The learner.

enum Learner {
    Cql(Box<Cql>),
    Bcq(Box<Bcq>),
    Bc(Box<Bc>),
}

impl Learner {
    fn new(cfg: &OfflineConfig, o: usize, a: usize) -> Result<Self> {
        Ok(match cfg.algo {
            Algo::Cql => Learner::Cql(Box::new(Cql::new(cfg.cql.clone(), o, a, cfg.seed)?)),
            Algo::Bcq => Learner::Bcq(Box::new(Bcq::new(cfg.bcq.clone(), o, a, cfg.seed)?)),
            Algo::Bc => Learner::Bc(Box::new(Bc::new(cfg.bc.clone(), o, a, cfg.seed)?)),
        })
    }
    fn load(algo: Algo, dir: &Path) -> Result<Self> {
        Ok(match algo {
            Algo::Cql => Learner::Cql(Box::new(Cql::load(dir)?)),
            Algo::Bcq => Learner::Bcq(Box::new(Bcq::load(dir)?)),
            Algo::Bc => Learner::Bc(Box::new(Bc::load(dir)?)),
        })
    }
    fn update(&mut self, batch: &Batch, rng: &mut ChaCha8Rng) -> serde_json::Value {
        let v = match self {
            Learner::Cql(l) => serde_json::to_value(l.update(batch, rng)),
            Learner::Bcq(l) => serde_json::to_value(l.update(batch, rng)),
            Learner::Bc(l) => serde_json::to_value(l.update(batch)),
        };
        v.unwrap_or(serde_json::Value::Null)
    }
    fn save(&self, dir: &Path) -> Result<()> {
        match self {
            Learner::Cql(l) => l.save(dir),
            Learner::Bcq(l) => l.save(dir),
            Learner::Bc(l) => l.save(dir),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The exported policy.

fn export_policy(
    learner: &Learner,
    dir: &Path,
    cfg: &OfflineConfig,
    obs_norm: &Option<Normalizer>,
    fingerprint: &DataFingerprint,
    phase: &str,
    updates: u64,
) -> Result<()> {
    replace_dir(dir, |tmp| {
        let (o, a, cql, bcq, bc) = match learner {
            Learner::Cql(l) => {
                save_module(&l.acting_actor(), &tmp.join("actor.bpk"))?;
                (l.obs_dim(), l.act_dim(), Some(l.config.clone()), None, None)
            }
            Learner::Bcq(l) => {
                save_module(&l.acting_nets(), &tmp.join("bcq.bpk"))?;
                (l.obs_dim(), l.act_dim(), None, Some(l.config.clone()), None)
            }
            Learner::Bc(l) => {
                save_module(&l.acting_net(), &tmp.join("bc.bpk"))?;
                (l.obs_dim(), l.act_dim(), None, None, Some(l.config.clone()))
            }
        };
        let manifest = PolicyManifest {
            format: POLICY_FORMAT.into(),
            algo: cfg.algo,
            mode: cfg.mode,
            env: cfg.env.clone(),
            obs_dim: o,
            act_dim: a,
            obs_norm: obs_norm.clone(),
            cql,
            bcq,
            bc,
            updates,
            provenance: serde_json::json!({
                "phase": phase,
                "config": cfg,
                "data": fingerprint,
            }),
        };
        write_json(&tmp.join("policy.json"), &manifest)
    })
}

// ---------------------------------------------------------------------------------------------
// The loop.

fn check_dataset(name: &str, d: &Dataset, o: usize, a: usize) -> Result<()> {
    if d.is_empty() {
        return Err(AgentError::Data(format!("{name} dataset is empty")));
    }
    if (d.obs_dim, d.act_dim) != (o, a) {
        return Err(AgentError::Data(format!(
            "{name} dataset dims ({}, {}) differ from ({o}, {a})",
            d.obs_dim, d.act_dim
        )));
    }
    let n = d.len();
    if d.observations.len() != n * o
        || d.next_observations.len() != n * o
        || d.actions.len() != n * a
        || d.terminals.len() != n
    {
        return Err(AgentError::Data(format!(
            "{name} dataset arrays disagree with its {n} rewards"
        )));
    }
    Ok(())
}

fn buffer(d: &Dataset, rewards: &[f32], norm: &Option<Normalizer>) -> ReplayBuffer {
    let (o, a) = (d.obs_dim, d.act_dim);
    let mut b = ReplayBuffer::new(o, a, d.len());
    let (mut s, mut s2) = (vec![0.0; o], vec![0.0; o]);
    for (i, &r) in rewards.iter().enumerate().take(d.len()) {
        s.copy_from_slice(d.obs(i));
        s2.copy_from_slice(d.next_obs(i));
        if let Some(n) = norm {
            n.normalize(&mut s);
            n.normalize(&mut s2);
        }
        b.push(&s, &d.actions[i * a..(i + 1) * a], r, &s2, d.terminals[i]);
    }
    b
}

fn concat(mut x: Batch, y: Batch) -> Batch {
    x.len += y.len;
    x.obs.extend(y.obs);
    x.act.extend(y.act);
    x.rew.extend(y.rew);
    x.next_obs.extend(y.next_obs);
    x.done.extend(y.done);
    x
}

fn append_line(path: &Path, rec: &OfflineLog) -> Result<()> {
    let mut line = serde_json::to_string(rec).map_err(|e| {
        AgentError::Policy(PolicyError::Json {
            path: path.to_path_buf(),
            source: e,
        })
    })?;
    line.push('\n');
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .create(true)
        .open(path)
        .map_err(|e| AgentError::io(path, e))?;
    f.write_all(line.as_bytes())
        .map_err(|e| AgentError::io(path, e))
}

/// Reads every record of an offline run's `log.jsonl`, naming the line of any malformed one.
pub fn read_offline_log(path: &Path) -> Result<Vec<OfflineLog>> {
    let text = std::fs::read_to_string(path).map_err(|e| AgentError::io(path, e))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l)
                .map_err(|e| AgentError::checkpoint(path, format!("line {}: {e}", i + 1)))
        })
        .collect()
}

/// Trains `config.algo` offline as `config.mode` says, in `run_dir`, resuming from its
/// checkpoint if there is one (the stored config must then match, except the update counts,
/// and the datasets must have the same fingerprints). `source` is unused in
/// [`Mode::Target`] and `target` in [`Mode::Source`] (pass an empty dataset).
///
/// `budget` caps the updates done in this call: the run then checkpoints and returns with
/// `complete: false`; calling again continues it.
pub fn train_offline(
    run_dir: &Path,
    config: &OfflineConfig,
    source: &Dataset,
    target: &Dataset,
    budget: Option<u64>,
) -> Result<OfflineSummary> {
    config.validate()?;
    let (o, a) = match config.mode {
        Mode::Target => (target.obs_dim, target.act_dim),
        _ => (source.obs_dim, source.act_dim),
    };
    let uses_source = config.mode != Mode::Target;
    let uses_target = config.mode != Mode::Source;
    if uses_source {
        check_dataset("source", source, o, a)?;
    }
    if uses_target {
        check_dataset("target", target, o, a)?;
    }
    if o == 0 || a == 0 {
        return Err(AgentError::Data(format!(
            "dataset dims ({o}, {a}) must be positive"
        )));
    }
    std::fs::create_dir_all(run_dir).map_err(|e| AgentError::io(run_dir, e))?;
    let cfg_path = run_dir.join("config.json");
    let data_path = run_dir.join("data.json");
    let log_path = run_dir.join("log.jsonl");
    let ckpt = run_dir.join("checkpoint");
    let fingerprint = DataFingerprint {
        source_len: if uses_source { source.len() } else { 0 },
        source_hash: if uses_source {
            fnv(source)
        } else {
            String::new()
        },
        target_len: if uses_target { target.len() } else { 0 },
        target_hash: if uses_target {
            fnv(target)
        } else {
            String::new()
        },
    };

    // Resume or fresh start.
    let existing = [ckpt.clone(), replaced_dir(&ckpt)]
        .into_iter()
        .find(|d| d.join("loop.json").is_file());
    if existing.is_some() || cfg_path.is_file() {
        let stored: OfflineConfig = read_json(&cfg_path)?;
        if !stored.same_run(config) {
            return Err(AgentError::checkpoint(
                &cfg_path,
                "run directory holds a different run (config differs in more than the update \
                 counts); use a new run directory",
            ));
        }
        if data_path.is_file() {
            let fp: DataFingerprint = read_json(&data_path)?;
            if fp != fingerprint {
                return Err(AgentError::checkpoint(
                    &data_path,
                    format!("run was trained on other datasets ({fp:?}, now {fingerprint:?})"),
                ));
            }
        }
    }
    let (mut learner, mut state) = match &existing {
        Some(dir) => {
            let state: LoopState = read_json(&dir.join("loop.json"))?;
            let learner = Learner::load(config.algo, &dir.join("learner"))?;
            let f = std::fs::OpenOptions::new()
                .write(true)
                .open(&log_path)
                .map_err(|e| AgentError::io(&log_path, e))?;
            f.set_len(state.log_bytes)
                .map_err(|e| AgentError::io(&log_path, e))?;
            tracing::info!(phase = state.phase, step = state.step, dir = %dir.display(), "resuming offline run");
            (learner, state)
        }
        None => {
            std::fs::write(&log_path, b"").map_err(|e| AgentError::io(&log_path, e))?;
            let state = LoopState {
                phase: 0,
                step: 0,
                total: 0,
                rng_word_pos: "0".into(),
                log_bytes: 0,
                wall_s: 0.0,
            };
            (Learner::new(config, o, a)?, state)
        }
    };
    write_json(&cfg_path, config)?;
    write_json(&data_path, &fingerprint)?;

    // Observation standardization over the datasets in use.
    let obs_norm = if config.normalize_obs {
        let mut all = Vec::new();
        if uses_source {
            all.extend_from_slice(&source.observations);
        }
        if uses_target {
            all.extend_from_slice(&target.observations);
        }
        Some(Normalizer::fit(&all, o).map_err(|e| AgentError::Data(e.to_string()))?)
    } else {
        None
    };

    // DARA: fit once (kept in dara/), then correct the source rewards.
    let mut source_rewards = source.rewards.clone();
    if config.mode == Mode::Joint {
        let dara_dir = run_dir.join("dara");
        let (classifiers, loss, fit_s) = if dara_dir.join("dara.json").is_file() {
            let (c, st) = DomainClassifiers::load(&dara_dir)?;
            (c, st.final_loss, None)
        } else {
            let t = Instant::now();
            let (c, loss) = train_classifiers(source, target, &config.dara, config.seed)?;
            replace_dir(&dara_dir, |tmp| c.save(tmp, &config.dara, loss))?;
            (c, loss, Some(t.elapsed().as_secs_f64()))
        };
        let (r, stats) = classifiers.correct_rewards(source, target, &config.dara)?;
        if existing.is_none() {
            append_line(
                &log_path,
                &OfflineLog::Dara {
                    final_loss: loss,
                    stats,
                    fit_s,
                },
            )?;
        }
        tracing::info!(
            delta_mean = stats.delta_mean,
            clipped = stats.clipped_fraction,
            "DARA correction"
        );
        source_rewards = r;
    }
    let src_buf = uses_source.then(|| buffer(source, &source_rewards, &obs_norm));
    let tgt_buf = uses_target.then(|| buffer(target, &target.rewards, &obs_norm));

    let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ 0x0FF1_14E0_0FF1_14E0);
    let pos: u128 = state.rng_word_pos.parse().map_err(|_| {
        AgentError::checkpoint(&ckpt.join("loop.json"), "rng_word_pos is not a u128")
    })?;
    rng.set_word_pos(pos);

    let phases = config.phases();
    let b = config.batch_size();
    let n_tgt =
        ((b as f64 * config.target_fraction).round() as usize).clamp(1, b.saturating_sub(1).max(1));
    let t_call = Instant::now();
    let wall_before = state.wall_s;
    let start_total = state.total;
    let mut done_this_call = 0u64;
    let (mut t_rec, mut rec_total) = (Instant::now(), state.total);
    let empty = ReplayBuffer::new(o, a, 1);

    let checkpoint = |learner: &Learner, state: &mut LoopState, rng: &ChaCha8Rng| -> Result<()> {
        state.log_bytes = std::fs::metadata(&log_path)
            .map_err(|e| AgentError::io(&log_path, e))?
            .len();
        state.rng_word_pos = rng.get_word_pos().to_string();
        state.wall_s = wall_before + t_call.elapsed().as_secs_f64();
        replace_dir(&ckpt, |tmp| {
            learner.save(&tmp.join("learner"))?;
            write_json(&tmp.join("loop.json"), state)
        })
    };

    while state.phase < phases.len() {
        let (name, data, total_updates) = phases[state.phase];
        while state.step < total_updates {
            if budget.is_some_and(|bud| done_this_call >= bud) {
                checkpoint(&learner, &mut state, &rng)?;
                let secs = t_call.elapsed().as_secs_f64();
                return Ok(OfflineSummary {
                    complete: false,
                    updates: state.total,
                    updates_this_call: done_this_call,
                    updates_per_s: done_this_call as f64 / secs.max(1e-9),
                    wall_s: wall_before + secs,
                    policy: None,
                });
            }
            let src = src_buf.as_ref().unwrap_or(&empty);
            let tgt = tgt_buf.as_ref().unwrap_or(&empty);
            let batch = match data {
                PhaseData::Source => src.sample(b, &mut rng),
                PhaseData::Target => tgt.sample(b, &mut rng),
                PhaseData::Mixed => {
                    concat(src.sample(b - n_tgt, &mut rng), tgt.sample(n_tgt, &mut rng))
                }
            };
            let metrics = learner.update(&batch, &mut rng);
            state.step += 1;
            state.total += 1;
            done_this_call += 1;
            if state.step % config.log_every == 0 || state.step == total_updates {
                let ups =
                    (state.total - rec_total) as f64 / t_rec.elapsed().as_secs_f64().max(1e-9);
                append_line(
                    &log_path,
                    &OfflineLog::Update {
                        phase: name.into(),
                        step: state.step,
                        total: state.total,
                        metrics,
                        updates_per_s: ups,
                    },
                )?;
                (t_rec, rec_total) = (Instant::now(), state.total);
            }
            if state.step % config.checkpoint_every == 0 && state.step < total_updates {
                checkpoint(&learner, &mut state, &rng)?;
            }
        }
        let rel = format!("policy-{name}");
        export_policy(
            &learner,
            &run_dir.join(&rel),
            config,
            &obs_norm,
            &fingerprint,
            name,
            state.total,
        )?;
        append_line(
            &log_path,
            &OfflineLog::PhaseDone {
                phase: name.into(),
                updates: total_updates,
                policy: rel,
            },
        )?;
        state.phase += 1;
        state.step = 0;
        checkpoint(&learner, &mut state, &rng)?;
    }
    let policy = run_dir.join("policy");
    export_policy(
        &learner,
        &policy,
        config,
        &obs_norm,
        &fingerprint,
        "final",
        state.total,
    )?;
    let secs = t_call.elapsed().as_secs_f64();
    let summary = OfflineSummary {
        complete: true,
        updates: state.total,
        updates_this_call: state.total - start_total,
        updates_per_s: done_this_call as f64 / secs.max(1e-9),
        wall_s: wall_before + secs,
        policy: Some(policy),
    };
    write_json(&run_dir.join("summary.json"), &summary)?;
    Ok(summary)
}
