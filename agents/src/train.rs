//! The online SAC training loop in a source environment, with a run directory that makes it
//! resumable and inspectable.
//!
//! # Run directory
//! - `config.json`: the [`TrainConfig`].
//! - `log.jsonl`: one [`LogRecord`] per line (episodes, periodic evaluations, update stats).
//! - `checkpoint/`: the latest checkpoint, replaced atomically (written to `.checkpoint.tmp/`,
//!   then renamed; the previous one is kept as `checkpoint.old/` until the rename is done).
//!   Holds the SAC learner ([`Sac::save`]: actor, critics, targets, both Adam states,
//!   temperature and its Adam state), `loop.json` (env step, episode count, RNG position, log
//!   length) and, with `save_replay`, `replay.bin` (the whole replay buffer).
//! - `snapshots/actor-<step>.bpk`: the actor at every evaluation, for picking the medium and
//!   expert policies afterwards.
//! - `curve.png`: the learning curve (episode returns and evaluation means).
//!
//! # What resume restores
//! Everything above, so no finished env step is redone: learner weights, targets, optimizer
//! moments, temperature, the RNG stream and (with `save_replay`) the replay buffer. Lines of
//! `log.jsonl` written after the checkpoint are cut off. The episode that was running when the
//! checkpoint was taken is not restored: training resumes with a fresh episode (its seed
//! derived from the episode count). Without `save_replay` the buffer starts empty and
//! updates wait until it holds one batch.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::prelude::*;
use offdyn_envs::{Env, EnvModel, variant};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use offdyn_planner::policy::PolicyError;

use crate::error::{AgentError, Result};
use crate::eval::{EvalStats, evaluate};
use crate::io::{read_json, replace_dir, replaced_dir, write_json};
use crate::nets::tensor2;
use crate::plot::{CurvePoint, plot_learning_curve};
use crate::replay::ReplayBuffer;
use crate::sac::{Sac, SacConfig, UpdateMetrics};

/// First seed of the fixed evaluation episodes used during training (the same for every
/// evaluation, so evaluations are comparable along the run).
pub const TRAIN_EVAL_SEED: u64 = 10_000;

/// Settings of one training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Environment variant name (normally a source env: `hopper`, `walker2d`, `halfcheetah`).
    pub env: String,
    /// Total environment steps.
    pub total_steps: u64,
    /// Seed of weights, exploration, minibatches and episode resets.
    pub seed: u64,
    /// Evaluate (and snapshot the actor) every this many env steps.
    pub eval_every: u64,
    /// Deterministic episodes per evaluation.
    pub eval_episodes: usize,
    /// Write a checkpoint every this many env steps (and at the end).
    pub checkpoint_every: u64,
    /// Whether checkpoints include the replay buffer.
    pub save_replay: bool,
    /// SAC hyperparameters.
    pub sac: SacConfig,
}

impl TrainConfig {
    /// Defaults for `env` with `total_steps` and `seed`.
    pub fn new(env: &str, total_steps: u64, seed: u64) -> Self {
        Self {
            env: env.to_string(),
            total_steps,
            seed,
            eval_every: 10_000,
            eval_episodes: 5,
            checkpoint_every: 10_000,
            save_replay: true,
            sac: SacConfig::default(),
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        self.sac.validate()?;
        let bad = |field, value: u64| {
            Err(AgentError::Policy(PolicyError::Config {
                field,
                value: value.to_string(),
                why: "at least 1",
            }))
        };
        if self.total_steps == 0 {
            return bad("total_steps", 0);
        }
        if self.eval_every == 0 {
            return bad("eval_every", 0);
        }
        if self.eval_episodes == 0 {
            return bad("eval_episodes", 0);
        }
        if self.checkpoint_every == 0 {
            return bad("checkpoint_every", 0);
        }
        Ok(())
    }

    /// Whether `other` describes the same run (only `total_steps` may differ).
    fn same_run(&self, other: &TrainConfig) -> bool {
        let mut a = self.clone();
        a.total_steps = other.total_steps;
        a == *other
    }
}

/// One line of `log.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum LogRecord {
    /// A finished training episode (stochastic actions).
    Episode {
        /// Env steps done when it ended.
        step: u64,
        /// Episode index.
        episode: u64,
        /// Undiscounted return.
        #[serde(rename = "return")]
        ret: f64,
        /// Length in steps.
        length: usize,
    },
    /// A periodic deterministic evaluation.
    Eval {
        /// Env steps done.
        step: u64,
        /// The statistics.
        stats: EvalStats,
        /// The actor snapshot, relative to the run directory.
        snapshot: String,
    },
    /// Learner statistics, every 1000 steps.
    Update {
        /// Env steps done.
        step: u64,
        /// The last update's metrics.
        metrics: UpdateMetrics,
        /// Env steps per wall-clock second since the previous record (updates included).
        steps_per_s: f64,
    },
}

