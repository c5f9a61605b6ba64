//! Closed-loop evaluation: many episodes of one env variant, each driven step by step through
//! the planning service over its own `PlanStream`, so that the server batches them.
//!
//! Every episode is a tokio task; MuJoCo stepping runs on tokio's blocking pool
//! (`spawn_blocking`), never on the async workers. Episode `e` of seed `s` resets its env with
//! seed `s * 1_000_000 + e` and, unless a noise seed is given, asks for plan noise seeded from
//! that and the step number, so a run is reproducible. An episode whose plans keep failing
//! (after retries and fail-over, see [`crate::grpc::FailoverSession`]) is recorded as failed;
//! the others go on.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};
use offdyn_envs::{Env, EnvKind, EnvModel, Variant, normalized_score};
use serde::{Deserialize, Serialize};

use crate::ClientError;
use crate::context::Context;
use crate::grpc::{
    FailoverSession, Overrides, PlanInput, Pool, RemoteModel, RetryPolicy, SessionStats,
};
use crate::output::{JsonlWriter, git_revision, prepare_run_dir, unix_time, write_json_atomic};
use crate::stats::{Latency, Summary};

/// Largest number of episodes per seed (reset seeds are `seed * 1_000_000 + episode`).
pub const MAX_EPISODES_PER_SEED: usize = 1_000_000;

/// What to evaluate and how.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalConfig {
    /// Model name on the server.
    pub model: String,
    /// Env variant name (see `offdyn_envs::variant`).
    pub env: String,
    /// Episodes per seed.
    pub episodes_per_seed: usize,
    /// Seeds; every seed runs `episodes_per_seed` episodes.
    pub seeds: Vec<u64>,
    /// Episodes running at once.
    pub concurrency: usize,
    /// Actions executed per plan (1 = replan every step).
    pub actions_per_plan: usize,
    /// Steps after which an episode is cut (the env's own limit is 1000).
    pub max_steps: usize,
    /// Context sent with every plan; the server's target context when `None`.
    pub context: Option<Context>,
    /// Sampling overrides sent with every plan (a fixed noise seed replaces the per-step one).
    pub overrides: Overrides,
    /// Retries and backoff.
    pub retry: RetryPolicy,
    /// A user's variants file (`envs/variants.json`'s schema) in which `env` may be defined;
    /// only the built-in variants when `None`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub variants: Option<PathBuf>,
}

impl EvalConfig {
    /// Defaults: 1 episode of seed 0, concurrency 1, one action per plan, 1000 steps.
    pub fn new(model: &str, env: &str) -> Self {
        EvalConfig {
            model: model.to_string(),
            env: env.to_string(),
            episodes_per_seed: 1,
            seeds: vec![0],
            concurrency: 1,
            actions_per_plan: 1,
            max_steps: offdyn_envs::MAX_EPISODE_STEPS,
            context: None,
            overrides: Overrides::default(),
            retry: RetryPolicy::default(),
            variants: None,
        }
    }

    /// Check every field, naming the flag of a bad one.
    pub fn validate(&self) -> Result<(), ClientError> {
        let bad = |f: &str, m: String| Err(ClientError::invalid(f, m));
        if self.model.is_empty() {
            return bad("--model", "must not be empty".into());
        }
        if self.episodes_per_seed == 0 || self.episodes_per_seed >= MAX_EPISODES_PER_SEED {
            return bad(
                "--episodes",
                format!(
                    "{} must be in 1..{MAX_EPISODES_PER_SEED}",
                    self.episodes_per_seed
                ),
            );
        }
        if self.seeds.is_empty() {
            return bad("--seeds", "give at least one seed".into());
        }
        let mut seen = std::collections::BTreeSet::new();
        if let Some(s) = self.seeds.iter().find(|s| !seen.insert(**s)) {
            return bad("--seeds", format!("seed {s} is given twice"));
        }
        if self.concurrency == 0 || self.concurrency > 4096 {
            return bad(
                "--concurrency",
                format!("{} must be in 1..=4096", self.concurrency),
            );
        }
        if self.actions_per_plan == 0 {
            return bad("--actions-per-plan", "must be at least 1".into());
        }
        if self.max_steps == 0 {
            return bad("--max-steps", "must be at least 1".into());
        }
        Ok(())
    }

    /// Total episodes: seeds x episodes per seed.
    pub fn total_episodes(&self) -> usize {
        self.seeds.len() * self.episodes_per_seed
    }
}

