//! `offdyn-client`: drive MuJoCo target envs through the planning service. See `--help`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context as _;
use clap::{Args, Parser, Subcommand};
use offdyn_client::bench::{self, run_bench};
use offdyn_client::context::{Context, SweepSchedule};
use offdyn_client::eval::{self, EvalConfig, check_env_in, prepare, run_eval};
use offdyn_client::grpc::{
    CandidateRuleName, ConnectOptions, Overrides, Pool, RetryPolicy, SamplerName,
};
use offdyn_client::load::{self, LoadConfig, LoadMode, Stop, parse_duration, run_load};
use offdyn_client::output::{unix_time, write_json_atomic};
use offdyn_client::sweep::{self, PAPER_MASSES, SweepConfig, SweepModel, run_sweep};

/// Exit status when the command ran but some episodes failed.
const EXIT_EPISODES_FAILED: u8 = 3;

#[derive(Debug, Parser)]
#[command(
    name = "offdyn-client",
    version,
    about = "Drive MuJoCo target environments through an offdyn planning server.",
    long_about = "Drive MuJoCo target environments through an offdyn planning server \
        (offdyn.planner.v1.Planner), as a remote controller would.\n\n\
        eval: closed-loop episodes, many at once so the server batches them.\n\
        sweep: the paper's HalfCheetah mass sweep (Section V-D, Figure 3).\n\
        load: synthetic controllers; throughput, latency percentiles, status codes.\n\
        bench: env steps per second at several concurrency levels.\n\n\
        Exit status: 0 = success, 1 = error (nothing or only part was run), 3 = the run \
        finished but some episodes failed (see the summary)."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Log filter (tracing EnvFilter syntax), e.g. `info` or `offdyn_client=debug`.
    #[arg(long, global = true, env = "OFFDYN_LOG", default_value = "warn")]
    log: String,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run N episodes per seed of an env variant through the service; write per-episode
    /// JSONL and summary.json.
    Eval(EvalArgs),
    /// HalfCheetah total-mass sweep (paper Section V-D): evaluate each model at every mass
    /// with the context interpolated between the target and source contexts; plot mean
    /// return against mass.
    Sweep(SweepArgs),
    /// Load test: C synthetic controllers for a duration or a number of requests.
    Load(LoadArgs),
    /// Evaluation throughput (env steps/s) at several numbers of concurrent episodes.
    Bench(BenchArgs),
}

#[derive(Debug, Args)]
struct ServerArgs {
    /// Planning server address; repeat or comma-separate for several (episodes are spread
    /// over them and move to another one when theirs fails). Only these addresses are used.
    #[arg(
        long = "server",
        env = "OFFDYN_SERVER",
        value_delimiter = ',',
        default_value = "http://127.0.0.1:50051"
    )]
    servers: Vec<String>,
    /// Give up on a server that accepts no connection within this time (e.g. 5s, 500ms).
    #[arg(long, default_value = "5s", value_parser = parse_dur)]
    connect_timeout: Duration,
    /// Give up on one plan request after this time.
    #[arg(long, default_value = "30s", value_parser = parse_dur)]
    request_timeout: Duration,
    /// Bearer token for a server started with --auth-token.
    #[arg(long, env = "OFFDYN_AUTH_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// Connect over TLS, trusting the CA (or self-signed server certificate) in this PEM file;
    /// host:port addresses then mean https://host:port.
    #[arg(long, env = "OFFDYN_TLS_CA", value_name = "PEM")]
    tls_ca: Option<std::path::PathBuf>,
    /// Name to verify the server certificate against, if not the address's host (e.g. when
    /// connecting by IP address).
    #[arg(
        long,
        env = "OFFDYN_TLS_DOMAIN",
        value_name = "NAME",
        requires = "tls_ca"
    )]
    tls_domain: Option<String>,
}

impl ServerArgs {
    fn options(&self) -> ConnectOptions {
        ConnectOptions {
            servers: self.servers.clone(),
            connect_timeout: self.connect_timeout,
            request_timeout: self.request_timeout,
            token: self.token.clone(),
            tls_ca: self.tls_ca.clone(),
            tls_domain: self.tls_domain.clone(),
        }
    }
}

