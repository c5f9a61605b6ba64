//! The gRPC layer: connections to one or more planning servers, `GetModel`, unary `Plan` calls,
//! `PlanStream` sessions, and the fail-over session the evaluation drives. prost types live
//! only in this module; everything public here speaks domain types.
//!
//! Several servers: each episode (or load-test controller) starts on server `i mod n` and stays
//! there while it works; a broken stream or an UNAVAILABLE answer moves it to the next server,
//! with exponential backoff, so stopping one server of several loses no episode.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use offdyn_proto::planner::v1 as pb;
use pb::planner_client::PlannerClient;
use serde::{Deserialize, Serialize};
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint};
use tonic::{Code, Request, Status, Streaming};

/// The canonical upper-case name of a gRPC code (one home: `offdyn_proto::code_name`).
pub use offdyn_proto::code_name;

use crate::ClientError;
use crate::context::Context;

/// How to reach the servers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConnectOptions {
    /// Server addresses (`http://host:port`; a bare `host:port` gets `http://`).
    pub servers: Vec<String>,
    /// Give up on a server that does not accept a connection within this time.
    pub connect_timeout: Duration,
    /// Give up on one plan (or on opening a stream) after this long.
    pub request_timeout: Duration,
    /// Bearer token sent as `authorization: Bearer TOKEN`, if the server requires one.
    #[serde(skip)]
    pub token: Option<String>,
    /// PEM file of the CA (or the self-signed certificate) to trust: connect over TLS. Bare
    /// `host:port` addresses then get `https://`; `http://` addresses are refused.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tls_ca: Option<PathBuf>,
    /// Server name to check the certificate against, when it differs from the address's host
    /// (e.g. connecting to an IP address with a certificate for `planner.example`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tls_domain: Option<String>,
}

impl ConnectOptions {
    /// Loopback default port, 5 s connect timeout, 30 s request timeout, no token.
    pub fn new(servers: Vec<String>) -> Self {
        ConnectOptions {
            servers,
            connect_timeout: Duration::from_secs(5),
            request_timeout: Duration::from_secs(30),
            token: None,
            tls_ca: None,
            tls_domain: None,
        }
    }
}

/// Static description of a served model, as `GetModel` reports it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RemoteModel {
    /// Name the server exposes it under.
    pub name: String,
    /// Kind: `diffusion_planner`, `value_guided_diffuser`, `policy` or `unspecified`.
    pub kind: String,
    /// Env variant it was trained for.
    pub env: String,
    /// Observation dimension.
    pub obs_dim: usize,
    /// Action dimension.
    pub act_dim: usize,
    /// Planning horizon.
    pub horizon: usize,
    /// Default denoising steps.
    pub default_steps: usize,
    /// Largest denoising steps a request may ask for.
    pub max_steps: usize,
    /// Default guidance weight.
    pub default_guidance: f32,
    /// Size preset.
    pub preset: String,
    /// Context set.
    pub context_set: String,
    /// Provenance from the bundle manifest (`null` if the server sent none or invalid JSON).
    pub provenance: serde_json::Value,
    /// Largest `candidates` a request may ask for.
    pub max_candidates: usize,
    /// Largest batch the server packs for this model.
    pub max_batch: usize,
}

/// Per-request changes to the model's sampling defaults (unset: the model's default).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Overrides {
    /// Classifier-free guidance weight.
    pub guidance: Option<f32>,
    /// Denoising steps.
    pub steps: Option<u32>,
    /// Noise seed.
    pub seed: Option<u64>,
    /// Candidate plans.
    pub candidates: Option<u32>,
    /// Reverse process (the model's default when unset).
    #[serde(default)]
    pub sampler: Option<SamplerName>,
    /// DDIM's eta in [0, 1]; only with `sampler = Ddim`.
    #[serde(default)]
    pub ddim_eta: Option<f32>,
    /// PlanStream only: warm-start from the stream's previous plan, re-noised to this
    /// diffusion step (see the proto's `warm_start_steps`).
    #[serde(default)]
    pub warm_start_steps: Option<u32>,
    /// Rows to shift the previous plan by (the server's default is 1).
    #[serde(default)]
    pub warm_start_shift: Option<u32>,
    /// Scale on the noise each reverse step adds, in [0, 10] (the model's when unset).
    #[serde(default)]
    pub noise_scale: Option<f32>,
    /// How the candidates become the plan (the model's when unset).
    #[serde(default)]
    pub candidate_rule: Option<CandidateRuleName>,
}