/// The built-in env variant named `name`, or a clear error listing the valid names.
pub fn check_env(name: &str) -> Result<Variant, ClientError> {
    check_env_in(name, None)
}

/// The env variant named `name`, among the built-ins and the variants of the file `variants`
/// when given (loaded and validated in full), or a clear error naming the file, the variant
/// and the field.
pub fn check_env_in(name: &str, variants: Option<&Path>) -> Result<Variant, ClientError> {
    offdyn_envs::variant_in(name, variants).map_err(|e| ClientError::Env {
        env: name.to_string(),
        message: e.to_string(),
    })
}

/// Refuse a model whose state or action size differs from the env's.
pub fn check_dims(variant: &Variant, model: &RemoteModel) -> Result<(), ClientError> {
    let (obs, act) = (variant.kind.obs_dim(), variant.kind.act_dim());
    if model.obs_dim != obs || model.act_dim != act {
        return Err(ClientError::Env {
            env: variant.name.clone(),
            message: format!(
                "the env has {obs}-dim states and {act}-dim actions ({}), but model `{}` (trained for {}) \
                 takes {}-dim states and gives {}-dim actions; pick a model for a {} env",
                variant.kind.gym_id(),
                model.name,
                model.env,
                model.obs_dim,
                model.act_dim,
                variant.kind
            ),
        });
    }
    if model.env != variant.name {
        tracing::info!(model = %model.name, trained_for = %model.env, env = %variant.name,
            "evaluating a model on a variant other than the one it was trained for");
    }
    Ok(())
}

/// Everything checked before the first episode starts.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// The env variant.
    pub variant: Variant,
    /// Its compiled model, shared by every episode.
    pub env_model: Arc<EnvModel>,
    /// The served model.
    pub model: RemoteModel,
}

/// Check the env, ask the servers for the model and check their dims agree; compile the env.
pub async fn prepare(pool: &Pool, config: &EvalConfig) -> Result<Prepared, ClientError> {
    config.validate()?;
    let variant = check_env_in(&config.env, config.variants.as_deref())?;
    let model = pool.get_model(&config.model).await?;
    check_dims(&variant, &model)?;
    if config.overrides.warm_start_steps.is_some() && config.actions_per_plan >= model.horizon {
        return Err(ClientError::invalid(
            "--actions-per-plan",
            format!(
                "{} leaves nothing of model `{}`'s {}-step plan to warm-start from; use fewer \
                 than {} with --warm-start-steps",
                config.actions_per_plan, model.name, model.horizon, model.horizon
            ),
        ));
    }
    let v = variant.clone();
    let env_model = tokio::task::spawn_blocking(move || EnvModel::new(&v))
        .await
        .map_err(|e| ClientError::Env {
            env: config.env.clone(),
            message: format!("building the env failed: {e}"),
        })?
        .map_err(|e| ClientError::Env {
            env: config.env.clone(),
            message: e.to_string(),
        })?;
    Ok(Prepared {
        variant,
        env_model: Arc::new(env_model),
        model,
    })
}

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
struct EpisodeSpec {
    index: usize,
    seed: u64,
    episode: usize,
}

impl EpisodeSpec {
    fn reset_seed(&self) -> u64 {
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
fn mean_batch_size(batch_size_sum: u64, plans: u64) -> f64 {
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

/// Episode counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counts {
    /// Episodes asked for.
    pub requested: usize,
    /// Episodes that ran to the end.
    pub completed: usize,
    /// Episodes that failed.
    pub failed: usize,
}

/// Results of one seed (completed episodes only).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeedSummary {
    /// The seed.
    pub seed: u64,
    /// Completed episodes.
    pub completed: usize,
    /// Failed episodes.
    pub failed: usize,
    /// Returns.
    #[serde(rename = "return")]
    pub episode_return: Summary,
    /// Normalized scores.
    pub normalized_score: Summary,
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

/// A failed episode, for the summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Failure {
    /// Episode index.
    pub index: usize,
    /// Its seed.
    pub seed: u64,
    /// Its number within the seed.
    pub episode: usize,
    /// Why.
    pub error: String,
}

/// The env as the summary records it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvInfo {
    /// Variant name.
    pub name: String,
    /// Base env.
    pub kind: String,
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// The variant's parameter edits.
    pub edits: serde_json::Value,
}

