//! Figure 3 on finished grid runs. The method (`ours`) and CQL+FT (`cql-ft`) trained on
//! halfcheetah-total-mass (source 14 kg, target 7 kg) are served together by one in-process
//! server and evaluated by `offdyn_client::run_sweep` at every total mass 3..14 kg, with the
//! method's context interpolated between the target and source contexts (the client's
//! `SweepSchedule`).

use std::path::{Path, PathBuf};

use offdyn_client::sweep::PAPER_MASSES;
use offdyn_client::{
    ConnectOptions, EvalConfig, Pool, SweepConfig, SweepModel, SweepResult, SweepSchedule,
    run_sweep,
};
use offdyn_server::{ModelSource, RunningServer, ServerConfig};

use crate::error::{Context as _, LabError, Result, bail};
use crate::grid::RunKey;
use crate::method::Method;
use crate::rundir::{RunSummary, SUMMARY_FILE, read_json};

/// The setting of Figure 3.
pub const SWEEP_SETTING: &str = "halfcheetah-total-mass";

/// What to sweep and how long (the flags of `offdyn experiment sweep`).
#[derive(Debug, Clone)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct SweepOptions {
    /// Directory of the grid's run directories (holding the finished halfcheetah-total-mass
    /// runs of `ours` and `cql-ft`).
    #[cfg_attr(feature = "clap", arg(long, value_name = "DIR"))]
    pub runs_dir: PathBuf,
    /// Training seed of the runs to sweep.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 0))]
    pub seed: u64,
    /// Evaluation seeds at each mass.
    #[cfg_attr(
        feature = "clap",
        arg(long, value_delimiter = ',', default_value = "0")
    )]
    pub eval_seeds: Vec<u64>,
    /// Episodes per evaluation seed at each mass.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 2))]
    pub episodes: usize,
    /// Output directory [default: <runs-dir>/sweep-halfcheetah-total-mass-seed<k>].
    #[cfg_attr(feature = "clap", arg(long, value_name = "DIR"))]
    pub out: Option<PathBuf>,
}

impl SweepOptions {
    /// The output directory these options write to.
    pub fn out_dir(&self) -> PathBuf {
        self.out.clone().unwrap_or_else(|| {
            self.runs_dir
                .join(format!("sweep-{SWEEP_SETTING}-seed{}", self.seed))
        })
    }
}

/// The bundle each swept method's finished run serves.
fn bundles(runs_dir: &Path, seed: u64) -> Result<Vec<(Method, PathBuf)>> {
    let mut models = Vec::new();
    for m in [Method::Ours, Method::CqlFt] {
        let key = RunKey {
            setting: SWEEP_SETTING.into(),
            method: m,
            seed,
        };
        let dir = runs_dir.join(key.dir_name());
        let summary_path = dir.join(SUMMARY_FILE);
        if !summary_path.is_file() {
            bail!(
                "{} is not finished (no {}); run it with `offdyn experiment run` first",
                dir.display(),
                summary_path.display()
            );
        }
        let s: RunSummary = read_json(&summary_path)?;
        models.push((m, dir.join(&s.bundle)));
    }
    Ok(models)
}

/// Sweeps the finished runs into [`SweepOptions::out_dir`] (`points.json`, `sweep.png`).
pub fn sweep(a: &SweepOptions) -> Result<SweepResult> {
    let models = bundles(&a.runs_dir, a.seed)?;
    let out = a.out_dir();
    let masses = PAPER_MASSES.to_vec();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    rt.block_on(async {
        let mut cfg = ServerConfig::new(
            models
                .iter()
                .map(|(m, dir)| ModelSource {
                    name: m.name().to_string(),
                    dir: dir.clone(),
                })
                .collect(),
        );
        cfg.metrics_listen = None;
        let server = RunningServer::start(cfg)
            .await
            .context("cannot start the server")?;
        let addr = server.grpc_addr();
        let result = async {
            let pool = Pool::connect(&ConnectOptions::new(vec![format!("http://{addr}")])).await?;
            let mut eval = EvalConfig::new(Method::Ours.name(), SWEEP_SETTING);
            eval.seeds = a.eval_seeds.clone();
            eval.episodes_per_seed = a.episodes;
            eval.concurrency = (a.eval_seeds.len() * a.episodes).clamp(1, 16);
            let config = SweepConfig {
                models: models
                    .iter()
                    .map(|(m, _)| SweepModel {
                        label: m.name().to_string(),
                        model: m.name().to_string(),
                    })
                    .collect(),
                masses,
                schedule: SweepSchedule::default(),
                eval,
            };
            Ok::<_, LabError>(run_sweep(&pool, &config, &out, true, false).await?)
        }
        .await;
        let stopped = server.shutdown().await;
        let r = result.context("sweep")?;
        stopped.context("server shutdown")?;
        Ok(r)
    })
}
