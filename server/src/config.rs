//! Server configuration: the command line (every flag also an `OFFDYN_*` environment variable),
//! the optional JSON model file, and the resolved [`ServerConfig`] the library runs from.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::{Parser, ValueEnum};
use offdyn_planner::Backend;
use serde::Deserialize;

use crate::error::ServerError;

/// Log output format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Default)]
pub enum LogFormat {
    /// Human-readable, multi-line.
    #[default]
    Pretty,
    /// One JSON object per line (for log shippers).
    Json,
}

/// Command line of `offdyn-server`.
#[derive(Debug, Clone, Parser)]
#[command(
    name = "offdyn-server",
    version,
    about = "Serve trained offdyn planners over gRPC (offdyn.planner.v1.Planner).",
    long_about = "Serve trained offdyn planners over gRPC (offdyn.planner.v1.Planner).\n\n\
        Models are model bundles (a directory with manifest.json and weights), named with \
        --model NAME=DIR and/or a JSON --config file {\"models\": {\"NAME\": \"DIR\"}}. Each model \
        is loaded, checked against its manifest and warmed up with one plan before the server \
        reports SERVING. Concurrent Plan calls for the same model are batched on the thread \
        that owns it. Every flag can also be set through the environment variable shown."
)]
pub struct Args {
    /// JSON file naming the models to serve: {"models": {"NAME": "BUNDLE_DIR", ...}}.
    /// Relative bundle paths are resolved against the file's directory.
    #[arg(long, env = "OFFDYN_CONFIG", value_name = "FILE")]
    pub config: Option<PathBuf>,