#[derive(Debug, Args)]
struct EpisodeArgs {
    /// Episodes per seed.
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Seeds (comma-separated); episode e of seed s resets with seed s*1000000+e.
    #[arg(long, value_delimiter = ',', default_value = "0")]
    seeds: Vec<u64>,
    /// Episodes running at once (each its own PlanStream).
    #[arg(long, default_value_t = 8)]
    concurrency: usize,
    /// Actions executed per plan: the planned action, then the next k-1 planned actions.
    #[arg(long, default_value_t = 1)]
    actions_per_plan: usize,
    /// Cut episodes after this many steps (the env's own limit is 1000).
    #[arg(long, default_value_t = 1000)]
    max_steps: usize,
    #[command(flatten)]
    sampling: SamplingArgs,
    /// Retries of a failing plan (exponential backoff from 50 ms to 2 s, switching servers
    /// on UNAVAILABLE or a broken stream); then the episode is reported failed.
    #[arg(long, default_value_t = 6)]
    retries: u32,
}

#[derive(Debug, Args)]
struct SamplingArgs {
    /// Classifier-free guidance weight (default: the model's).
    #[arg(long)]
    guidance: Option<f32>,
    /// Denoising steps (default: the model's).
    #[arg(long)]
    denoising_steps: Option<u32>,
    /// Candidate plans per request (default: the model's).
    #[arg(long)]
    candidates: Option<u32>,
    /// Fixed noise seed for every plan (default: derived from the episode and step).
    #[arg(long)]
    noise_seed: Option<u64>,
    /// Reverse process: ddpm (ancestral) or ddim (deterministic with --ddim-eta 0); default:
    /// the model's (its bundle manifest's guidance.sampler).
    #[arg(long, value_enum)]
    sampler: Option<SamplerArg>,
    /// DDIM's eta in [0, 1] (0: no noise after the initial draw; 1: the DDPM process).
    /// Needs --sampler ddim.
    #[arg(long, requires = "sampler")]
    ddim_eta: Option<f32>,
    /// Warm start (PlanStream only: eval and load --mode stream): plan from the stream's
    /// previous plan shifted forward, re-noised to this diffusion step and denoised from there
    /// with min(--denoising-steps, N) steps; 0 reuses the shifted plan without denoising.
    #[arg(long, value_name = "N")]
    warm_start_steps: Option<u32>,
    /// Scale on the noise each reverse step adds, in [0, 10] (0: every step lands on its
    /// posterior mean; 1: the DDPM process); default: the model's (GetModel's
    /// default_noise_scale, its bundle manifest's diffusion.noise_scale).
    #[arg(long, value_parser = parse_noise_scale)]
    noise_scale: Option<f32>,
    /// How a request's --candidates become its plan: best-dynamics-score (the candidate the
    /// classifier scores highest, Eq. 4) or mean (their mean); default: the model's (GetModel's
    /// default_candidate_rule, its bundle manifest's guidance.candidate_rule).
    #[arg(long, value_enum)]
    candidate_rule: Option<CandidateRuleArg>,
}

/// `--candidate-rule` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum CandidateRuleArg {
    /// The candidate with the highest dynamics score (Eq. 4).
    BestDynamicsScore,
    /// The mean of the candidates.
    Mean,
}

/// `--noise-scale`: a finite number in [0, 10].
fn parse_noise_scale(s: &str) -> Result<f32, String> {
    let v: f32 = s
        .parse()
        .map_err(|e| format!("`{s}` is not a number: {e}"))?;
    if v.is_finite() && (0.0..=10.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{v} is outside [0, 10]"))
    }
}

/// `--sampler` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum SamplerArg {
    /// Ancestral DDPM over the (respaced) trained schedule.
    Ddpm,
    /// DDIM over a strided subsequence of the trained schedule.
    Ddim,
}

impl SamplingArgs {
    fn overrides(&self) -> Overrides {
        Overrides {
            guidance: self.guidance,
            steps: self.denoising_steps,
            seed: self.noise_seed,
            candidates: self.candidates,
            sampler: self.sampler.map(|s| match s {
                SamplerArg::Ddpm => SamplerName::Ddpm,
                SamplerArg::Ddim => SamplerName::Ddim,
            }),
            ddim_eta: self.ddim_eta,
            warm_start_steps: self.warm_start_steps,
            warm_start_shift: None,
            noise_scale: self.noise_scale,
            candidate_rule: self.candidate_rule.map(|r| match r {
                CandidateRuleArg::BestDynamicsScore => CandidateRuleName::BestDynamicsScore,
                CandidateRuleArg::Mean => CandidateRuleName::Mean,
            }),
        }
    }
}

impl EpisodeArgs {
    fn config(&self, model: &str, env: &str, context: Option<Context>) -> EvalConfig {
        EvalConfig {
            model: model.to_string(),
            env: env.to_string(),
            episodes_per_seed: self.episodes,
            seeds: self.seeds.clone(),
            concurrency: self.concurrency,
            actions_per_plan: self.actions_per_plan,
            max_steps: self.max_steps,
            context,
            overrides: self.sampling.overrides(),
            retry: RetryPolicy {
                attempts: self.retries,
                ..RetryPolicy::default()
            },
            variants: None,
        }
    }
}

