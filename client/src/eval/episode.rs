//! The episodes: each one a tokio task that steps its env and asks the service for a plan at every
//! step, and its record.

use std::sync::Arc;
use std::sync::atomic::AtomicUsize;
use std::sync::atomic::Ordering;
use std::time::Duration;
use std::time::Instant;

use offdyn_envs::Env;
use offdyn_envs::EnvKind;
use offdyn_envs::EnvModel;
use offdyn_envs::normalized_score;
use serde::Deserialize;
use serde::Serialize;

use super::config::{EvalConfig, MAX_EPISODES_PER_SEED, Prepared};
use crate::grpc::FailoverSession;
use crate::grpc::Overrides;
use crate::grpc::PlanInput;
use crate::grpc::Pool;
use crate::grpc::SessionStats;
use crate::stats::Latency;

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeStatus {
    /// Ran to termination, the time limit or `max_steps`.
    Ok,
    /// Stopped early: a plan failed after every retry, or the env refused an action.
    Failed,
}

/// One episode, as written to `episodes.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// Index in the run (seed-major).
    pub index: usize,
    /// The seed it belongs to.
    pub seed: u64,
    /// Episode number within the seed.
    pub episode: usize,
    /// Seed of `Env::reset`.
    pub reset_seed: u64,
    /// Env variant.
    pub env: String,
    /// Model name.
    pub model: String,
    /// How it ended.
    pub status: EpisodeStatus,
    /// Why it failed.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub error: Option<String>,
    /// Sum of rewards (up to the failure, for a failed episode).
    #[serde(rename = "return")]
    pub episode_return: f64,
    /// D4RL normalized score of the return.
    pub normalized_score: f64,
    /// Env steps taken.
    pub length: usize,
    /// The robot fell (Hopper, Walker2d).
    pub terminated: bool,
    /// The env's 1000-step limit was reached.
    pub truncated: bool,
    /// Successful plans.
    pub plans: u64,
    /// Retried plan attempts.
    pub retries: u64,
    /// Moves to another server.
    pub failovers: u64,
    /// Servers that answered its plans.
    pub servers: Vec<String>,
    /// Mean server batch size of its plans.
    pub mean_batch_size: f64,
    /// Median client-observed plan latency (ms).
    pub plan_latency_p50_ms: f64,
    /// Wall-clock time of the episode (s).
    pub wall_s: f64,
}

/// Identity of one episode to run.
#[derive(Debug, Clone, Copy)]
pub(super) struct EpisodeSpec {
    pub(super) index: usize,
    pub(super) seed: u64,
    pub(super) episode: usize,
}

impl EpisodeSpec {
    pub(super) fn reset_seed(&self) -> u64 {
        self.seed
            .wrapping_mul(MAX_EPISODES_PER_SEED as u64)
            .wrapping_add(self.episode as u64)
    }
}

/// The raw result of running every episode.
#[derive(Debug, Clone)]
pub struct EvalOutcome {
    /// Episodes in index order.
    pub episodes: Vec<EpisodeRecord>,
    /// Client-observed latency of every successful plan (microseconds).
    pub latencies_us: Vec<u64>,
    /// Sum of server batch sizes over all plans.
    pub batch_size_sum: u64,
    /// Wall-clock time of the whole run.
    pub wall: Duration,
}

impl EvalOutcome {
    /// Plans and env steps of all episodes, their rates over the run's wall-clock time, and
    /// the mean server batch size.
    pub fn throughput(&self) -> Throughput {
        let plans: u64 = self.episodes.iter().map(|e| e.plans).sum();
        let env_steps: u64 = self.episodes.iter().map(|e| e.length as u64).sum();
        let wall = self.wall.as_secs_f64().max(1e-9);
        Throughput {
            plans,
            env_steps,
            plans_per_s: plans as f64 / wall,
            env_steps_per_s: env_steps as f64 / wall,
            mean_batch_size: mean_batch_size(self.batch_size_sum, plans),
        }
    }
}

/// Mean server batch size of `plans` plans whose batch sizes sum to `batch_size_sum` (0 when
/// there were none).
pub(super) fn mean_batch_size(batch_size_sum: u64, plans: u64) -> f64 {
    if plans > 0 {
        batch_size_sum as f64 / plans as f64
    } else {
        0.0
    }
}

/// Run every episode of `config`, at most `config.concurrency` at once, calling `on_episode`
/// as each finishes (in finishing order).
pub async fn run_episodes(
    pool: &Pool,
    prepared: &Prepared,
    config: &EvalConfig,
    mut on_episode: impl FnMut(&EpisodeRecord),
) -> EvalOutcome {
    let started = Instant::now();
    let specs: Arc<Vec<EpisodeSpec>> = Arc::new(
        config
            .seeds
            .iter()
            .flat_map(|&seed| (0..config.episodes_per_seed).map(move |episode| (seed, episode)))
            .enumerate()
            .map(|(index, (seed, episode))| EpisodeSpec {
                index,
                seed,
                episode,
            })
            .collect(),
    );
    let next = Arc::new(AtomicUsize::new(0));
    let config = Arc::new(config.clone());
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<(EpisodeRecord, SessionStats)>();
    let workers = config.concurrency.min(specs.len());
    for _ in 0..workers {
        let (specs, next, config, tx, pool) = (
            Arc::clone(&specs),
            Arc::clone(&next),
            Arc::clone(&config),
            tx.clone(),
            pool.clone(),
        );
        let (env_model, kind) = (Arc::clone(&prepared.env_model), prepared.variant.kind);
        tokio::spawn(async move {
            loop {
                let i = next.fetch_add(1, Ordering::SeqCst);
                let Some(&spec) = specs.get(i) else { break };
                let result = run_episode(&pool, Arc::clone(&env_model), kind, spec, &config).await;
                if tx.send(result).is_err() {
                    break;
                }
            }
        });
    }
    drop(tx);
    let mut episodes = Vec::with_capacity(specs.len());
    let mut latencies_us = Vec::new();
    let mut batch_size_sum = 0;
    while let Some((record, stats)) = rx.recv().await {
        on_episode(&record);
        latencies_us.extend(stats.latencies_us);
        batch_size_sum += stats.batch_size_sum;
        episodes.push(record);
    }
    episodes.sort_by_key(|e| e.index);
    EvalOutcome {
        episodes,
        latencies_us,
        batch_size_sum,
        wall: started.elapsed(),
    }
}