/// How the service makes a request's candidates one plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CandidateRuleName {
    /// The candidate with the highest dynamics score (Eq. 4).
    BestDynamicsScore,
    /// The mean of the candidates.
    Mean,
}

/// A reverse diffusion process the service offers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SamplerName {
    /// Ancestral DDPM.
    Ddpm,
    /// DDIM with `ddim_eta`.
    Ddim,
}

/// One plan request.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanInput {
    /// Model name.
    pub model: String,
    /// Current state.
    pub state: Vec<f32>,
    /// Context; the server's target context when `None`.
    pub context: Option<Context>,
    /// Sampling overrides.
    pub overrides: Overrides,
}

/// One plan, as the client uses it.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanOutput {
    /// The action to take now.
    pub action: Vec<f32>,
    /// Planned actions, `horizon` rows of `act_dim`.
    pub planned_actions: Vec<f32>,
    /// Rows of `planned_actions`.
    pub horizon: usize,
    /// Columns of `planned_actions`.
    pub act_dim: usize,
    /// Requests in the server batch this one ran in.
    pub batch_size: u32,
    /// Server-side time from arrival to response, microseconds.
    pub server_total_us: u64,
}

impl PlanOutput {
    /// The first `k` actions of the plan: the action to take now, then planned actions 1..k
    /// (fewer when the horizon is shorter).
    pub fn actions(&self, k: usize) -> Vec<Vec<f32>> {
        let mut out = vec![self.action.clone()];
        if self.act_dim > 0 {
            out.extend(
                self.planned_actions
                    .chunks_exact(self.act_dim)
                    .skip(1)
                    .take(k.saturating_sub(1))
                    .map(<[f32]>::to_vec),
            );
        }
        out
    }
}

/// Why one call failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{code}: {message}")]
pub struct CallError {
    /// gRPC status code name, e.g. `UNAVAILABLE`.
    pub code: String,
    /// Message.
    pub message: String,
    /// The stream or connection broke (not an in-band answer); the session must be reopened.
    pub broken: bool,
}

impl CallError {
    fn from_status(s: &Status, broken: bool) -> Self {
        CallError {
            code: code_name(s.code()).to_string(),
            message: status_message(s),
            broken,
        }
    }

    fn from_plan_error(e: &pb::PlanError) -> Self {
        CallError {
            code: code_name(Code::from_i32(e.code)).to_string(),
            message: e.message.clone(),
            broken: false,
        }
    }

    fn timeout(what: &str, after: Duration) -> Self {
        CallError {
            code: code_name(Code::DeadlineExceeded).to_string(),
            message: format!("no answer to {what} within {after:?}"),
            broken: true,
        }
    }

    /// Worth trying again (on this or another server): the server is unavailable, overloaded
    /// or timed out, or the connection broke.
    pub fn retryable(&self) -> bool {
        self.broken
            || matches!(
                self.code.as_str(),
                "UNAVAILABLE"
                    | "RESOURCE_EXHAUSTED"
                    | "DEADLINE_EXCEEDED"
                    | "ABORTED"
                    | "CANCELLED"
                    | "UNKNOWN"
            )
    }

    /// The next attempt should go to another server.
    pub fn switch_server(&self) -> bool {
        self.broken || self.code == "UNAVAILABLE"
    }
}

/// A status message, with the transport error chain when tonic hides it behind a source.
fn status_message(s: &Status) -> String {
    let mut msg = s.message().to_string();
    let mut source = std::error::Error::source(s);
    while let Some(e) = source {
        let text = e.to_string();
        if !msg.contains(&text) {
            msg = if msg.is_empty() {
                text
            } else {
                format!("{msg}: {text}")
            };
        }
        source = e.source();
    }
    msg
}

/// The TLS settings of `opts`: `None` for plaintext; the CA file is read (and must hold a
/// PEM certificate) before anything connects.
fn tls_config(opts: &ConnectOptions) -> Result<Option<ClientTlsConfig>, ClientError> {
    let Some(path) = &opts.tls_ca else {
        if opts.tls_domain.is_some() {
            return Err(ClientError::invalid(
                "--tls-domain",
                "needs --tls-ca (the certificate to trust)",
            ));
        }
        return Ok(None);
    };
    let pem = std::fs::read(path)
        .map_err(|e| ClientError::invalid("--tls-ca", format!("{}: {e}", path.display())))?;
    if !pem
        .windows(b"-----BEGIN CERTIFICATE-----".len())
        .any(|w| w == b"-----BEGIN CERTIFICATE-----")
    {
        return Err(ClientError::invalid(
            "--tls-ca",
            format!("{} holds no PEM certificate", path.display()),
        ));
    }
    let mut config = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(pem));
    if let Some(domain) = &opts.tls_domain {
        config = config.domain_name(domain.clone());
    }
    Ok(Some(config))
}

