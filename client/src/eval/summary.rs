//! The summary of a run: counts, scores per seed, throughput, failures, and the printed report.

use std::path::Path;

use serde::Deserialize;
use serde::Serialize;

use super::config::{EvalConfig, Prepared};
use super::episode::{EpisodeRecord, EpisodeStatus, EvalOutcome, Throughput};
use crate::grpc::Pool;
use crate::grpc::RemoteModel;
use crate::output::git_revision;
use crate::stats::Latency;
use crate::stats::Summary;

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