    /// A model to serve, as NAME=BUNDLE_DIR; repeat (or comma-separate) for several.
    #[arg(
        long = "model",
        env = "OFFDYN_MODELS",
        value_name = "NAME=DIR",
        value_delimiter = ','
    )]
    pub models: Vec<String>,

    /// Address the gRPC service listens on. Loopback by default; use 0.0.0.0:PORT to expose it.
    #[arg(long, env = "OFFDYN_LISTEN", default_value = "127.0.0.1:50051")]
    pub listen: SocketAddr,

    /// Address of the HTTP admin server (/metrics, /live, /ready).
    #[arg(long, env = "OFFDYN_METRICS_LISTEN", default_value = "127.0.0.1:9090")]
    pub metrics_listen: SocketAddr,

    /// Do not start the HTTP admin server.
    #[arg(long, env = "OFFDYN_NO_METRICS")]
    pub no_metrics: bool,

    /// Largest number of requests packed into one batch through a model.
    #[arg(long, env = "OFFDYN_MAX_BATCH", default_value_t = 64)]
    pub max_batch: usize,

    /// How long (microseconds) a batch waits for more requests after its first one arrived.
    /// 0 = no timer: a batch is whatever queued while the model was busy.
    #[arg(long, env = "OFFDYN_MAX_WAIT_US", default_value_t = 0)]
    pub max_wait_us: u64,

    /// How long (microseconds) a batch may wait for the callers expected back: those queued
    /// when it began plus those the batch before it answered. Under steady load (closed-loop
    /// controllers) the callers answered by one batch re-send within a fraction of a
    /// millisecond, and the wait lets the next batch take them instead of running half full,
    /// or split in two for good; a lone caller (previous batch 1, nothing queued) never waits.
    /// Costs up to this much latency per batch when the expected callers do not come (callers
    /// that pace their requests). 0 = off.
    #[arg(long, env = "OFFDYN_FILL_WAIT_US", default_value_t = 2000)]
    pub fill_wait_us: u64,

    /// How long (microseconds) a model thread keeps polling its queue on its core after a
    /// batch before it sleeps. A lone closed-loop caller sends its next request a fraction of
    /// a millisecond after its answer; taking it without a thread wake-up saves that wake-up
    /// (tens of microseconds on a VM whose idle core has halted). Costs at most this much CPU
    /// per batch when no request follows. 0 (the default) = sleep at once: on a 2-vCPU
    /// machine the spin took the core the network threads needed and measured no faster
    /// (docs/service.md, the spin measurements); it is for machines with cores to spare.
    #[arg(long, env = "OFFDYN_IDLE_SPIN_US", default_value_t = 0)]
    pub idle_spin_us: u64,

    /// How long (microseconds) a Plan handler that is its model's only request in flight waits
    /// for the answer by re-polling it (yielding to the runtime in between) instead of
    /// parking its runtime thread, so that the answer is sent without waking a sleeping
    /// thread. Only a lone request spins: with two or more in flight the handlers park as
    /// usual and leave the cores to the model. 0 (the default) = always park; like
    /// `--idle-spin-us`, for machines with cores to spare (slower on 2 vCPUs).
    #[arg(long, env = "OFFDYN_REPLY_SPIN_US", default_value_t = 0)]
    pub reply_spin_us: u64,

    /// burn backend the diffusion planners run on: `flex` (pure-Rust CPU, the default and the
    /// fastest measured here, docs/performance.md "Backends"), `tch` / `tch-cuda:N` (LibTorch,
    /// a build with `--features tch`) or `wgpu` / `wgpu:N` / `wgpu-cpu` (CubeCL on Vulkan, the GPU
    /// backend; `--features wgpu`). A backend
    /// this binary lacks is refused at start with the feature to build.
    #[arg(long, env = "OFFDYN_BACKEND", default_value = "flex")]
    pub backend: Backend,

    /// Requests per model that may be queued or running at once; more are rejected at once with
    /// RESOURCE_EXHAUSTED instead of queueing without bound.
    #[arg(long, env = "OFFDYN_MAX_CONCURRENT", default_value_t = 256)]
    pub max_concurrent: usize,

    /// Largest `candidates` override a request may ask for.
    #[arg(long, env = "OFFDYN_MAX_CANDIDATES", default_value_t = 16)]
    pub max_candidates: usize,

    /// Largest gRPC message (bytes) decoded or encoded. A request larger than this is answered
    /// OUT_OF_RANGE ("decoded message length too large") before it is decoded or validated;
    /// the default 4 MiB holds a state of about a million floats.
    #[arg(long, env = "OFFDYN_MAX_MESSAGE_BYTES", default_value_t = 4 * 1024 * 1024)]
    pub max_message_bytes: usize,

    /// Upper bound (milliseconds) on any request; a shorter client `grpc-timeout` wins.
    #[arg(long, env = "OFFDYN_REQUEST_TIMEOUT_MS", default_value_t = 30_000)]
    pub request_timeout_ms: u64,

    /// Close each client connection gracefully (HTTP/2 GOAWAY) once it is this many seconds
    /// old, so that clients reconnect and re-resolve DNS (a headless Service gains new pods this
    /// way). 0 = never. Calls in flight and open streams finish on the old connection; new calls
    /// go over a new one.
    #[arg(long, env = "OFFDYN_MAX_CONNECTION_AGE_S", default_value_t = 300)]
    pub max_connection_age_s: u64,

    /// After SIGTERM/ctrl-c, how long (seconds) in-flight requests and open streams may take to
    /// finish before the server exits anyway.
    #[arg(long, env = "OFFDYN_SHUTDOWN_GRACE_S", default_value_t = 30)]
    pub shutdown_grace_s: u64,

    /// Require `authorization: Bearer TOKEN` on every call except grpc.health.v1.
    #[arg(
        long,
        env = "OFFDYN_AUTH_TOKEN",
        value_name = "TOKEN",
        hide_env_values = true
    )]
    pub auth_token: Option<String>,

    /// PEM certificate chain; with --tls-key, serve gRPC over TLS (build with feature `tls`).
    #[arg(
        long,
        env = "OFFDYN_TLS_CERT",
        value_name = "PEM",
        requires = "tls_key"
    )]
    pub tls_cert: Option<PathBuf>,

    /// PEM private key for --tls-cert.
    #[arg(
        long,
        env = "OFFDYN_TLS_KEY",
        value_name = "PEM",
        requires = "tls_cert"
    )]
    pub tls_key: Option<PathBuf>,

    /// Log format.
    #[arg(long, env = "OFFDYN_LOG_FORMAT", value_enum, default_value_t = LogFormat::Pretty)]
    pub log_format: LogFormat,

    /// Log filter (tracing EnvFilter syntax), e.g. `info` or `offdyn_server=debug`.
    #[arg(long, env = "OFFDYN_LOG", default_value = "info")]
    pub log: String,
}