/// Adds the bearer token to every call.
#[derive(Clone)]
struct Auth(Option<MetadataValue<Ascii>>);

impl Interceptor for Auth {
    fn call(&mut self, mut request: Request<()>) -> Result<Request<()>, Status> {
        if let Some(v) = &self.0 {
            request.metadata_mut().insert("authorization", v.clone());
        }
        Ok(request)
    }
}

type Client = PlannerClient<InterceptedService<Channel, Auth>>;

/// One reachable server.
#[derive(Clone)]
struct Server {
    addr: String,
    client: Client,
}

/// Connections to every reachable server given.
#[derive(Clone)]
pub struct Pool {
    servers: Vec<Server>,
    unreachable: Vec<String>,
    request_timeout: Duration,
}

/// Normalize `host:port` to `http://host:port` and check it parses as a URI.
pub fn normalize_addr(addr: &str) -> Result<String, ClientError> {
    normalize_addr_for(addr, false)
}

/// Normalize `host:port` to `http://host:port` (`https://` when `tls`) and check it parses as
/// a URI; with `tls`, an `http://` address is refused (it would silently skip TLS).
pub fn normalize_addr_for(addr: &str, tls: bool) -> Result<String, ClientError> {
    let a = addr.trim();
    if a.is_empty() {
        return Err(ClientError::invalid("--server", "empty address"));
    }
    if tls && a.starts_with("http://") {
        return Err(ClientError::invalid(
            "--server",
            format!(
                "{addr:?} is plaintext http:// but --tls-ca asks for TLS; use https:// or host:port"
            ),
        ));
    }
    let full = if a.contains("://") {
        a.to_string()
    } else if tls {
        format!("https://{a}")
    } else {
        format!("http://{a}")
    };
    Endpoint::from_shared(full.clone()).map_err(|e| {
        ClientError::invalid("--server", format!("{addr:?} is not a valid address: {e}"))
    })?;
    Ok(full)
}

impl Pool {
    /// Connect to every server of `opts` at once, each within the connect timeout. Servers
    /// that cannot be reached are left out with a warning; none reachable is an error naming
    /// each address and why.
    pub async fn connect(opts: &ConnectOptions) -> Result<Pool, ClientError> {
        if opts.servers.is_empty() {
            return Err(ClientError::invalid(
                "--server",
                "give at least one server address",
            ));
        }
        let auth = match &opts.token {
            None => Auth(None),
            Some(t) => Auth(Some(format!("Bearer {t}").parse().map_err(|_| {
                ClientError::invalid("--token", "the token must be printable ASCII")
            })?)),
        };
        let tls = tls_config(opts)?;
        let mut tasks = tokio::task::JoinSet::new();
        for (i, raw) in opts.servers.iter().enumerate() {
            let addr = normalize_addr_for(raw, tls.is_some())?;
            let mut endpoint = Endpoint::from_shared(addr.clone())
                .map_err(|e| ClientError::invalid("--server", format!("{addr}: {e}")))?
                .connect_timeout(opts.connect_timeout)
                .tcp_nodelay(true)
                .http2_keep_alive_interval(Duration::from_secs(10))
                .keep_alive_timeout(Duration::from_secs(5));
            if let Some(tls) = &tls {
                endpoint = endpoint
                    .tls_config(tls.clone())
                    .map_err(|e| ClientError::invalid("--tls-ca", format!("{addr}: {e}")))?;
            }
            let limit = opts.connect_timeout;
            let auth = auth.clone();
            tasks.spawn(async move {
                // Connected means: TCP and HTTP/2 up and one ListModels answered, all within
                // the connect timeout (a socket that accepts but never answers is unreachable).
                let probe = async {
                    let channel = endpoint.connect().await.map_err(|e| error_chain(&e))?;
                    let mut client = PlannerClient::with_interceptor(channel.clone(), auth);
                    match client.list_models(pb::ListModelsRequest {}).await {
                        // UNAVAILABLE, or a status made on this side from a transport error
                        // (it carries the error as its source; e.g. plaintext to a TLS port):
                        // no gRPC server answered.
                        Err(s)
                            if s.code() == Code::Unavailable
                                || std::error::Error::source(&s).is_some() =>
                        {
                            Err(status_message(&s))
                        }
                        // Any other answer (even UNAUTHENTICATED) comes from a live server;
                        // GetModel reports it clearly.
                        _ => Ok(channel),
                    }
                };
                let r = match tokio::time::timeout(limit, probe).await {
                    Err(_) => Err(format!("no answer within the connect timeout {limit:?}")),
                    Ok(r) => r,
                };
                (i, addr, r)
            });
        }
        let mut results = Vec::new();
        while let Some(joined) = tasks.join_next().await {
            let r = joined.map_err(|e| ClientError::Unreachable {
                details: format!("connect task failed: {e}"),
            })?;
            results.push(r);
        }
        results.sort_by_key(|(i, _, _)| *i);
        let mut servers = Vec::new();
        let mut unreachable = Vec::new();
        for (_, addr, r) in results {
            match r {
                Ok(channel) => servers.push(Server {
                    addr,
                    client: PlannerClient::with_interceptor(channel, auth.clone()),
                }),
                Err(why) => {
                    tracing::warn!(server = %addr, %why, "server unreachable; leaving it out");
                    unreachable.push(format!("{addr}: {why}"));
                }
            }
        }
        if servers.is_empty() {
            return Err(ClientError::Unreachable {
                details: unreachable.join("; "),
            });
        }
        Ok(Pool {
            servers,
            unreachable,
            request_timeout: opts.request_timeout,
        })
    }