/// Loop state stored with each checkpoint (`loop.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct LoopState {
    step: u64,
    episodes: u64,
    /// ChaCha8 word position, as a decimal string (u128).
    rng_word_pos: String,
    /// Length of `log.jsonl` in bytes when the checkpoint was taken.
    log_bytes: u64,
    /// Wall-clock seconds spent training so far (all sessions).
    wall_s: f64,
}

/// What the loop reports to its caller (for a progress bar).
#[derive(Debug, Clone, PartialEq)]
pub struct Progress {
    /// Env steps done.
    pub step: u64,
    /// Env steps in total.
    pub total: u64,
    /// Return of the last finished training episode.
    pub last_return: Option<f64>,
    /// Mean return of the last evaluation.
    pub last_eval: Option<f64>,
}

/// The outcome of [`train`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainSummary {
    /// Env steps done (equals the config's total).
    pub steps: u64,
    /// Env steps done in this call (the rest came from a checkpoint).
    pub steps_this_call: u64,
    /// Training episodes finished.
    pub episodes: u64,
    /// Env steps per second in this call, updates included.
    pub steps_per_s: f64,
    /// The last evaluation, if any.
    pub last_eval: Option<EvalStats>,
    /// Wall-clock seconds over all sessions of the run.
    pub wall_s: f64,
}

/// Seed of training episode `episode` of a run seeded `seed` (SplitMix64 of the pair).
pub fn episode_seed(seed: u64, episode: u64) -> u64 {
    let mut z = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(episode.wrapping_add(1).wrapping_mul(0xBF58_476D_1CE4_E5B9));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The loop's random stream (exploration, minibatches, policy noise); distinct from the
/// weight-initialisation stream of [`Sac::new`].
fn loop_rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed ^ 0x5AC0_5AC0_5AC0_5AC0)
}

/// Paths inside a run directory.
#[derive(Debug, Clone)]
pub struct RunDir {
    /// The directory.
    pub root: PathBuf,
}

impl RunDir {
    /// Wraps `root`.
    pub fn new(root: &Path) -> Self {
        Self {
            root: root.to_path_buf(),
        }
    }
    /// `config.json`.
    pub fn config(&self) -> PathBuf {
        self.root.join("config.json")
    }
    /// `log.jsonl`.
    pub fn log(&self) -> PathBuf {
        self.root.join("log.jsonl")
    }
    /// `checkpoint/`.
    pub fn checkpoint(&self) -> PathBuf {
        self.root.join("checkpoint")
    }
    /// `snapshots/`.
    pub fn snapshots(&self) -> PathBuf {
        self.root.join("snapshots")
    }
    /// `curve.png`.
    pub fn curve(&self) -> PathBuf {
        self.root.join("curve.png")
    }
    /// `summary.json`.
    pub fn summary(&self) -> PathBuf {
        self.root.join("summary.json")
    }
    /// The checkpoint to resume from: `checkpoint/`, or `checkpoint.old/` if a crash hit the
    /// swap between them.
    pub fn existing_checkpoint(&self) -> Option<PathBuf> {
        let cur = self.checkpoint();
        let old = replaced_dir(&cur);
        if cur.join("loop.json").is_file() {
            Some(cur)
        } else if old.join("loop.json").is_file() {
            Some(old)
        } else {
            None
        }
    }
}

/// Reads every record of a run's `log.jsonl`, naming the line of any malformed one.
pub fn read_log(path: &Path) -> Result<Vec<LogRecord>> {
    let text = std::fs::read_to_string(path).map_err(|e| AgentError::io(path, e))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).map_err(|e| {
                AgentError::Policy(PolicyError::Checkpoint {
                    path: path.to_path_buf(),
                    why: format!("line {}: {e}", i + 1),
                })
            })
        })
        .collect()
}

fn curve_points(records: &[LogRecord]) -> (Vec<CurvePoint>, Vec<CurvePoint>) {
    let mut episodes = Vec::new();
    let mut evals = Vec::new();
    for r in records {
        match r {
            LogRecord::Episode { step, ret, .. } => episodes.push((*step as f64, *ret)),
            LogRecord::Eval { step, stats, .. } => evals.push((*step as f64, stats.return_mean)),
            LogRecord::Update { .. } => {}
        }
    }
    (episodes, evals)
}

/// Redraws `curve.png` from `log.jsonl`.
pub fn redraw_curve(run: &RunDir, title: &str) -> Result<()> {
    let records = read_log(&run.log())?;
    let (episodes, evals) = curve_points(&records);
    plot_learning_curve(&run.curve(), title, &episodes, &evals)
}