/// The JSON model file (`--config`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConfigFile {
    /// Model name -> bundle directory.
    pub models: BTreeMap<String, PathBuf>,
}

/// One model to load.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModelSource {
    /// Name the service exposes the model under.
    pub name: String,
    /// Bundle directory.
    pub dir: PathBuf,
}

/// How each model's queue packs requests into batches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BatchConfig {
    /// Largest batch.
    pub max_batch: usize,
    /// How long a batch waits for more requests after its first (zero = no timer).
    pub max_wait: Duration,
    /// How long a batch waits for the callers expected back, up to the number queued when it
    /// began plus the previous batch's size (zero = never).
    pub fill_wait: Duration,
    /// How long the model thread polls its queue after a batch before it sleeps (zero = sleep
    /// at once).
    pub idle_spin: Duration,
    /// How long a lone request's handler re-polls for its answer before parking (zero =
    /// park at once).
    pub reply_spin: Duration,
}

/// Limits that protect the server from its clients.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Requests per model queued or running at once.
    pub max_concurrent: usize,
    /// Largest `candidates` override.
    pub max_candidates: usize,
    /// Largest gRPC message in bytes.
    pub max_message_bytes: usize,
    /// Upper bound on any request.
    pub request_timeout: Duration,
}

/// TLS key material.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlsPaths {
    /// PEM certificate chain.
    pub cert: PathBuf,
    /// PEM private key.
    pub key: PathBuf,
}

/// Everything the server runs from. Build one with [`ServerConfig::new`] (tests) or
/// [`ServerConfig::from_args`] (the binary).
#[derive(Debug, Clone)]
pub struct ServerConfig {
    /// Models to load.
    pub models: Vec<ModelSource>,
    /// Backend the diffusion planners run on.
    pub backend: Backend,
    /// gRPC listen address (port 0 = any free port; see `RunningServer::grpc_addr`).
    pub listen: SocketAddr,
    /// HTTP admin listen address, or `None` for no admin server.
    pub metrics_listen: Option<SocketAddr>,
    /// Batching.
    pub batch: BatchConfig,
    /// Limits.
    pub limits: Limits,
    /// Time allowed for draining on shutdown.
    pub shutdown_grace: Duration,
    /// Connections older than this get a graceful GOAWAY so clients reconnect and re-resolve;
    /// what runs on them finishes. `None` = never.
    pub max_connection_age: Option<Duration>,
    /// Bearer token every non-health call must carry.
    pub auth_token: Option<String>,
    /// TLS, if any.
    pub tls: Option<TlsPaths>,
}

impl ServerConfig {
    /// Defaults (the same as the command line's) for `models`, listening on loopback ports
    /// chosen by the OS (gRPC and admin).
    pub fn new(models: Vec<ModelSource>) -> Self {
        let loopback_any: SocketAddr = SocketAddr::from(([127, 0, 0, 1], 0));
        Self {
            models,
            backend: Backend::Flex,
            listen: loopback_any,
            metrics_listen: Some(loopback_any),
            batch: BatchConfig {
                max_batch: 64,
                max_wait: Duration::ZERO,
                fill_wait: Duration::from_micros(2000),
                idle_spin: Duration::ZERO,
                reply_spin: Duration::ZERO,
            },
            limits: Limits {
                max_concurrent: 256,
                max_candidates: 16,
                max_message_bytes: 4 * 1024 * 1024,
                request_timeout: Duration::from_secs(30),
            },
            shutdown_grace: Duration::from_secs(30),
            max_connection_age: Some(Duration::from_secs(300)),
            auth_token: None,
            tls: None,
        }
    }