#[derive(Debug, Args)]
struct EvalArgs {
    #[command(flatten)]
    server: ServerArgs,
    /// Model name on the server (see ListModels).
    #[arg(long)]
    model: String,
    /// Env variant, e.g. hopper-foot-friction, halfcheetah-mass-9, hopper-gravity-0.5, or one
    /// defined in the --variants file (its state and action sizes must match the model's).
    #[arg(long)]
    env: String,
    /// A variants file (JSON, the schema of envs/variants.json, docs/variants.md) whose
    /// variants --env may name, on top of the built-in ones.
    #[arg(long, value_name = "FILE")]
    variants: Option<PathBuf>,
    #[command(flatten)]
    episodes: EpisodeArgs,
    /// Context r,ds,ic sent with every plan (default: the server's target context 1,1,0).
    #[arg(long, value_parser = parse_context)]
    context: Option<Context>,
    /// Run directory (default runs/eval-ENV-MODEL-UNIXTIME).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Reuse a run directory that already holds a summary.json.
    #[arg(long)]
    overwrite: bool,
    /// No progress bar.
    #[arg(long)]
    no_progress: bool,
}

#[derive(Debug, Args)]
struct SweepArgs {
    #[command(flatten)]
    server: ServerArgs,
    /// A model to sweep, as NAME or LABEL=NAME (the legend label); repeat for several lines.
    #[arg(long = "model", required = true, value_parser = parse_sweep_model)]
    models: Vec<SweepModel>,
    /// Total masses in kg (default 3..14, the paper's).
    #[arg(long, value_delimiter = ',')]
    masses: Vec<f64>,
    /// Context at (and below) the target mass: r,ds,ic.
    #[arg(long, default_value = "1,1,0", value_parser = parse_context)]
    target_context: Context,
    /// Context at (and above) the source mass: r,ds,ic. The default's inverse context 0.5 is
    /// a placeholder: pass the value measured on the source windows when known.
    #[arg(long, default_value = "1,-1,0.5", value_parser = parse_context)]
    source_context: Context,
    /// Mass of the target domain (kg).
    #[arg(long, default_value_t = 7.0)]
    target_mass: f64,
    /// Mass of the source domain (kg).
    #[arg(long, default_value_t = 14.0)]
    source_mass: f64,
    #[command(flatten)]
    episodes: EpisodeArgs,
    /// Run directory (default runs/sweep-UNIXTIME).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Reuse a run directory that already holds a sweep.
    #[arg(long)]
    overwrite: bool,
    /// No progress bars.
    #[arg(long)]
    no_progress: bool,
}

#[derive(Debug, Args)]
struct LoadArgs {
    #[command(flatten)]
    server: ServerArgs,
    /// Model name on the server.
    #[arg(long)]
    model: String,
    /// Controllers sending requests at once (each waits for its answer before the next).
    #[arg(long, default_value_t = 8)]
    concurrency: usize,
    /// Stop after this long (e.g. 30s, 2m).
    #[arg(long, value_parser = parse_dur, conflicts_with = "requests", required_unless_present = "requests")]
    duration: Option<Duration>,
    /// Stop after this many requests in total.
    #[arg(long)]
    requests: Option<u64>,
    /// Unary Plan calls or one PlanStream per controller.
    #[arg(long, value_enum, default_value_t = LoadMode::Unary)]
    mode: LoadMode,
    /// Seed of the random states.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// States are uniform in [-scale, scale] per dimension.
    #[arg(long, default_value_t = 1.0)]
    state_scale: f32,
    /// Context r,ds,ic (default: the server's target context).
    #[arg(long, value_parser = parse_context)]
    context: Option<Context>,
    #[command(flatten)]
    sampling: SamplingArgs,
    /// Also write the report as JSON here.
    #[arg(long)]
    json_out: Option<PathBuf>,
}

#[derive(Debug, Args)]
struct BenchArgs {
    #[command(flatten)]
    server: ServerArgs,
    /// Model name on the server.
    #[arg(long)]
    model: String,
    /// Env variant (default: the one the model was trained for).
    #[arg(long)]
    env: Option<String>,
    /// A variants file (docs/variants.md) whose variants --env (or the model's env) may name.
    #[arg(long, value_name = "FILE")]
    variants: Option<PathBuf>,
    /// Concurrency levels; each runs that many episodes at once.
    #[arg(long, value_delimiter = ',', default_value = "1,8,32")]
    levels: Vec<usize>,
    /// Steps per episode (HalfCheetah never terminates early, so every episode runs this long).
    #[arg(long, default_value_t = 200)]
    max_steps: usize,
    #[command(flatten)]
    sampling: SamplingArgs,
    /// Also write the report as JSON here.
    #[arg(long)]
    json_out: Option<PathBuf>,
}