    /// Number of reachable servers.
    pub fn len(&self) -> usize {
        self.servers.len()
    }

    /// Whether no server is reachable (never true for a pool [`Pool::connect`] returned).
    pub fn is_empty(&self) -> bool {
        self.servers.is_empty()
    }

    /// Addresses of the reachable servers, in the order given.
    pub fn addrs(&self) -> Vec<String> {
        self.servers.iter().map(|s| s.addr.clone()).collect()
    }

    /// The servers given that could not be reached, with why.
    pub fn unreachable(&self) -> &[String] {
        &self.unreachable
    }

    /// Address of server `i mod len`.
    pub fn addr(&self, i: usize) -> &str {
        &self.servers[i % self.servers.len()].addr
    }

    /// `GetModel(name)` on every reachable server; they must all describe the same model
    /// (same kind, env, dims and horizon). Returns the first server's description.
    pub async fn get_model(&self, name: &str) -> Result<RemoteModel, ClientError> {
        let mut first: Option<RemoteModel> = None;
        for s in &self.servers {
            let mut client = s.client.clone();
            let call = format!("GetModel({name})");
            let req = pb::GetModelRequest {
                name: name.to_string(),
            };
            // A call that meets a closing connection (the server's GOAWAY at its max connection
            // age, or a restart) is tried again after a backoff: the channel reconnects on its
            // own, and a long sweep asks for its models again between points.
            let retry = RetryPolicy::default();
            let mut attempt = 0;
            let info = loop {
                match tokio::time::timeout(self.request_timeout, client.get_model(req.clone()))
                    .await
                {
                    Err(_) => {
                        return Err(ClientError::Server {
                            server: s.addr.clone(),
                            call,
                            code: "DEADLINE_EXCEEDED".into(),
                            message: format!("no answer within {:?}", self.request_timeout),
                        });
                    }
                    Ok(Err(status)) => {
                        let e = CallError::from_status(&status, false);
                        if e.retryable() && attempt < retry.attempts {
                            let wait = retry.backoff(attempt);
                            tracing::debug!(error = %e, ?wait, server = %s.addr, "retrying GetModel");
                            tokio::time::sleep(wait).await;
                            attempt += 1;
                            continue;
                        }
                        return Err(ClientError::Server {
                            server: s.addr.clone(),
                            call,
                            code: e.code,
                            message: e.message,
                        });
                    }
                    Ok(Ok(resp)) => break to_remote_model(resp.into_inner()),
                }
            };
            match &first {
                None => first = Some(info),
                Some(f) => {
                    let key = |m: &RemoteModel| {
                        (
                            m.kind.clone(),
                            m.env.clone(),
                            m.obs_dim,
                            m.act_dim,
                            m.horizon,
                        )
                    };
                    if key(f) != key(&info) {
                        return Err(ClientError::invalid(
                            "--server",
                            format!(
                                "servers disagree about model `{name}`: {} serves {} for {} ({}x{}, horizon {}), {} serves {} for {} ({}x{}, horizon {})",
                                self.servers[0].addr,
                                f.kind,
                                f.env,
                                f.obs_dim,
                                f.act_dim,
                                f.horizon,
                                s.addr,
                                info.kind,
                                info.env,
                                info.obs_dim,
                                info.act_dim,
                                info.horizon
                            ),
                        ));
                    }
                }
            }
        }
        first.ok_or_else(|| ClientError::Unreachable {
            details: "no servers".into(),
        })
    }