    /// Resolve the command line (and the JSON file it names) into a config.
    pub fn from_args(args: &Args) -> Result<Self, ServerError> {
        let mut models = Vec::new();
        if let Some(path) = &args.config {
            models.extend(read_config_file(path)?);
        }
        for spec in &args.models {
            models.push(parse_model_spec(spec)?);
        }
        let mut config = Self::new(models);
        config.backend = args.backend;
        config.listen = args.listen;
        config.metrics_listen = (!args.no_metrics).then_some(args.metrics_listen);
        config.batch = BatchConfig {
            max_batch: args.max_batch,
            max_wait: Duration::from_micros(args.max_wait_us),
            fill_wait: Duration::from_micros(args.fill_wait_us),
            idle_spin: Duration::from_micros(args.idle_spin_us),
            reply_spin: Duration::from_micros(args.reply_spin_us),
        };
        config.limits = Limits {
            max_concurrent: args.max_concurrent,
            max_candidates: args.max_candidates,
            max_message_bytes: args.max_message_bytes,
            request_timeout: Duration::from_millis(args.request_timeout_ms),
        };
        config.shutdown_grace = Duration::from_secs(args.shutdown_grace_s);
        config.max_connection_age =
            (args.max_connection_age_s > 0).then(|| Duration::from_secs(args.max_connection_age_s));
        config.auth_token = args.auth_token.clone();
        config.tls = match (&args.tls_cert, &args.tls_key) {
            (Some(cert), Some(key)) => Some(TlsPaths {
                cert: cert.clone(),
                key: key.clone(),
            }),
            _ => None,
        };
        config.validate()?;
        Ok(config)
    }

    /// Check the config for values the server cannot run with.
    pub fn validate(&self) -> Result<(), ServerError> {
        let bad = |msg: String| Err(ServerError::Config(msg));
        if self.models.is_empty() {
            return bad(
                "no models to serve: name at least one with --model NAME=DIR or --config FILE"
                    .into(),
            );
        }
        if let Err(e) = self.backend.device() {
            return bad(format!("--backend: {e}"));
        }
        let mut seen = std::collections::BTreeSet::new();
        for m in &self.models {
            if m.name.is_empty()
                || !m
                    .name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
            {
                return bad(format!(
                    "model name `{}` must be non-empty and use only letters, digits, '-', '_' and '.'",
                    m.name
                ));
            }
            if !seen.insert(m.name.as_str()) {
                return bad(format!("model name `{}` is given twice", m.name));
            }
        }
        if self.batch.max_batch == 0 {
            return bad("max_batch must be at least 1".into());
        }
        if self.limits.max_concurrent == 0 {
            return bad("max_concurrent must be at least 1".into());
        }
        if self.limits.max_candidates == 0 {
            return bad("max_candidates must be at least 1".into());
        }
        if self.limits.max_message_bytes < 1024 {
            return bad(format!(
                "max_message_bytes {} is too small (at least 1024)",
                self.limits.max_message_bytes
            ));
        }
        if self.limits.request_timeout.is_zero() {
            return bad("request_timeout must be positive".into());
        }
        if self
            .auth_token
            .as_deref()
            .is_some_and(|t| t.trim().is_empty())
        {
            return bad("auth token must not be empty".into());
        }
        Ok(())
    }
}

/// Parse `NAME=DIR`.
fn parse_model_spec(spec: &str) -> Result<ModelSource, ServerError> {
    match spec.split_once('=') {
        Some((name, dir)) if !name.is_empty() && !dir.is_empty() => Ok(ModelSource {
            name: name.to_string(),
            dir: PathBuf::from(dir),
        }),
        _ => Err(ServerError::Config(format!(
            "--model `{spec}`: expected NAME=BUNDLE_DIR, e.g. hopper=runs/hopper/bundle"
        ))),
    }
}