fn parse_dur(s: &str) -> Result<Duration, String> {
    parse_duration(s).map_err(|e| e.to_string())
}

fn parse_context(s: &str) -> Result<Context, String> {
    s.parse()
        .map_err(|e: offdyn_client::ClientError| e.to_string())
}

fn parse_sweep_model(s: &str) -> Result<SweepModel, String> {
    s.parse()
        .map_err(|e: offdyn_client::ClientError| e.to_string())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let filter = tracing_subscriber::EnvFilter::try_new(&cli.log)
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    match runtime.block_on(run(cli.command)) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

async fn run(command: Command) -> anyhow::Result<ExitCode> {
    match command {
        Command::Eval(a) => {
            let mut config = a.episodes.config(&a.model, &a.env, a.context);
            config.variants = a.variants.clone();
            config.validate()?;
            // The env (and the variants file) is checked before any connection is made.
            check_env_in(&a.env, a.variants.as_deref())?;
            let pool = Pool::connect(&a.server.options()).await?;
            let prepared = prepare(&pool, &config).await?;
            let out = a.out.unwrap_or_else(|| eval::default_out(&a.env, &a.model));
            let summary = run_eval(&pool, &prepared, &config, &out, a.overwrite, !a.no_progress)
                .await
                .with_context(|| format!("evaluation into {}", out.display()))?;
            print!("{}", eval::report(&summary, Some(&out)));
            Ok(if summary.episodes.failed > 0 {
                ExitCode::from(EXIT_EPISODES_FAILED)
            } else {
                ExitCode::SUCCESS
            })
        }
        Command::Sweep(a) => {
            let masses = if a.masses.is_empty() {
                PAPER_MASSES.to_vec()
            } else {
                a.masses.clone()
            };
            let first = a
                .models
                .first()
                .map(|m| m.model.clone())
                .unwrap_or_default();
            let config = SweepConfig {
                models: a.models.clone(),
                masses,
                schedule: SweepSchedule {
                    target_mass: a.target_mass,
                    source_mass: a.source_mass,
                    target: a.target_context,
                    source: a.source_context,
                },
                eval: a.episodes.config(&first, "halfcheetah", None),
            };
            config.validate()?;
            let pool = Pool::connect(&a.server.options()).await?;
            let out = a
                .out
                .unwrap_or_else(|| PathBuf::from("runs").join(format!("sweep-{}", unix_time())));
            let result = run_sweep(&pool, &config, &out, a.overwrite, !a.no_progress)
                .await
                .with_context(|| format!("sweep into {}", out.display()))?;
            print!("{}", sweep::report(&result, &out));
            let failed: usize = result.points.iter().map(|p| p.failed).sum();
            Ok(if failed > 0 {
                ExitCode::from(EXIT_EPISODES_FAILED)
            } else {
                ExitCode::SUCCESS
            })
        }
        Command::Load(a) => {
            let stop = match (a.duration, a.requests) {
                (Some(d), _) => Stop::Duration(d),
                (None, Some(n)) => Stop::Requests(n),
                (None, None) => anyhow::bail!("give --duration or --requests"),
            };
            let config = LoadConfig {
                model: a.model.clone(),
                concurrency: a.concurrency,
                stop,
                seed: a.seed,
                mode: a.mode,
                state_scale: a.state_scale,
                context: a.context,
                overrides: a.sampling.overrides(),
            };
            config.validate()?;
            let pool = Pool::connect(&a.server.options()).await?;
            let report = run_load(&pool, &config).await?;
            print!("{}", load::report(&report));
            if let Some(path) = &a.json_out {
                write_json_atomic(path, &report)?;
                println!("wrote {}", path.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench(a) => {
            let pool = Pool::connect(&a.server.options()).await?;
            let env = match &a.env {
                Some(e) => e.clone(),
                None => pool.get_model(&a.model).await?.env,
            };
            let mut config = EvalConfig::new(&a.model, &env);
            config.variants = a.variants.clone();
            config.max_steps = a.max_steps;
            config.overrides = a.sampling.overrides();
            let prepared = prepare(&pool, &config).await?;
            let report = run_bench(&pool, &prepared, &config, &a.levels).await?;
            print!("{}", bench::report(&report));
            if let Some(path) = &a.json_out {
                write_json_atomic(path, &report)?;
                println!("wrote {}", path.display());
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}