    /// One unary `Plan` call on server `i mod len`, within the request timeout.
    pub async fn plan(&self, i: usize, input: &PlanInput) -> Result<PlanOutput, CallError> {
        let mut client = self.servers[i % self.servers.len()].client.clone();
        let req = to_request(input, String::new());
        match tokio::time::timeout(self.request_timeout, client.plan(req)).await {
            Err(_) => Err(CallError::timeout("Plan", self.request_timeout)),
            Ok(Err(status)) => Err(CallError::from_status(&status, false)),
            Ok(Ok(resp)) => Ok(from_response(resp.into_inner())),
        }
    }

    /// Open a `PlanStream` on server `i mod len`.
    pub async fn open_session(&self, i: usize) -> Result<Session, CallError> {
        let server = i % self.servers.len();
        let mut client = self.servers[server].client.clone();
        let (tx, rx) = mpsc::channel::<pb::PlanRequest>(1);
        let opened = tokio::time::timeout(
            self.request_timeout,
            client.plan_stream(ReceiverStream::new(rx)),
        )
        .await;
        let inbound = match opened {
            Err(_) => {
                return Err(CallError::timeout(
                    "opening PlanStream",
                    self.request_timeout,
                ));
            }
            Ok(Err(status)) => return Err(CallError::from_status(&status, true)),
            Ok(Ok(resp)) => resp.into_inner(),
        };
        Ok(Session {
            server,
            tx,
            inbound,
            next_id: 0,
            timeout: self.request_timeout,
        })
    }
}

/// The messages of an error and its sources, joined.
fn error_chain(e: &dyn std::error::Error) -> String {
    let mut parts = vec![e.to_string()];
    let mut source = e.source();
    while let Some(s) = source {
        let text = s.to_string();
        if !parts.iter().any(|p| p.contains(&text)) {
            parts.push(text);
        }
        source = s.source();
    }
    parts.join(": ")
}

/// An open `PlanStream`: one request, one answer, in order.
pub struct Session {
    server: usize,
    tx: mpsc::Sender<pb::PlanRequest>,
    inbound: Streaming<pb::PlanStreamResponse>,
    next_id: u64,
    timeout: Duration,
}

impl Session {
    /// Index of the server this stream runs on.
    pub fn server(&self) -> usize {
        self.server
    }

    /// Send one request and wait for its answer (within the request timeout).
    pub async fn plan(&mut self, input: &PlanInput) -> Result<PlanOutput, CallError> {
        let id = self.next_id.to_string();
        self.next_id += 1;
        let broken = |message: String| CallError {
            code: "UNAVAILABLE".into(),
            message,
            broken: true,
        };
        if self.tx.send(to_request(input, id.clone())).await.is_err() {
            return Err(broken("PlanStream request channel closed".into()));
        }
        match tokio::time::timeout(self.timeout, self.inbound.message()).await {
            Err(_) => Err(CallError::timeout("a PlanStream request", self.timeout)),
            Ok(Err(status)) => Err(CallError::from_status(&status, true)),
            Ok(Ok(None)) => Err(broken("the server closed the PlanStream".into())),
            Ok(Ok(Some(msg))) => {
                if msg.request_id != id {
                    return Err(broken(format!(
                        "PlanStream answer for request {:?} while waiting for {id:?}",
                        msg.request_id
                    )));
                }
                match msg.outcome {
                    Some(pb::plan_stream_response::Outcome::Plan(p)) => Ok(from_response(p)),
                    Some(pb::plan_stream_response::Outcome::Error(e)) => {
                        Err(CallError::from_plan_error(&e))
                    }
                    None => Err(broken(
                        "PlanStream answer with neither plan nor error".into(),
                    )),
                }
            }
        }
    }
}

