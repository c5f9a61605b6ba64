//! Plan latency and throughput of the service, against the bare in-process denoising loop.
//!
//! ```text
//! cargo bench -p offdyn-server --bench plan_latency
//! OFFDYN_BENCH_PRESET=tiny OFFDYN_BENCH_SECS=2 OFFDYN_BENCH_CLIENTS=1,8,32,64 cargo bench ...
//! ```
//!
//! Measures, on an untrained bundle of the chosen preset (default `cpu`; hopper dims 11/3):
//! 1. bare: `plan_batch` of one request in a loop on this thread (p50/p99), and of 32 requests
//!    (throughput) — what the model alone can do;
//! 2. service, 1 client: sequential `Plan` calls over loopback gRPC (p50/p99), and the ratio to
//!    the bare p50;
//! 3. service, C concurrent clients (own channel each) for a fixed time: throughput and the
//!    batching gain = throughput(C) / throughput(1), plus the mean batch size.

use std::time::{Duration, Instant};

use offdyn_models::{PlanRequest, Preset, TARGET_CONTEXT};
use offdyn_proto::planner::v1 as pb;
use offdyn_server::{ModelSource, RunningServer, ServerConfig};

const OBS_DIM: usize = 11;
const ACT_DIM: usize = 3;

fn env_or<T: std::str::FromStr>(key: &str, default: T) -> T {
    std::env::var(key)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    if sorted.is_empty() {
        return Duration::ZERO;
    }
    let idx = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[idx.min(sorted.len() - 1)]
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn state(i: usize) -> Vec<f32> {
    (0..OBS_DIM)
        .map(|k| ((i * 7 + k) % 13) as f32 * 0.05 - 0.3)
        .collect()
}

fn domain_request(i: usize) -> PlanRequest {
    PlanRequest {
        state: state(i),
        context: TARGET_CONTEXT,
        guidance: None,
        steps: None,
        seed: Some(i as u64),
        candidates: None,
    }
}

fn grpc_request(i: usize) -> pb::PlanRequest {
    pb::PlanRequest {
        model: "bench".into(),
        state: state(i),
        context: None,
        overrides: Some(pb::Overrides {
            seed: Some(i as u64),
            ..Default::default()
        }),
        request_id: String::new(),
    }
}

fn main() -> anyhow::Result<()> {
    // `cargo bench` passes `--bench`; nothing else to parse.
    let preset = match std::env::var("OFFDYN_BENCH_PRESET").as_deref() {
        Ok("tiny") => Preset::Tiny,
        Ok("paper") => Preset::Paper,
        _ => Preset::Cpu,
    };
    let secs: f64 = env_or("OFFDYN_BENCH_SECS", 3.0);
    let clients: Vec<usize> = std::env::var("OFFDYN_BENCH_CLIENTS")
        .unwrap_or_else(|_| "1,8,32,64".into())
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect();
    let window = Duration::from_secs_f64(secs);

    let tmp = tempfile::tempdir()?;
    let dir = tmp.path().join("bundle");
    offdyn_models::bundle::write_untrained_bundle(&dir, "hopper", OBS_DIM, ACT_DIM, preset, 1)?;
    println!(
        "preset {} (hopper dims {OBS_DIM}/{ACT_DIM}), {secs} s per point",
        preset.name()
    );

    // 1. Bare in-process loop.
    let mut planner = offdyn_models::load_planner(&dir, "bench")?;
    let info = planner.info().clone();
    println!(
        "model: horizon {}, {} denoising steps",
        info.horizon, info.default_steps
    );
    planner.plan_batch(&[domain_request(0)])?;
    let mut bare = Vec::new();
    let start = Instant::now();
    while start.elapsed() < window || bare.len() < 5 {
        let t = Instant::now();
        planner.plan_batch(&[domain_request(bare.len())])?;
        bare.push(t.elapsed());
    }
    bare.sort();
    let bare_p50 = percentile(&bare, 0.5);
    let bare_thr1 = bare.len() as f64 / bare.iter().sum::<Duration>().as_secs_f64();
    let batch32: Vec<PlanRequest> = (0..32).map(domain_request).collect();
    let t = Instant::now();
    let mut rows = 0;
    while t.elapsed() < window || rows == 0 {
        planner.plan_batch(&batch32)?;
        rows += 32;
    }
    let bare_thr32 = rows as f64 / t.elapsed().as_secs_f64();
    drop(planner);
    println!(
        "bare plan_batch(1): p50 {:.3} ms  p99 {:.3} ms  ({:.1} plans/s, n={})",
        ms(bare_p50),
        ms(percentile(&bare, 0.99)),
        bare_thr1,
        bare.len()
    );
    println!(
        "bare plan_batch(32): {bare_thr32:.1} plans/s ({:.2}x batch-1)",
        bare_thr32 / bare_thr1
    );

    // 2./3. The service on loopback.
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async move {
        let mut config = ServerConfig::new(vec![ModelSource {
            name: "bench".into(),
            dir,
        }]);
        config.metrics_listen = None;
        config.limits.max_concurrent = 1024;
        let server = RunningServer::start(config).await?;
        let url = format!("http://{}", server.grpc_addr());

        let mut client = pb::planner_client::PlannerClient::connect(url.clone()).await?;
        client.plan(grpc_request(0)).await?;
        let mut lat = Vec::new();
        let start = Instant::now();
        while start.elapsed() < window || lat.len() < 5 {
            let t = Instant::now();
            client.plan(grpc_request(lat.len())).await?;
            lat.push(t.elapsed());
        }
        lat.sort();
        let p50 = percentile(&lat, 0.5);
        println!(
            "service 1 client: p50 {:.3} ms  p99 {:.3} ms  (n={}); p50 / bare p50 = {:.3}",
            ms(p50),
            ms(percentile(&lat, 0.99)),
            lat.len(),
            p50.as_secs_f64() / bare_p50.as_secs_f64()
        );

        let mut base = None;
        println!("clients  plans/s   gain(x1)  mean batch  p50 ms   p99 ms");
        for &c in &clients {
            let mut tasks = Vec::new();
            let deadline = Instant::now() + window;
            for k in 0..c {
                let mut cl = pb::planner_client::PlannerClient::connect(url.clone()).await?;
                tasks.push(tokio::spawn(async move {
                    let mut out = Vec::new();
                    let mut batch_sum = 0u64;
                    let mut i = k * 100_000;
                    while Instant::now() < deadline {
                        let t = Instant::now();
                        let r = cl.plan(grpc_request(i)).await?.into_inner();
                        out.push(t.elapsed());
                        batch_sum += u64::from(r.batch_size);
                        i += 1;
                    }
                    Ok::<_, tonic::Status>((out, batch_sum))
                }));
            }
            let t0 = Instant::now();
            let mut all = Vec::new();
            let mut batch_sum = 0;
            for t in tasks {
                let (l, b) = t.await??;
                all.extend(l);
                batch_sum += b;
            }
            let elapsed = t0.elapsed().max(window);
            let thr = all.len() as f64 / elapsed.as_secs_f64();
            let base_thr = *base.get_or_insert(thr);
            all.sort();
            println!(
                "{c:>7}  {thr:>8.1}  {:>8.2}  {:>10.2}  {:>7.2}  {:>7.2}",
                thr / base_thr,
                batch_sum as f64 / all.len().max(1) as f64,
                ms(percentile(&all, 0.5)),
                ms(percentile(&all, 0.99))
            );
        }
        server.shutdown().await?;
        Ok::<_, anyhow::Error>(())
    })
}