/// Read the JSON model file; relative bundle paths are resolved against its directory.
pub fn read_config_file(path: &Path) -> Result<Vec<ModelSource>, ServerError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| ServerError::Config(format!("config file {}: {e}", path.display())))?;
    let file: ConfigFile = serde_json::from_str(&text)
        .map_err(|e| ServerError::Config(format!("config file {}: {e}", path.display())))?;
    let base = path.parent().unwrap_or(Path::new("."));
    Ok(file
        .models
        .into_iter()
        .map(|(name, dir)| ModelSource {
            name,
            dir: if dir.is_absolute() {
                dir
            } else {
                base.join(dir)
            },
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(extra: &[&str]) -> Result<ServerConfig, String> {
        let mut argv = vec!["offdyn-server"];
        argv.extend_from_slice(extra);
        let args = Args::try_parse_from(argv).map_err(|e| e.to_string())?;
        ServerConfig::from_args(&args).map_err(|e| e.to_string())
    }

    #[test]
    fn model_flags_parse_and_default_to_loopback() {
        let c = args(&["--model", "a=/x", "--model", "b=/y"]).expect("parses");
        assert_eq!(c.models.len(), 2);
        assert_eq!(c.models[1].dir, PathBuf::from("/y"));
        assert!(c.listen.ip().is_loopback());
        assert_eq!(c.max_connection_age, Some(Duration::from_secs(300)));
        let c = args(&["--model", "a=/x", "--max-connection-age-s", "0"]).expect("parses");
        assert_eq!(c.max_connection_age, None, "0 disables the age limit");
        assert_eq!(c.backend, Backend::Flex, "flex is the default backend");
    }

    #[test]
    fn a_backend_this_build_lacks_is_refused_naming_its_feature() {
        for (name, feature) in [("tch", "tch"), ("wgpu-cpu", "wgpu")] {
            let compiled = Backend::compiled().iter().any(|b| b.to_string() == name);
            let got = args(&["--model", "a=/x", "--backend", name]);
            if compiled {
                assert_eq!(got.expect("compiled in").backend.to_string(), name);
            } else {
                let err = got.expect_err("not compiled in");
                assert!(err.contains(&format!("--features {feature}")), "{err}");
            }
        }
    }

    #[test]
    fn bad_inputs_are_refused_with_reasons() {
        let cases: &[(&[&str], &str)] = &[
            (&[], "no models"),
            (&["--model", "nodir"], "NAME=BUNDLE_DIR"),
            (&["--model", "a=/x", "--model", "a=/y"], "given twice"),
            (&["--model", "a b=/x"], "letters, digits"),
            (&["--model", "a=/x", "--max-batch", "0"], "max_batch"),
            (
                &["--model", "a=/x", "--backend", "gpu"],
                "unknown backend `gpu`",
            ),
            (
                &["--model", "a=/x", "--backend", "flex:1"],
                "no device index",
            ),
            (
                &["--config", "/nonexistent/offdyn.json"],
                "/nonexistent/offdyn.json",
            ),
        ];
        for (argv, want) in cases {
            let err = args(argv).expect_err("must be refused");
            assert!(
                err.contains(want),
                "{argv:?}: `{err}` should mention `{want}`"
            );
        }
    }

    #[test]
    fn config_file_resolves_relative_dirs_and_denies_unknown_fields() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("models.json");
        std::fs::write(
            &path,
            r#"{"models": {"hop": "bundles/hop", "abs": "/abs"}}"#,
        )
        .expect("write");
        let models = read_config_file(&path).expect("reads");
        assert_eq!(models[0].name, "abs");
        assert_eq!(models[1].dir, dir.path().join("bundles/hop"));

        std::fs::write(&path, r#"{"models": {}, "modles": {}}"#).expect("write");
        let err = read_config_file(&path)
            .expect_err("unknown field")
            .to_string();
        assert!(err.contains("modles"), "{err}");
    }
}
