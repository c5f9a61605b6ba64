//! The load test: C synthetic controllers, each sending plan requests one after another
//! (closed loop) with random states, for a duration or a total number of requests.
//!
//! States are drawn uniformly from `[-scale, scale]` per dimension (seeded, per controller),
//! which covers the normalized range a trained model sees. Nothing is retried: every answer,
//! good or bad, is counted under its status code.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::ClientError;
use crate::context::Context;
use crate::grpc::{CallError, Overrides, PlanInput, Pool, RemoteModel, Session};
use crate::output::{git_revision, unix_time};
use crate::stats::Latency;

/// When the test stops.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stop {
    /// After this much time (requests in flight are finished).
    Duration(Duration),
    /// After this many requests in total.
    Requests(u64),
}

/// Unary `Plan` calls or one `PlanStream` per controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum LoadMode {
    /// One `Plan` call per request.
    Unary,
    /// Every controller keeps one `PlanStream` open (reopened after a failure).
    Stream,
}

/// What load to generate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoadConfig {
    /// Model name.
    pub model: String,
    /// Controllers at once.
    pub concurrency: usize,
    /// When to stop.
    pub stop: Stop,
    /// Seed of the random states.
    pub seed: u64,
    /// Calls used.
    pub mode: LoadMode,
    /// States are uniform in `[-scale, scale]`.
    pub state_scale: f32,
    /// Context sent; the server's target context when `None`.
    pub context: Option<Context>,
    /// Sampling overrides.
    pub overrides: Overrides,
}

/// Longest load test accepted.
pub const MAX_DURATION: Duration = Duration::from_secs(24 * 3600);
/// Most requests accepted.
pub const MAX_REQUESTS: u64 = 100_000_000;

impl LoadConfig {
    /// Check the bounds.
    pub fn validate(&self) -> Result<(), ClientError> {
        if self.model.is_empty() {
            return Err(ClientError::invalid("--model", "must not be empty"));
        }
        if self.concurrency == 0 || self.concurrency > 4096 {
            return Err(ClientError::invalid(
                "--concurrency",
                format!("{} must be in 1..=4096", self.concurrency),
            ));
        }
        match self.stop {
            Stop::Duration(d) if d.is_zero() || d > MAX_DURATION => {
                return Err(ClientError::invalid(
                    "--duration",
                    format!("{d:?} must be positive and at most 24h"),
                ));
            }
            Stop::Requests(n) if n == 0 || n > MAX_REQUESTS => {
                return Err(ClientError::invalid(
                    "--requests",
                    format!("{n} must be in 1..={MAX_REQUESTS}"),
                ));
            }
            _ => {}
        }
        if !(self.state_scale.is_finite() && self.state_scale > 0.0) {
            return Err(ClientError::invalid(
                "--state-scale",
                format!("{} must be positive", self.state_scale),
            ));
        }
        if self.overrides.warm_start_steps.is_some() && self.mode != LoadMode::Stream {
            return Err(ClientError::invalid(
                "--warm-start-steps",
                "needs --mode stream: the server keeps the previous plan per PlanStream",
            ));
        }
        Ok(())
    }
}

/// Result of a load test (`--json-out`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoadReport {
    /// Always `load`.
    pub command: String,
    /// The configuration.
    pub config: LoadConfig,
    /// Servers used.
    pub servers: Vec<String>,
    /// The model, from `GetModel`.
    pub model: RemoteModel,
    /// Revision of the client's checkout.
    pub git_revision: String,
    /// Start, seconds since the Unix epoch.
    pub started_unix: u64,
    /// Wall-clock time (s).
    pub wall_s: f64,
    /// Requests answered (any status).
    pub requests: u64,
    /// Requests answered OK.
    pub ok: u64,
    /// Answers by status code name (`OK`, `RESOURCE_EXHAUSTED`, ...).
    pub by_code: BTreeMap<String, u64>,
    /// All answers per second.
    pub requests_per_s: f64,
    /// OK answers per second.
    pub ok_per_s: f64,
    /// Latency of the OK answers.
    pub latency_ok: Latency,
    /// Latency of every answer.
    pub latency_all: Latency,
    /// Mean server batch size of the OK answers.
    pub mean_batch_size: f64,
}

#[derive(Default)]
struct Tally {
    by_code: BTreeMap<String, u64>,
    ok_us: Vec<u64>,
    all_us: Vec<u64>,
    batch_sum: u64,
}