/// `summary.json` of an evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalSummary {
    /// Always `eval`.
    pub command: String,
    /// The configuration.
    pub config: EvalConfig,
    /// Servers used.
    pub servers: Vec<String>,
    /// Servers given but unreachable at start.
    pub unreachable_servers: Vec<String>,
    /// The served model, from `GetModel`.
    pub model: RemoteModel,
    /// The env.
    pub env: EnvInfo,
    /// Revision of the client's checkout.
    pub git_revision: String,
    /// Start time, seconds since the Unix epoch.
    pub started_unix: u64,
    /// Wall-clock time (s).
    pub wall_s: f64,
    /// Episode counts.
    pub episodes: Counts,
    /// Returns of the completed episodes.
    #[serde(rename = "return")]
    pub episode_return: Summary,
    /// D4RL normalized scores of the completed episodes.
    pub normalized_score: Summary,
    /// Spread of the per-seed mean normalized scores (mean +- std over seeds).
    pub normalized_score_over_seeds: Summary,
    /// Episode lengths of the completed episodes.
    pub length: Summary,
    /// Per seed.
    pub per_seed: Vec<SeedSummary>,
    /// Speed.
    pub throughput: Throughput,
    /// Client-observed plan latency.
    pub plan_latency: Latency,
    /// Retried plan attempts, all episodes.
    pub retries: u64,
    /// Moves to another server, all episodes.
    pub failovers: u64,
    /// The failed episodes.
    pub failures: Vec<Failure>,
}

/// What an evaluation's episodes say, before the run's context (servers, model, env) is added:
/// the statistics of `summary.json`, computed from the records of `episodes.jsonl` alone.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeStats {
    /// Episode counts.
    pub counts: Counts,
    /// Returns of the completed episodes.
    pub episode_return: Summary,
    /// Normalized scores of the completed episodes.
    pub normalized_score: Summary,
    /// Mean +- std over the per-seed means of the seeds that completed an episode.
    pub normalized_score_over_seeds: Summary,
    /// Lengths of the completed episodes.
    pub length: Summary,
    /// Per seed, in the order of `seeds`.
    pub per_seed: Vec<SeedSummary>,
    /// Retried plan attempts, all episodes.
    pub retries: u64,
    /// Moves to another server, all episodes.
    pub failovers: u64,
    /// The failed episodes.
    pub failures: Vec<Failure>,
}

impl EpisodeStats {
    /// The statistics of `episodes` for a run of `requested` episodes over `seeds`: failed
    /// episodes count as failed and are left out of every score, return and length.
    pub fn of(seeds: &[u64], requested: usize, episodes: &[EpisodeRecord]) -> Self {
        let ok: Vec<&EpisodeRecord> = episodes
            .iter()
            .filter(|e| e.status == EpisodeStatus::Ok)
            .collect();
        let summary = |of: &[&EpisodeRecord], f: fn(&EpisodeRecord) -> f64| {
            Summary::of(&of.iter().map(|e| f(e)).collect::<Vec<_>>())
        };
        let per_seed: Vec<SeedSummary> = seeds
            .iter()
            .map(|&seed| {
                let of_seed = episodes.iter().filter(|e| e.seed == seed).count();
                let done: Vec<&EpisodeRecord> =
                    ok.iter().copied().filter(|e| e.seed == seed).collect();
                SeedSummary {
                    seed,
                    completed: done.len(),
                    failed: of_seed - done.len(),
                    episode_return: summary(&done, |e| e.episode_return),
                    normalized_score: summary(&done, |e| e.normalized_score),
                }
            })
            .collect();
        let seed_means: Vec<f64> = per_seed
            .iter()
            .filter(|s| s.completed > 0)
            .map(|s| s.normalized_score.mean)
            .collect();
        let failures: Vec<Failure> = episodes
            .iter()
            .filter(|e| e.status == EpisodeStatus::Failed)
            .map(|e| Failure {
                index: e.index,
                seed: e.seed,
                episode: e.episode,
                error: e.error.clone().unwrap_or_default(),
            })
            .collect();
        EpisodeStats {
            counts: Counts {
                requested,
                completed: ok.len(),
                failed: failures.len(),
            },
            episode_return: summary(&ok, |e| e.episode_return),
            normalized_score: summary(&ok, |e| e.normalized_score),
            normalized_score_over_seeds: Summary::of(&seed_means),
            length: summary(&ok, |e| e.length as f64),
            per_seed,
            retries: episodes.iter().map(|e| e.retries).sum(),
            failovers: episodes.iter().map(|e| e.failovers).sum(),
            failures,
        }
    }
}