/// What a run of env steps on the blocking pool reports back.
struct Chunk {
    reward: f64,
    steps: usize,
    terminated: bool,
    truncated: bool,
    obs: Vec<f64>,
    error: Option<String>,
}

async fn run_episode(
    pool: &Pool,
    env_model: Arc<EnvModel>,
    kind: EnvKind,
    spec: EpisodeSpec,
    config: &EvalConfig,
) -> (EpisodeRecord, SessionStats) {
    let started = Instant::now();
    let reset_seed = spec.reset_seed();
    let mut session = FailoverSession::new(pool.clone(), spec.index, config.retry);
    let (mut ret, mut steps, mut terminated, mut truncated) = (0.0, 0usize, false, false);
    let mut error = None;
    // Actions executed from the previous plan: how far a warm start shifts it.
    let mut executed = 1usize;

    let reset = tokio::task::spawn_blocking(move || {
        let mut env = Env::new(env_model);
        let obs = env.reset(reset_seed);
        (env, obs)
    })
    .await;
    let (mut env, mut obs) = match reset {
        Ok(v) => (Some(v.0), v.1),
        Err(e) => {
            error = Some(format!("env reset failed: {e}"));
            (None, Vec::new())
        }
    };

    while let Some(mut e) = env.take() {
        if steps >= config.max_steps || terminated || truncated {
            break;
        }
        let overrides = Overrides {
            seed: config.overrides.seed.or(Some(
                reset_seed
                    .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                    .wrapping_add(steps as u64),
            )),
            warm_start_shift: config.overrides.warm_start_steps.map(|_| executed as u32),
            ..config.overrides
        };
        let input = PlanInput {
            model: config.model.clone(),
            state: obs.iter().map(|&x| x as f32).collect(),
            context: config.context,
            overrides,
        };
        let plan = match session.plan(&input).await {
            Ok(p) => p,
            Err(err) => {
                error = Some(format!(
                    "step {steps}: plan failed after {} retries: {err}",
                    session.stats.retries
                ));
                break;
            }
        };
        let budget = config.max_steps - steps;
        let actions: Vec<Vec<f64>> = plan
            .actions(config.actions_per_plan)
            .into_iter()
            .take(budget)
            .map(|a| a.into_iter().map(f64::from).collect())
            .collect();
        let stepped = tokio::task::spawn_blocking(move || {
            let mut c = Chunk {
                reward: 0.0,
                steps: 0,
                terminated: false,
                truncated: false,
                obs: Vec::new(),
                error: None,
            };
            for a in &actions {
                match e.step(a) {
                    Ok(s) => {
                        c.reward += s.reward;
                        c.steps += 1;
                        c.obs = s.obs;
                        c.terminated = s.terminated;
                        c.truncated = s.truncated;
                        if s.terminated || s.truncated {
                            break;
                        }
                    }
                    Err(err) => {
                        c.error = Some(format!("the env refused the planned action: {err}"));
                        break;
                    }
                }
            }
            (e, c)
        })
        .await;
        match stepped {
            Err(err) => {
                error = Some(format!("step {steps}: env step task failed: {err}"));
                break;
            }
            Ok((e, c)) => {
                ret += c.reward;
                steps += c.steps;
                executed = c.steps.max(1);
                terminated = c.terminated;
                truncated = c.truncated;
                if !c.obs.is_empty() {
                    obs = c.obs;
                }
                if let Some(msg) = c.error {
                    error = Some(format!("step {steps}: {msg}"));
                    break;
                }
                env = Some(e);
            }
        }
    }

    let stats = std::mem::take(&mut session.stats);
    let record = EpisodeRecord {
        index: spec.index,
        seed: spec.seed,
        episode: spec.episode,
        reset_seed,
        env: config.env.clone(),
        model: config.model.clone(),
        status: if error.is_some() {
            EpisodeStatus::Failed
        } else {
            EpisodeStatus::Ok
        },
        error,
        episode_return: ret,
        normalized_score: normalized_score(kind, ret),
        length: steps,
        terminated,
        truncated,
        plans: stats.plans,
        retries: stats.retries,
        failovers: stats.failovers,
        servers: session.servers_used(),
        mean_batch_size: mean_batch_size(stats.batch_size_sum, stats.plans),
        plan_latency_p50_ms: Latency::of_micros(&stats.latencies_us).p50_ms,
        wall_s: started.elapsed().as_secs_f64(),
    };
    (record, stats)
}

/// Speed of the run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Throughput {
    /// Successful plans, all episodes.
    pub plans: u64,
    /// Env steps, all episodes.
    pub env_steps: u64,
    /// Plans per second of wall-clock time.
    pub plans_per_s: f64,
    /// Env steps per second of wall-clock time.
    pub env_steps_per_s: f64,
    /// Mean server batch size of the plans.
    pub mean_batch_size: f64,
}
