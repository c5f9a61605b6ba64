//! Evaluation through the planning service: an in-process server, the client's library.

use std::path::{Path, PathBuf};

use offdyn_client::{ConnectOptions, EvalConfig, EvalSummary, Pool, prepare, run_eval};
use offdyn_server::{ModelSource, RunningServer, ServerConfig};

use crate::error::{Context as _, Result, bail};
use crate::rundir::RunSpec;

/// Serves `bundle` from an in-process server on an ephemeral loopback port and evaluates it
/// with the client's evaluation library (the same path for every method), once per
/// `(guidance, out)`, one after another through the one server: `None` samples at the
/// bundle's configured guidance, `Some(w)` sends w as the Plan override. Every evaluation uses
/// the spec's seeds and episodes.
pub fn evaluate(
    bundle: &Path,
    spec: &RunSpec,
    outs: &[(Option<f32>, PathBuf)],
) -> Result<Vec<EvalSummary>> {
    let name = spec.key.method.name().replace('+', "-");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    rt.block_on(async {
        let mut cfg = ServerConfig::new(vec![ModelSource {
            name: name.clone(),
            dir: bundle.to_path_buf(),
        }]);
        cfg.metrics_listen = None;
        let server = RunningServer::start(cfg)
            .await
            .with_context(|| format!("cannot serve {}", bundle.display()))?;
        let addr = server.grpc_addr();
        let result = async {
            let pool = Pool::connect(&ConnectOptions::new(vec![format!("http://{addr}")])).await?;
            let mut all = Vec::new();
            for (guidance, out) in outs {
                let mut ec = EvalConfig::new(&name, &spec.key.setting);
                ec.seeds = spec.eval.seeds.clone();
                ec.episodes_per_seed = spec.eval.episodes_per_seed;
                ec.concurrency = spec.eval.concurrency;
                ec.max_steps = spec.eval.max_steps;
                ec.overrides.guidance = *guidance;
                ec.variants = spec.variants.clone();
                ec.validate()?;
                let prepared = prepare(&pool, &ec).await?;
                let s = run_eval(&pool, &prepared, &ec, out, true, false)
                    .await
                    .with_context(|| match guidance {
                        Some(w) => format!("at guidance w = {w}"),
                        None => "at the configured guidance".to_string(),
                    })?;
                if s.episodes.completed == 0 {
                    bail!(
                        "no episode completed ({} failed); see {}",
                        s.episodes.failed,
                        out.join("episodes.jsonl").display()
                    );
                }
                all.push(s);
            }
            Ok::<_, crate::error::LabError>(all)
        }
        .await;
        let stopped = server.shutdown().await;
        let s = result.context("evaluation")?;
        stopped.context("server shutdown")?;
        Ok(s)
    })
}
