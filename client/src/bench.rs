//! Evaluation throughput: env steps per second through the service at several numbers of
//! concurrent episodes (the `bench` subcommand and `benches/eval_throughput.rs`).

use serde::{Deserialize, Serialize};

use crate::ClientError;
use crate::eval::{EvalConfig, Prepared, run_episodes};
use crate::grpc::Pool;
use crate::stats::Latency;

/// One concurrency level.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BenchLevel {
    /// Concurrent episodes.
    pub concurrency: usize,
    /// Episodes run (= concurrency: every episode runs at once).
    pub episodes: usize,
    /// Episodes that failed.
    pub failed: usize,
    /// Env steps, all episodes.
    pub env_steps: u64,
    /// Wall-clock time (s).
    pub wall_s: f64,
    /// Env steps per second.
    pub env_steps_per_s: f64,
    /// Plans per second.
    pub plans_per_s: f64,
    /// Mean server batch size.
    pub mean_batch_size: f64,
    /// Plan latency.
    pub latency: Latency,
}

/// Result of a benchmark.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BenchReport {
    /// Env variant.
    pub env: String,
    /// Model name.
    pub model: String,
    /// Steps per episode.
    pub max_steps: usize,
    /// Levels, in the order run.
    pub levels: Vec<BenchLevel>,
    /// Env steps/s of the last level over that of the first.
    pub speedup_last_over_first: f64,
}

/// Run `base` once per level with `concurrency` episodes at once (seed 0, episodes
/// `0..concurrency`); one short warm-up episode first.
pub async fn run_bench(
    pool: &Pool,
    prepared: &Prepared,
    base: &EvalConfig,
    levels: &[usize],
) -> Result<BenchReport, ClientError> {
    if levels.is_empty() {
        return Err(ClientError::invalid(
            "--levels",
            "give at least one concurrency level",
        ));
    }
    let warm = EvalConfig {
        max_steps: base.max_steps.min(10),
        seeds: vec![0],
        episodes_per_seed: 1,
        concurrency: 1,
        ..base.clone()
    };
    warm.validate()?;
    run_episodes(pool, prepared, &warm, |_| {}).await;
    let mut out = Vec::new();
    for &c in levels {
        let cfg = EvalConfig {
            seeds: vec![0],
            episodes_per_seed: c,
            concurrency: c,
            ..base.clone()
        };
        cfg.validate()?;
        let o = run_episodes(pool, prepared, &cfg, |_| {}).await;
        let t = o.throughput();
        let level = BenchLevel {
            concurrency: c,
            episodes: o.episodes.len(),
            failed: o.episodes.iter().filter(|e| e.error.is_some()).count(),
            env_steps: t.env_steps,
            wall_s: o.wall.as_secs_f64().max(1e-9),
            env_steps_per_s: t.env_steps_per_s,
            plans_per_s: t.plans_per_s,
            mean_batch_size: t.mean_batch_size,
            latency: Latency::of_micros(&o.latencies_us),
        };
        tracing::info!(
            concurrency = c,
            env_steps_per_s = level.env_steps_per_s,
            "bench level done"
        );
        out.push(level);
    }
    let first = out.first().map(|l| l.env_steps_per_s).unwrap_or(0.0);
    let last = out.last().map(|l| l.env_steps_per_s).unwrap_or(0.0);
    Ok(BenchReport {
        env: base.env.clone(),
        model: base.model.clone(),
        max_steps: base.max_steps,
        speedup_last_over_first: if first > 0.0 { last / first } else { 0.0 },
        levels: out,
    })
}

/// Human-readable table.
pub fn report(r: &BenchReport) -> String {
    let mut t = format!(
        "eval throughput: model `{}` on {}, {} steps per episode\n concurrency  episodes  failed  env steps/s  plans/s  mean batch  p50 ms  p99 ms\n",
        r.model, r.env, r.max_steps
    );
    for l in &r.levels {
        t.push_str(&format!(
            " {:>11}  {:>8}  {:>6}  {:>11.1}  {:>7.1}  {:>10.2}  {:>6.2}  {:>6.2}\n",
            l.concurrency,
            l.episodes,
            l.failed,
            l.env_steps_per_s,
            l.plans_per_s,
            l.mean_batch_size,
            l.latency.p50_ms,
            l.latency.p99_ms
        ));
    }
    if let (Some(a), Some(b)) = (r.levels.first(), r.levels.last()) {
        t.push_str(&format!(
            "speed-up {} vs {} concurrent episodes: {:.2}x\n",
            b.concurrency, a.concurrency, r.speedup_last_over_first
        ));
    }
    t
}