/// Retry policy: exponential backoff from `base`, doubling up to `max`, at most `attempts`
/// retries after the first try.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RetryPolicy {
    /// Retries after the first attempt.
    pub attempts: u32,
    /// First backoff.
    pub base: Duration,
    /// Largest backoff.
    pub max: Duration,
}

impl Default for RetryPolicy {
    fn default() -> Self {
        RetryPolicy {
            attempts: 6,
            base: Duration::from_millis(50),
            max: Duration::from_secs(2),
        }
    }
}

impl RetryPolicy {
    /// Backoff before retry number `n` (0-based).
    pub fn backoff(&self, n: u32) -> Duration {
        let factor = 1u32.checked_shl(n.min(20)).unwrap_or(u32::MAX);
        self.base.saturating_mul(factor).min(self.max)
    }
}

/// What a [`FailoverSession`] counted.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SessionStats {
    /// Successful plans.
    pub plans: u64,
    /// Retried attempts.
    pub retries: u64,
    /// Times the session moved to another server.
    pub failovers: u64,
    /// Client-observed latency of each successful plan (microseconds).
    pub latencies_us: Vec<u64>,
    /// Sum of the server batch sizes of the successful plans.
    pub batch_size_sum: u64,
}

/// A `PlanStream` that survives its server: retries with backoff on UNAVAILABLE, overload and
/// broken streams, moving to the next server of the pool when the current one is gone.
pub struct FailoverSession {
    pool: Pool,
    server: usize,
    session: Option<Session>,
    retry: RetryPolicy,
    /// Counters.
    pub stats: SessionStats,
    servers_used: Vec<usize>,
}

impl FailoverSession {
    /// A session that starts on server `start mod len` (opened lazily on the first plan).
    pub fn new(pool: Pool, start: usize, retry: RetryPolicy) -> Self {
        let server = start % pool.len();
        FailoverSession {
            pool,
            server,
            session: None,
            retry,
            stats: SessionStats::default(),
            servers_used: Vec::new(),
        }
    }

    /// Addresses of the servers that answered at least one plan of this session.
    pub fn servers_used(&self) -> Vec<String> {
        self.servers_used
            .iter()
            .map(|&i| self.pool.addr(i).to_string())
            .collect()
    }

    /// Plan once, retrying as the policy allows; the last error when every attempt failed or
    /// the error is not retryable.
    pub async fn plan(&mut self, input: &PlanInput) -> Result<PlanOutput, CallError> {
        let mut attempt = 0u32;
        loop {
            let started = Instant::now();
            let result = match &mut self.session {
                Some(s) => s.plan(input).await,
                None => match self.pool.open_session(self.server).await {
                    Ok(s) => {
                        let s = self.session.insert(s);
                        s.plan(input).await
                    }
                    Err(e) => Err(e),
                },
            };
            match result {
                Ok(out) => {
                    self.stats.plans += 1;
                    self.stats
                        .latencies_us
                        .push(u64::try_from(started.elapsed().as_micros()).unwrap_or(u64::MAX));
                    self.stats.batch_size_sum += u64::from(out.batch_size);
                    if !self.servers_used.contains(&self.server) {
                        self.servers_used.push(self.server);
                    }
                    return Ok(out);
                }
                Err(e) if !e.retryable() || attempt >= self.retry.attempts => return Err(e),
                Err(e) => {
                    if e.switch_server() {
                        self.session = None;
                        if self.pool.len() > 1 {
                            self.server = (self.server + 1) % self.pool.len();
                            self.stats.failovers += 1;
                        }
                    }
                    let wait = self.retry.backoff(attempt);
                    tracing::debug!(error = %e, ?wait, server = self.pool.addr(self.server), "retrying plan");
                    self.stats.retries += 1;
                    attempt += 1;
                    tokio::time::sleep(wait).await;
                }
            }
        }
    }
}