/// Summarize a run.
pub fn summarize(
    pool: &Pool,
    prepared: &Prepared,
    config: &EvalConfig,
    outcome: &EvalOutcome,
    started_unix: u64,
) -> EvalSummary {
    let stats = EpisodeStats::of(&config.seeds, config.total_episodes(), &outcome.episodes);
    let v = &prepared.variant;
    EvalSummary {
        command: "eval".into(),
        config: config.clone(),
        servers: pool.addrs(),
        unreachable_servers: pool.unreachable().to_vec(),
        model: prepared.model.clone(),
        env: EnvInfo {
            name: v.name.clone(),
            kind: v.kind.name().to_string(),
            obs_dim: v.kind.obs_dim(),
            act_dim: v.kind.act_dim(),
            edits: serde_json::to_value(&v.edits).unwrap_or(serde_json::Value::Null),
        },
        git_revision: git_revision(),
        started_unix,
        wall_s: outcome.wall.as_secs_f64(),
        episodes: stats.counts,
        episode_return: stats.episode_return,
        normalized_score: stats.normalized_score,
        normalized_score_over_seeds: stats.normalized_score_over_seeds,
        length: stats.length,
        per_seed: stats.per_seed,
        throughput: outcome.throughput(),
        plan_latency: Latency::of_micros(&outcome.latencies_us),
        retries: stats.retries,
        failovers: stats.failovers,
        failures: stats.failures,
    }
}

/// Files an evaluation writes into its run directory.
pub const EPISODES_FILE: &str = "episodes.jsonl";
/// The summary file.
pub const SUMMARY_FILE: &str = "summary.json";

