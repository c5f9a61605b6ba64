//! Evaluation throughput through the service: env steps per second at 1, 8 and 32 concurrent
//! episodes, against an in-process `offdyn-server` on loopback serving a randomly initialised
//! model of the `tiny` preset (the model's weights do not change its cost).
//!
//! `cargo bench -p offdyn-client --bench eval_throughput` (release). Environment variables:
//! `OFFDYN_BENCH_ENV` (default `halfcheetah`, which never terminates early, so every episode
//! runs the full length), `OFFDYN_BENCH_PRESET` (`tiny`, `cpu` or `paper`; default `tiny`),
//! `OFFDYN_BENCH_STEPS` (steps per episode, default 200), `OFFDYN_BENCH_LEVELS` (default
//! `1,8,32`), `OFFDYN_BENCH_BUNDLE` (serve this bundle instead, e.g. the committed
//! `models/bundles/default`; relative to the workspace root; the env then defaults to the
//! bundle's own). Prints a table and the speed-up of the last level over the first.

use std::str::FromStr;

use offdyn_client::bench::{report, run_bench};
use offdyn_client::eval::{EvalConfig, prepare};
use offdyn_client::grpc::{ConnectOptions, Pool};
use offdyn_models::{Preset, write_untrained_bundle};
use offdyn_server::{ModelSource, RunningServer, ServerConfig};

fn var(name: &str, default: &str) -> String {
    std::env::var(name).unwrap_or_else(|_| default.to_string())
}

fn main() -> anyhow::Result<()> {
    // `cargo bench` passes --bench; `cargo test --benches` passes nothing we need.
    if std::env::args().any(|a| a == "--list") {
        return Ok(());
    }
    let given = std::env::var_os("OFFDYN_BENCH_BUNDLE").map(|p| {
        let p = std::path::PathBuf::from(p);
        if p.is_absolute() {
            p
        } else {
            std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("..")
                .join(p)
        }
    });
    let bundle_env = match &given {
        None => None,
        Some(dir) => {
            let path = dir.join("manifest.json");
            let text = std::fs::read_to_string(&path)
                .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            let manifest: serde_json::Value = serde_json::from_str(&text)?;
            manifest["env"].as_str().map(str::to_string)
        }
    };
    let env = std::env::var("OFFDYN_BENCH_ENV")
        .ok()
        .or(bundle_env)
        .unwrap_or_else(|| "halfcheetah".into());
    let preset = Preset::from_str(&var("OFFDYN_BENCH_PRESET", "tiny"))?;
    let steps: usize = var("OFFDYN_BENCH_STEPS", "200").parse()?;
    let levels: Vec<usize> = var("OFFDYN_BENCH_LEVELS", "1,8,32")
        .split(',')
        .map(|s| s.trim().parse())
        .collect::<Result<_, _>>()?;

    let variant = offdyn_envs::variant(&env)?;
    let dir = tempfile::tempdir()?;
    let bundle = match given {
        Some(b) => b,
        None => {
            let bundle = dir.path().join("bundle");
            write_untrained_bundle(
                &bundle,
                &env,
                variant.kind.obs_dim(),
                variant.kind.act_dim(),
                preset,
                0,
            )?;
            bundle
        }
    };

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let mut config = ServerConfig::new(vec![ModelSource {
            name: "bench".into(),
            dir: bundle.clone(),
        }]);
        config.metrics_listen = None;
        if let Ok(us) = var("OFFDYN_BENCH_FILL_WAIT_US", "").parse::<u64>() {
            config.batch.fill_wait = std::time::Duration::from_micros(us);
        }
        println!("server fill wait {:?}", config.batch.fill_wait);
        let server = RunningServer::start(config).await?;
        let pool = Pool::connect(&ConnectOptions::new(vec![format!(
            "http://{}",
            server.grpc_addr()
        )]))
        .await?;
        let mut eval = EvalConfig::new("bench", &env);
        eval.max_steps = steps;
        let prepared = prepare(&pool, &eval).await?;
        let r = run_bench(&pool, &prepared, &eval, &levels).await?;
        println!(
            "bundle {} ({}), env {env}",
            bundle.display(),
            prepared.model.preset
        );
        print!("{}", report(&r));
        server.shutdown().await?;
        anyhow::Ok(())
    })
}