/// Trains SAC as `config` says in the run directory `run_dir`, resuming from its checkpoint
/// if there is one (the stored config must then match, except `total_steps`).
/// `on_progress` is called after every env step.
pub fn train(
    run_dir: &Path,
    config: &TrainConfig,
    on_progress: &mut dyn FnMut(&Progress),
) -> Result<TrainSummary> {
    config.validate()?;
    let run = RunDir::new(run_dir);
    std::fs::create_dir_all(run.snapshots()).map_err(|e| AgentError::io(&run.snapshots(), e))?;
    let v = variant(&config.env).map_err(|e| AgentError::Env(e.to_string()))?;
    let model = Arc::new(EnvModel::new(&v).map_err(|e| AgentError::Env(e.to_string()))?);
    let (obs_dim, act_dim) = (v.kind.obs_dim(), v.kind.act_dim());

    // Fresh start or resume.
    let resume_from = run.existing_checkpoint();
    let (mut sac, mut buffer, mut rng, mut state) = match &resume_from {
        Some(dir) => {
            let stored: TrainConfig = read_json(&run.config())?;
            if !stored.same_run(config) {
                return Err(AgentError::checkpoint(
                    &run.config(),
                    "run directory holds a different run (config differs in more than \
                     total_steps); use a new --run-dir",
                ));
            }
            let state: LoopState = read_json(&dir.join("loop.json"))?;
            let sac = Sac::load(dir)?;
            let buffer = if config.save_replay && dir.join("replay.bin").is_file() {
                ReplayBuffer::load(&dir.join("replay.bin"), obs_dim, act_dim)?
            } else {
                ReplayBuffer::new(obs_dim, act_dim, config.sac.buffer_capacity)
            };
            let pos: u128 = state.rng_word_pos.parse().map_err(|_| {
                AgentError::checkpoint(&dir.join("loop.json"), "rng_word_pos is not a u128")
            })?;
            let mut rng = loop_rng(config.seed);
            rng.set_word_pos(pos);
            truncate_log(&run.log(), state.log_bytes)?;
            tracing::info!(step = state.step, dir = %dir.display(), "resuming");
            (sac, buffer, rng, state)
        }
        None => {
            let sac = Sac::new(config.sac.clone(), obs_dim, act_dim, config.seed)?;
            let buffer = ReplayBuffer::new(obs_dim, act_dim, config.sac.buffer_capacity);
            let rng = loop_rng(config.seed);
            std::fs::write(run.log(), b"").map_err(|e| AgentError::io(&run.log(), e))?;
            let state = LoopState {
                step: 0,
                episodes: 0,
                rng_word_pos: "0".into(),
                log_bytes: 0,
                wall_s: 0.0,
            };
            (sac, buffer, rng, state)
        }
    };
    write_json(&run.config(), config)?;

    let mut log = std::fs::OpenOptions::new()
        .append(true)
        .create(true)
        .open(run.log())
        .map_err(|e| AgentError::io(&run.log(), e))?;
    let log_path = run.log();
    let write_log = |log: &mut std::fs::File, rec: &LogRecord| -> Result<()> {
        let mut line = serde_json::to_string(rec).map_err(|e| {
            AgentError::Policy(PolicyError::Json {
                path: log_path.clone(),
                source: e,
            })
        })?;
        line.push('\n');
        log.write_all(line.as_bytes())
            .map_err(|e| AgentError::io(&log_path, e))
    };

    let plain = Device::flex();
    let eval_seeds: Vec<u64> = (0..config.eval_episodes as u64)
        .map(|i| TRAIN_EVAL_SEED + i)
        .collect();
    let mut env = Env::new(Arc::clone(&model));
    let mut obs: Option<Vec<f64>> = None;
    let (mut ep_ret, mut ep_len) = (0.0, 0usize);
    let mut progress = Progress {
        step: state.step,
        total: config.total_steps,
        last_return: None,
        last_eval: None,
    };
    let mut last_eval: Option<EvalStats> = None;
    let mut last_metrics: Option<UpdateMetrics> = None;
    let start_step = state.step;
    let t_call = Instant::now();
    let mut t_rec = Instant::now();
    let mut step_rec = state.step;
    let wall_before = state.wall_s;

    while state.step < config.total_steps {
        let o = match &obs {
            Some(o) => o.clone(),
            None => {
                ep_ret = 0.0;
                ep_len = 0;
                env.reset(episode_seed(config.seed, state.episodes))
            }
        };
        let action: Vec<f32> = if state.step < config.sac.warmup_steps {
            (0..act_dim)
                .map(|_| rng.random_range(-1.0f32..1.0))
                .collect()
        } else {
            let actor = sac.actor.valid();
            let x = tensor2(o.iter().map(|&v| v as f32).collect(), 1, obs_dim, &plain);
            let noise: Vec<f32> = (0..act_dim)
                .map(|_| StandardNormal.sample(&mut rng))
                .collect();
            let s = actor.sample(x, tensor2(noise, 1, act_dim, &plain));
            s.action.into_data().iter::<f32>().collect()
        };
        let a64: Vec<f64> = action.iter().map(|&x| f64::from(x)).collect();
        let r = env.step(&a64).map_err(|e| AgentError::Env(e.to_string()))?;
        let o32: Vec<f32> = o.iter().map(|&v| v as f32).collect();
        let n32: Vec<f32> = r.obs.iter().map(|&v| v as f32).collect();
        buffer.push(&o32, &action, r.reward as f32, &n32, r.terminated);
        ep_ret += r.reward;
        ep_len += 1;
        state.step += 1;
        if r.terminated || r.truncated {
            write_log(
                &mut log,
                &LogRecord::Episode {
                    step: state.step,
                    episode: state.episodes,
                    ret: ep_ret,
                    length: ep_len,
                },
            )?;
            progress.last_return = Some(ep_ret);
            state.episodes += 1;
            obs = None;
        } else {
            obs = Some(r.obs);
        }

        if state.step >= config.sac.warmup_steps && buffer.len() >= config.sac.batch_size {
            for _ in 0..config.sac.updates_per_step {
                let batch = buffer.sample(config.sac.batch_size, &mut rng);
                last_metrics = Some(sac.update(&batch, &mut rng));
            }
        }

        if state.step % 1000 == 0
            && let Some(m) = last_metrics
        {
            let sps = (state.step - step_rec) as f64 / t_rec.elapsed().as_secs_f64().max(1e-9);
            write_log(
                &mut log,
                &LogRecord::Update {
                    step: state.step,
                    metrics: m,
                    steps_per_s: sps,
                },
            )?;
            t_rec = Instant::now();
            step_rec = state.step;
        }

        if state.step % config.eval_every == 0 || state.step == config.total_steps {
            let actor = sac.acting_actor();
            let stats = evaluate(&actor, &model, &eval_seeds, 1)?;
            let rel = format!("snapshots/actor-{:09}.bpk", state.step);
            let snap = run.root.join(&rel);
            save_actor_atomic(&actor, &snap)?;
            tracing::info!(
                step = state.step,
                ret = stats.return_mean,
                score = stats.normalized_mean,
                "evaluation"
            );
            progress.last_eval = Some(stats.return_mean);
            write_log(
                &mut log,
                &LogRecord::Eval {
                    step: state.step,
                    stats: stats.clone(),
                    snapshot: rel,
                },
            )?;
            last_eval = Some(stats);
            if let Err(e) = redraw_curve(&run, &format!("SAC {}", config.env)) {
                tracing::warn!(error = %e, "learning curve not drawn");
            }
        }

        if state.step % config.checkpoint_every == 0 || state.step == config.total_steps {
            log.flush().map_err(|e| AgentError::io(&run.log(), e))?;
            state.log_bytes = std::fs::metadata(run.log())
                .map_err(|e| AgentError::io(&run.log(), e))?
                .len();
            state.rng_word_pos = rng.get_word_pos().to_string();
            state.wall_s = wall_before + t_call.elapsed().as_secs_f64();
            write_checkpoint(&run, &sac, config.save_replay.then_some(&buffer), &state)?;
        }
        progress.step = state.step;
        on_progress(&progress);
    }
    let secs = t_call.elapsed().as_secs_f64();
    let summary = TrainSummary {
        steps: state.step,
        steps_this_call: state.step - start_step,
        episodes: state.episodes,
        steps_per_s: (state.step - start_step) as f64 / secs.max(1e-9),
        last_eval,
        wall_s: wall_before + secs,
    };
    write_json(&run.summary(), &summary)?;
    Ok(summary)
}

/// Saves a plain-device actor record to `path` through a temporary file.
pub fn save_actor_atomic(actor: &crate::nets::Actor, path: &Path) -> Result<()> {
    let bytes = actor
        .clone()
        .into_record()
        .into_bytes()
        .map_err(|e| AgentError::checkpoint(path, e.to_string()))?;
    crate::io::write_atomic(path, &bytes[..])
}

fn truncate_log(path: &Path, len: u64) -> Result<()> {
    let f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
        .map_err(|e| AgentError::io(path, e))?;
    f.set_len(len).map_err(|e| AgentError::io(path, e))
}

fn write_checkpoint(
    run: &RunDir,
    sac: &Sac,
    buffer: Option<&ReplayBuffer>,
    state: &LoopState,
) -> Result<()> {
    replace_dir(&run.checkpoint(), |tmp| {
        sac.save(tmp)?;
        if let Some(b) = buffer {
            b.save(&tmp.join("replay.bin"))?;
        }
        write_json(&tmp.join("loop.json"), state)
    })
}