/// Run an evaluation into `out`: `episodes.jsonl` (one line per episode as it finishes) and
/// `summary.json` (written atomically at the end). Shows a progress bar on stderr when
/// `progress` is set and stderr is a terminal.
pub async fn run_eval(
    pool: &Pool,
    prepared: &Prepared,
    config: &EvalConfig,
    out: &Path,
    overwrite: bool,
    progress: bool,
) -> Result<EvalSummary, ClientError> {
    prepare_run_dir(out, SUMMARY_FILE, overwrite)?;
    let mut jsonl = JsonlWriter::create(&out.join(EPISODES_FILE))?;
    let bar = if progress {
        ProgressBar::new(config.total_episodes() as u64)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix} [{bar:30}] {pos}/{len} episodes {elapsed_precise} {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_prefix(format!("{} on {}", config.model, config.env));
    let started_unix = unix_time();
    let mut write_error = None;
    let (mut sum, mut done, mut failed) = (0.0, 0usize, 0usize);
    let outcome = run_episodes(pool, prepared, config, |e| {
        if let Err(err) = jsonl.write(e)
            && write_error.is_none()
        {
            write_error = Some(err);
        }
        if e.status == EpisodeStatus::Ok {
            sum += e.episode_return;
            done += 1;
        } else {
            failed += 1;
        }
        bar.set_message(format!(
            "mean return {:.1}{}",
            if done > 0 { sum / done as f64 } else { 0.0 },
            if failed > 0 {
                format!(", {failed} failed")
            } else {
                String::new()
            }
        ));
        bar.inc(1);
    })
    .await;
    bar.finish_and_clear();
    if let Some(e) = write_error {
        return Err(e);
    }
    let summary = summarize(pool, prepared, config, &outcome, started_unix);
    write_json_atomic(&out.join(SUMMARY_FILE), &summary)?;
    Ok(summary)
}

/// Human-readable report of an evaluation.
pub fn report(s: &EvalSummary, out: Option<&Path>) -> String {
    let mut t = String::new();
    let c = &s.config;
    t.push_str(&format!(
        "eval: model `{}` ({}, trained for {}) on {} via {}\n",
        s.model.name,
        s.model.kind,
        s.model.env,
        s.env.name,
        s.servers.join(", ")
    ));
    t.push_str(&format!(
        "episodes: {} completed, {} failed of {} ({} seeds x {}), max {} steps, {} action(s) per plan\n",
        s.episodes.completed,
        s.episodes.failed,
        s.episodes.requested,
        c.seeds.len(),
        c.episodes_per_seed,
        c.max_steps,
        c.actions_per_plan
    ));
    t.push_str(&format!(
        "return: {:.2} +- {:.2}   normalized score: {:.2} +- {:.2} (over episodes), {:.2} +- {:.2} (over seed means)\n",
        s.episode_return.mean,
        s.episode_return.std,
        s.normalized_score.mean,
        s.normalized_score.std,
        s.normalized_score_over_seeds.mean,
        s.normalized_score_over_seeds.std
    ));
    for p in &s.per_seed {
        t.push_str(&format!(
            "  seed {}: return {:.2} +- {:.2}, score {:.2} ({} ok, {} failed)\n",
            p.seed,
            p.episode_return.mean,
            p.episode_return.std,
            p.normalized_score.mean,
            p.completed,
            p.failed
        ));
    }
    t.push_str(&format!(
        "length: {:.1} (min {}, max {})\n",
        s.length.mean, s.length.min, s.length.max
    ));
    t.push_str(&format!(
        "throughput: {:.1} plans/s, {:.1} env steps/s over {:.2} s; mean server batch {:.2}; plan latency p50 {:.2} ms, p99 {:.2} ms\n",
        s.throughput.plans_per_s,
        s.throughput.env_steps_per_s,
        s.wall_s,
        s.throughput.mean_batch_size,
        s.plan_latency.p50_ms,
        s.plan_latency.p99_ms
    ));
    if s.retries > 0 || s.failovers > 0 {
        t.push_str(&format!(
            "retries: {}, fail-overs: {}\n",
            s.retries, s.failovers
        ));
    }
    for f in &s.failures {
        t.push_str(&format!(
            "  failed: episode {} (seed {}): {}\n",
            f.index, f.seed, f.error
        ));
    }
    if let Some(dir) = out {
        t.push_str(&format!(
            "wrote {} and {}\n",
            dir.join(SUMMARY_FILE).display(),
            dir.join(EPISODES_FILE).display()
        ));
    }
    t
}

/// Default run directory: `runs/eval-<env>-<model>-<unix time>`.
pub fn default_out(env: &str, model: &str) -> PathBuf {
    PathBuf::from("runs").join(format!("eval-{env}-{model}-{}", unix_time()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(index: usize, seed: u64, episode: usize, score: f64, ok: bool) -> EpisodeRecord {
        EpisodeRecord {
            index,
            seed,
            episode,
            reset_seed: EpisodeSpec {
                index,
                seed,
                episode,
            }
            .reset_seed(),
            env: "hopper".into(),
            model: "m".into(),
            status: if ok {
                EpisodeStatus::Ok
            } else {
                EpisodeStatus::Failed
            },
            error: (!ok).then(|| format!("episode {index} failed")),
            episode_return: 10.0 * score,
            normalized_score: score,
            length: 100 + index,
            terminated: false,
            truncated: ok,
            plans: 4,
            retries: index as u64,
            failovers: 1,
            servers: vec!["a".into()],
            mean_batch_size: 2.0,
            plan_latency_p50_ms: 1.0,
            wall_s: 0.5,
        }
    }

    #[test]
    fn the_statistics_are_those_of_the_completed_episodes_by_hand() {
        // Seed 0: scores 10, 20 and a failed 1000; seed 1: 40; seed 2: only a failure.
        let episodes = vec![
            record(0, 0, 0, 10.0, true),
            record(1, 0, 1, 20.0, true),
            record(2, 0, 2, 1000.0, false),
            record(3, 1, 0, 40.0, true),
            record(4, 2, 0, 5.0, false),
        ];
        let s = EpisodeStats::of(&[0, 1, 2], 6, &episodes);
        assert_eq!(
            s.counts,
            Counts {
                requested: 6,
                completed: 3,
                failed: 2
            }
        );
        // Completed scores 10, 20, 40: mean 70/3; population std sqrt(((10-m)^2+(20-m)^2+(40-m)^2)/3).
        let m = 70.0 / 3.0;
        let std =
            (((10.0 - m) * (10.0f64 - m) + (20.0 - m) * (20.0 - m) + (40.0 - m) * (40.0 - m))
                / 3.0)
                .sqrt();
        assert_eq!(s.normalized_score.n, 3);
        assert!((s.normalized_score.mean - m).abs() < 1e-12);
        assert!((s.normalized_score.std - std).abs() < 1e-12);
        assert_eq!(
            (s.normalized_score.min, s.normalized_score.max),
            (10.0, 40.0)
        );
        assert!((s.episode_return.mean - 10.0 * m).abs() < 1e-9);
        // Lengths 100, 101, 103.
        assert!((s.length.mean - 304.0 / 3.0).abs() < 1e-12);
        // Per seed, in the order given: seed 0 has 2 completed and 1 failed; seed 2 none.
        let per: Vec<(u64, usize, usize, f64)> = s
            .per_seed
            .iter()
            .map(|p| (p.seed, p.completed, p.failed, p.normalized_score.mean))
            .collect();
        assert_eq!(per, vec![(0, 2, 1, 15.0), (1, 1, 0, 40.0), (2, 0, 1, 0.0)]);
        // Over seeds: the means of the seeds that completed something (15 and 40).
        assert_eq!(s.normalized_score_over_seeds.n, 2);
        assert!((s.normalized_score_over_seeds.mean - 27.5).abs() < 1e-12);
        assert!((s.normalized_score_over_seeds.std - 12.5).abs() < 1e-12);
        // Failures listed with their errors; retries and failovers summed over all episodes.
        let failed: Vec<(usize, u64, usize)> = s
            .failures
            .iter()
            .map(|f| (f.index, f.seed, f.episode))
            .collect();
        assert_eq!(failed, vec![(2, 0, 2), (4, 2, 0)]);
        assert_eq!(s.failures[0].error, "episode 2 failed");
        assert_eq!(s.retries, 1 + 2 + 3 + 4);
        assert_eq!(s.failovers, 5);
    }

    #[test]
    fn the_summary_agrees_with_its_episodes_file() {
        // Written as episodes.jsonl lines and read back, the records give the same statistics.
        let episodes: Vec<EpisodeRecord> = (0..6)
            .map(|i| record(i, (i / 3) as u64, i % 3, (i * i) as f64, i != 4))
            .collect();
        let lines: String = episodes
            .iter()
            .map(|e| serde_json::to_string(e).unwrap() + "\n")
            .collect();
        let read: Vec<EpisodeRecord> = lines
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(read, episodes);
        let a = EpisodeStats::of(&[0, 1], 6, &episodes);
        assert_eq!(a, EpisodeStats::of(&[0, 1], 6, &read));
        let scores = [0.0, 1.0, 4.0, 9.0, 25.0];
        assert!((a.normalized_score.mean - scores.iter().sum::<f64>() / 5.0).abs() < 1e-12);
        assert_eq!(a.per_seed[1].completed, 2);
        assert!((a.per_seed[1].normalized_score.mean - 17.0).abs() < 1e-12);
    }

    #[test]
    fn an_empty_run_summarizes_to_zeros_and_reset_seeds_never_collide() {
        let s = EpisodeStats::of(&[0], 3, &[]);
        assert_eq!(s.counts.completed + s.counts.failed, 0);
        assert_eq!(s.normalized_score.n, 0);
        assert_eq!(s.normalized_score.mean, 0.0);
        assert_eq!(s.per_seed.len(), 1);
        assert_eq!(mean_batch_size(10, 0), 0.0);
        assert_eq!(mean_batch_size(10, 4), 2.5);
        // Reset seeds are unique across seeds and episodes within the per-seed limit.
        let mut seen = std::collections::HashSet::new();
        for seed in 0..4u64 {
            for episode in [0, 1, MAX_EPISODES_PER_SEED - 1] {
                let spec = EpisodeSpec {
                    index: 0,
                    seed,
                    episode,
                };
                assert!(seen.insert(spec.reset_seed()), "{seed} {episode}");
            }
        }
        // Throughput: rates over the run's wall time.
        let outcome = EvalOutcome {
            episodes: vec![record(0, 0, 0, 1.0, true), record(1, 0, 1, 1.0, true)],
            latencies_us: vec![],
            batch_size_sum: 16,
            wall: Duration::from_secs(2),
        };
        let t = outcome.throughput();
        assert_eq!((t.plans, t.env_steps), (8, 201));
        assert!((t.plans_per_s - 4.0).abs() < 1e-12);
        assert!((t.env_steps_per_s - 100.5).abs() < 1e-12);
        assert!((t.mean_batch_size - 2.0).abs() < 1e-12);
    }
}