/// Run the load test.
pub async fn run_load(pool: &Pool, config: &LoadConfig) -> Result<LoadReport, ClientError> {
    config.validate()?;
    let model = pool.get_model(&config.model).await?;
    let started_unix = unix_time();
    let started = Instant::now();
    let deadline = match config.stop {
        Stop::Duration(d) => Some(started + d),
        Stop::Requests(_) => None,
    };
    let budget = match config.stop {
        Stop::Requests(n) => n,
        Stop::Duration(_) => u64::MAX,
    };
    let issued = Arc::new(AtomicU64::new(0));
    let mut tasks = tokio::task::JoinSet::new();
    for c in 0..config.concurrency {
        let (pool, issued, cfg) = (pool.clone(), Arc::clone(&issued), config.clone());
        let obs_dim = model.obs_dim;
        tasks.spawn(async move {
            let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed.wrapping_add(c as u64));
            let mut tally = Tally::default();
            let mut session: Option<Session> = None;
            loop {
                if deadline.is_some_and(|d| Instant::now() >= d) {
                    break;
                }
                if issued.fetch_add(1, Ordering::SeqCst) >= budget {
                    break;
                }
                let input = PlanInput {
                    model: cfg.model.clone(),
                    state: (0..obs_dim)
                        .map(|_| rng.random_range(-cfg.state_scale..=cfg.state_scale))
                        .collect(),
                    context: cfg.context,
                    overrides: cfg.overrides,
                };
                let t = Instant::now();
                let result = match cfg.mode {
                    LoadMode::Unary => pool.plan(c, &input).await,
                    LoadMode::Stream => {
                        let opened = match session.take() {
                            Some(s) => Ok(s),
                            None => pool.open_session(c).await,
                        };
                        match opened {
                            Err(e) => Err(e),
                            Ok(mut s) => {
                                let r = s.plan(&input).await;
                                if !matches!(&r, Err(CallError { broken: true, .. })) {
                                    session = Some(s);
                                }
                                r
                            }
                        }
                    }
                };
                let us = u64::try_from(t.elapsed().as_micros()).unwrap_or(u64::MAX);
                tally.all_us.push(us);
                let code = match &result {
                    Ok(p) => {
                        tally.ok_us.push(us);
                        tally.batch_sum += u64::from(p.batch_size);
                        "OK".to_string()
                    }
                    Err(e) => e.code.clone(),
                };
                *tally.by_code.entry(code).or_default() += 1;
                if let Err(e) = &result
                    && e.broken
                {
                    // The server is gone or refusing; do not spin.
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
            }
            tally
        });
    }
    let mut total = Tally::default();
    while let Some(joined) = tasks.join_next().await {
        let t = joined
            .map_err(|e| ClientError::invalid("load", format!("a controller task failed: {e}")))?;
        for (k, v) in t.by_code {
            *total.by_code.entry(k).or_default() += v;
        }
        total.ok_us.extend(t.ok_us);
        total.all_us.extend(t.all_us);
        total.batch_sum += t.batch_sum;
    }
    let wall = started.elapsed().as_secs_f64().max(1e-9);
    let requests = total.all_us.len() as u64;
    let ok = total.ok_us.len() as u64;
    Ok(LoadReport {
        command: "load".into(),
        config: config.clone(),
        servers: pool.addrs(),
        model,
        git_revision: git_revision(),
        started_unix,
        wall_s: wall,
        requests,
        ok,
        by_code: total.by_code,
        requests_per_s: requests as f64 / wall,
        ok_per_s: ok as f64 / wall,
        latency_ok: Latency::of_micros(&total.ok_us),
        latency_all: Latency::of_micros(&total.all_us),
        mean_batch_size: if ok > 0 {
            total.batch_sum as f64 / ok as f64
        } else {
            0.0
        },
    })
}

/// Human-readable report.
pub fn report(r: &LoadReport) -> String {
    let l = &r.latency_ok;
    let mut t = format!(
        "load: model `{}` via {}, {} controllers ({:?}), {:.2} s\n",
        r.model.name,
        r.servers.join(", "),
        r.config.concurrency,
        r.config.mode,
        r.wall_s
    );
    t.push_str(&format!(
        "requests: {} answered, {} OK; {:.1} req/s, {:.1} OK/s; mean server batch {:.2}\n",
        r.requests, r.ok, r.requests_per_s, r.ok_per_s, r.mean_batch_size
    ));
    t.push_str(&format!(
        "latency (OK): p50 {:.2} ms, p90 {:.2} ms, p99 {:.2} ms, max {:.2} ms, mean {:.2} ms\n",
        l.p50_ms, l.p90_ms, l.p99_ms, l.max_ms, l.mean_ms
    ));
    t.push_str("by status code:");
    for (k, v) in &r.by_code {
        t.push_str(&format!(" {k}={v}"));
    }
    t.push('\n');
    t
}

/// Parse a duration such as `30s`, `500ms`, `2m`, `1h` or a bare number of seconds.
pub fn parse_duration(s: &str) -> Result<Duration, ClientError> {
    let t = s.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (num, unit) = t.split_at(split);
    let bad = || {
        ClientError::invalid(
            "duration",
            format!("{s:?}: expected e.g. 30s, 500ms, 2m, 1h"),
        )
    };
    let v: f64 = num.parse().map_err(|_| bad())?;
    let secs = match unit.trim() {
        "" | "s" => v,
        "ms" => v / 1000.0,
        "m" | "min" => v * 60.0,
        "h" => v * 3600.0,
        _ => return Err(bad()),
    };
    Duration::try_from_secs_f64(secs).map_err(|_| bad())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_parse() {
        assert_eq!(parse_duration("30s").expect("ok"), Duration::from_secs(30));
        assert_eq!(
            parse_duration("250ms").expect("ok"),
            Duration::from_millis(250)
        );
        assert_eq!(parse_duration("2m").expect("ok"), Duration::from_secs(120));
        assert_eq!(
            parse_duration("1.5").expect("ok"),
            Duration::from_millis(1500)
        );
        for bad in ["", "s", "3 weeks", "-1s", "1e400s"] {
            assert!(parse_duration(bad).is_err(), "{bad}");
        }
    }
}