fn to_request(input: &PlanInput, request_id: String) -> pb::PlanRequest {
    let o = input.overrides;
    let any_override = o != Overrides::default();
    pb::PlanRequest {
        model: input.model.clone(),
        state: input.state.clone(),
        context: input.context.map(|Context([r, ds, ic])| pb::Context {
            r#return: r,
            dynamics_score: ds,
            inverse_context: ic,
        }),
        overrides: any_override.then_some(pb::Overrides {
            guidance_weight: o.guidance,
            denoising_steps: o.steps,
            seed: o.seed,
            candidates: o.candidates,
            sampler: o.sampler.map(|s| match s {
                SamplerName::Ddpm => pb::Sampler::Ddpm as i32,
                SamplerName::Ddim => pb::Sampler::Ddim as i32,
            }),
            ddim_eta: o.ddim_eta,
            warm_start_steps: o.warm_start_steps,
            warm_start_shift: o.warm_start_shift,
            noise_scale: o.noise_scale,
            candidate_rule: o.candidate_rule.map(|r| match r {
                CandidateRuleName::BestDynamicsScore => pb::CandidateRule::BestDynamicsScore as i32,
                CandidateRuleName::Mean => pb::CandidateRule::Mean as i32,
            }),
        }),
        request_id,
    }
}

fn from_response(p: pb::PlanResponse) -> PlanOutput {
    PlanOutput {
        action: p.action,
        planned_actions: p.planned_actions,
        horizon: p.horizon as usize,
        act_dim: p.act_dim as usize,
        batch_size: p.batch_size,
        server_total_us: p.timings.map(|t| t.total_us).unwrap_or(0),
    }
}

fn kind_name(kind: i32) -> &'static str {
    match pb::ModelKind::try_from(kind) {
        Ok(pb::ModelKind::DiffusionPlanner) => "diffusion_planner",
        Ok(pb::ModelKind::ValueGuidedDiffuser) => "value_guided_diffuser",
        Ok(pb::ModelKind::Policy) => "policy",
        Ok(pb::ModelKind::Unspecified) | Err(_) => "unspecified",
    }
}

fn to_remote_model(m: pb::ModelInfo) -> RemoteModel {
    RemoteModel {
        kind: kind_name(m.kind).to_string(),
        provenance: serde_json::from_str(&m.provenance_json).unwrap_or(serde_json::Value::Null),
        name: m.name,
        env: m.env,
        obs_dim: m.obs_dim as usize,
        act_dim: m.act_dim as usize,
        horizon: m.horizon as usize,
        default_steps: m.default_steps as usize,
        max_steps: m.max_steps as usize,
        default_guidance: m.default_guidance,
        preset: m.preset,
        context_set: m.context_set,
        max_candidates: m.max_candidates as usize,
        max_batch: m.max_batch as usize,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_get_a_scheme_and_bad_ones_are_refused() {
        assert_eq!(
            normalize_addr("127.0.0.1:50051").expect("valid"),
            "http://127.0.0.1:50051"
        );
        assert_eq!(
            normalize_addr("http://[::1]:1").expect("valid"),
            "http://[::1]:1"
        );
        assert!(normalize_addr("").is_err());
        assert!(normalize_addr("http://exa mple:1").is_err());
    }

    #[test]
    fn backoff_doubles_up_to_the_cap() {
        let p = RetryPolicy::default();
        assert_eq!(p.backoff(0), Duration::from_millis(50));
        assert_eq!(p.backoff(2), Duration::from_millis(200));
        assert_eq!(p.backoff(10), Duration::from_secs(2));
        assert_eq!(p.backoff(u32::MAX), Duration::from_secs(2));
    }

    #[test]
    fn k_actions_come_from_the_plan_after_the_first() {
        let p = PlanOutput {
            action: vec![9.0, 9.0],
            planned_actions: vec![1.0, 1.0, 2.0, 2.0, 3.0, 3.0],
            horizon: 3,
            act_dim: 2,
            batch_size: 1,
            server_total_us: 0,
        };
        assert_eq!(p.actions(1), vec![vec![9.0, 9.0]]);
        assert_eq!(p.actions(2), vec![vec![9.0, 9.0], vec![2.0, 2.0]]);
        assert_eq!(p.actions(10).len(), 3);
    }

    #[test]
    fn retry_classification() {
        let e = |code: &str, broken| CallError {
            code: code.into(),
            message: String::new(),
            broken,
        };
        assert!(e("UNAVAILABLE", false).retryable() && e("UNAVAILABLE", false).switch_server());
        assert!(
            e("RESOURCE_EXHAUSTED", false).retryable()
                && !e("RESOURCE_EXHAUSTED", false).switch_server()
        );
        assert!(!e("INVALID_ARGUMENT", false).retryable());
        assert!(e("INTERNAL", true).retryable() && e("INTERNAL", true).switch_server());
    }
}
