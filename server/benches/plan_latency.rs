//! Plan latency and throughput of the service, against the bare in-process denoising loop.
//!
//! ```text
//! cargo bench -p offdyn-server --bench plan_latency
//! OFFDYN_BENCH_PRESET=tiny OFFDYN_BENCH_SECS=2 OFFDYN_BENCH_CLIENTS=1,8,32,64 cargo bench ...
//! OFFDYN_BENCH_BUNDLE=models/bundles/default cargo bench -p offdyn-server --bench plan_latency
//! ```
//!
//! `OFFDYN_BENCH_ROUNDS` (default 1) repeats the concurrent-clients table in alternating rounds
//! and prints each client count's gain within each round (min / median / max).
//!
//! `OFFDYN_BENCH_MAX_BATCH`, `OFFDYN_BENCH_MAX_WAIT_US`, `OFFDYN_BENCH_FILL_WAIT_US`,
//! `OFFDYN_BENCH_IDLE_SPIN_US` and `OFFDYN_BENCH_REPLY_SPIN_US` set the server's batching
//! (defaults: the server's).
//!
//! Measures, on the bundle `OFFDYN_BENCH_BUNDLE` names (a trained model; relative paths are
//! resolved against the workspace root) or else on an untrained bundle of the chosen preset
//! (default `cpu`; hopper dims 11/3; weights do not change the cost):
//! 1. bare: `plan_batch` of one request in a loop on a thread of its own, as the server's model
//!    thread runs it (p50/p99), and of C requests for each client count C (throughput) — what
//!    the model alone can do, and so the most batching can gain ("bare gain");
//! 2. service, 1 client: sequential `Plan` calls over loopback gRPC (p50/p99);
//! 3. service, C concurrent clients (own channel each) for a fixed time: throughput and the
//!    batching gain = throughput(C) / throughput(1), plus the mean batch size;
//!    Then *paired*: one bare plan and one service plan in alternation (the order flipping
//!    every pair), the service/bare ratio of their p50s and the median per-pair ratio; the
//!    fairest form of the overhead on a machine whose speed drifts;
//! 4. bare batch-1 again (drift on a shared machine), then the service/bare p50 ratio against
//!    the faster of the two bare runs.

use std::time::{Duration, Instant};

use offdyn_planner::{PlanJob, PlanRequest, Preset, TARGET_CONTEXT};
use offdyn_proto::planner::v1 as pb;
use offdyn_server::{ModelSource, RunningServer, ServerConfig};

/// Hopper's dims (Gymnasium v4), for the untrained bundle.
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

/// The batches behind per-plan batch sizes, as `size x count` from the largest: a batch of `b`
/// requests answered `b` plans that each report `b` (a batch cut off by the window's end shows
/// as a fraction).
fn batch_histogram(sizes: &[usize]) -> String {
    let mut counts = std::collections::BTreeMap::<usize, usize>::new();
    for &b in sizes {
        *counts.entry(b).or_default() += 1;
    }
    counts
        .iter()
        .rev()
        .map(|(&b, &n)| {
            if n % b.max(1) == 0 {
                format!("{b}x{}", n / b.max(1))
            } else {
                format!("{b}x{:.1}", n as f64 / b.max(1) as f64)
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn state(obs_dim: usize, i: usize) -> Vec<f32> {
    (0..obs_dim)
        .map(|k| ((i * 7 + k) % 13) as f32 * 0.05 - 0.3)
        .collect()
}

fn domain_request(obs_dim: usize, i: usize) -> PlanRequest {
    PlanRequest {
        state: state(obs_dim, i),
        context: TARGET_CONTEXT,
        guidance: None,
        steps: None,
        seed: Some(i as u64),
        candidates: None,
    }
}

fn grpc_request(obs_dim: usize, i: usize) -> pb::PlanRequest {
    pb::PlanRequest {
        model: "bench".into(),
        state: state(obs_dim, i),
        context: None,
        overrides: Some(pb::Overrides {
            seed: Some(i as u64),
            ..Default::default()
        }),
        request_id: String::new(),
    }
}

/// One window of `c` concurrent closed-loop clients (own channel each) against the server at
/// `url`: every plan's latency, the batch size each plan reports, and the time from the start to
/// the last answer (at least the window).
async fn clients_window(
    url: &str,
    c: usize,
    window: Duration,
    obs_dim: usize,
) -> anyhow::Result<(Vec<Duration>, Vec<usize>, Duration)> {
    // Every client connects first, so that the window starts with all of them, and they start
    // together at a barrier, so that the first batch is not a lone request sent while the
    // others were still being spawned.
    let mut channels = Vec::with_capacity(c);
    for _ in 0..c {
        channels.push(pb::planner_client::PlannerClient::connect(url.to_string()).await?);
    }
    let start = std::sync::Arc::new(tokio::sync::Barrier::new(c));
    let deadline = Instant::now() + window;
    let mut tasks = Vec::new();
    for (k, mut cl) in channels.into_iter().enumerate() {
        let start = std::sync::Arc::clone(&start);
        tasks.push(tokio::spawn(async move {
            start.wait().await;
            let mut out = Vec::new();
            let mut sizes = Vec::new();
            let mut i = k * 100_000;
            while Instant::now() < deadline {
                let t = Instant::now();
                let r = cl.plan(grpc_request(obs_dim, i)).await?.into_inner();
                out.push(t.elapsed());
                sizes.push(r.batch_size as usize);
                i += 1;
            }
            Ok::<_, tonic::Status>((out, sizes))
        }));
    }
    let t0 = Instant::now();
    let mut all = Vec::new();
    let mut sizes = Vec::new();
    for t in tasks {
        let (l, b) = t.await??;
        all.extend(l);
        sizes.extend(b);
    }
    Ok((all, sizes, t0.elapsed().max(window)))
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
    let rounds: usize = env_or("OFFDYN_BENCH_ROUNDS", 1).max(1);

    let tmp = tempfile::tempdir()?;
    let dir = match std::env::var_os("OFFDYN_BENCH_BUNDLE") {
        Some(path) => {
            // cargo runs benches in the package directory; a relative path means the root.
            let path = std::path::PathBuf::from(path);
            let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
            let dir = if path.is_absolute() {
                path
            } else {
                root.join(path)
            };
            println!("bundle {}, {secs} s per point", dir.display());
            dir
        }
        None => {
            let dir = tmp.path().join("bundle");
            offdyn_planner::bundle::write_untrained_bundle(
                &dir, "hopper", OBS_DIM, ACT_DIM, preset, 1,
            )?;
            println!(
                "untrained bundle, preset {} (hopper dims {OBS_DIM}/{ACT_DIM}), {secs} s per point",
                preset.name()
            );
            dir
        }
    };

    // 1. Bare in-process loop, on its own thread like the server's model thread (the main
    // thread's allocator arena behaves differently; see docs/service.md).
    let sizes: Vec<usize> = {
        let mut v: Vec<usize> = clients.iter().copied().filter(|&c| c > 1).collect();
        v.sort_unstable();
        v.dedup();
        v
    };
    let before = bare_on_thread(&dir, window, &sizes)?;
    let obs_dim = before.obs_dim;
    before.print("before the service");
    // 2./3. The service on loopback.
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let service_dir = dir.clone();
    let service_dir_paired = dir.clone();
    let (ceilings, bare_thr1_before) = (before.batch_thr.clone(), before.thr1);
    let (service_p50, service_thr1) = runtime.block_on(async move {
        let mut config = ServerConfig::new(vec![ModelSource {
            name: "bench".into(),
            dir: service_dir,
        }]);
        config.metrics_listen = None;
        config.limits.max_concurrent = 1024;
        config.batch.max_batch = env_or("OFFDYN_BENCH_MAX_BATCH", config.batch.max_batch);
        config.batch.max_wait = Duration::from_micros(env_or("OFFDYN_BENCH_MAX_WAIT_US", 0));
        config.batch.fill_wait = Duration::from_micros(env_or(
            "OFFDYN_BENCH_FILL_WAIT_US",
            config.batch.fill_wait.as_micros() as u64,
        ));
        config.batch.idle_spin = Duration::from_micros(env_or(
            "OFFDYN_BENCH_IDLE_SPIN_US",
            config.batch.idle_spin.as_micros() as u64,
        ));
        config.batch.reply_spin = Duration::from_micros(env_or(
            "OFFDYN_BENCH_REPLY_SPIN_US",
            config.batch.reply_spin.as_micros() as u64,
        ));
        println!(
            "server: max batch {}, max wait {:?}, fill wait {:?}, idle spin {:?}, reply spin {:?}",
            config.batch.max_batch,
            config.batch.max_wait,
            config.batch.fill_wait,
            config.batch.idle_spin,
            config.batch.reply_spin
        );
        let server = RunningServer::start(config).await?;
        let url = format!("http://{}", server.grpc_addr());

        let mut client = pb::planner_client::PlannerClient::connect(url.clone()).await?;
        client.plan(grpc_request(obs_dim, 0)).await?;
        let mut lat = Vec::new();
        let start = Instant::now();
        while start.elapsed() < window || lat.len() < 5 {
            let t = Instant::now();
            client.plan(grpc_request(obs_dim, lat.len())).await?;
            lat.push(t.elapsed());
        }
        lat.sort();
        let p50 = percentile(&lat, 0.5);
        let thr1 = lat.len() as f64 / lat.iter().sum::<Duration>().as_secs_f64();
        println!(
            "service 1 client: p50 {:.3} ms  p99 {:.3} ms  ({thr1:.1} plans/s, n={})",
            ms(p50),
            ms(percentile(&lat, 0.99)),
            lat.len(),
        );

        // The floor of a unary call on this machine: ListModels does no model work.
        let mut floor = Vec::new();
        let start = Instant::now();
        while start.elapsed() < window / 3 || floor.len() < 5 {
            let t = Instant::now();
            client.list_models(pb::ListModelsRequest {}).await?;
            floor.push(t.elapsed());
        }
        floor.sort();
        println!(
            "unary floor (ListModels, no model work): p50 {:.0} us  p99 {:.0} us (n={})",
            1e6 * percentile(&floor, 0.5).as_secs_f64(),
            1e6 * percentile(&floor, 0.99).as_secs_f64(),
            floor.len()
        );
        // Paired: bare and service plans alternate (the order flips every pair), so that both
        // see the same machine; a shared machine's drift cancels in the ratio.
        let paired = paired_latency(&service_dir_paired, &mut client, obs_dim, window).await?;
        println!(
            "paired 1 client ({} pairs): service p50 {:.3} ms, bare p50 {:.3} ms, ratio {:.3}; median of per-pair ratios {:.3}",
            paired.pairs,
            ms(paired.service_p50),
            ms(paired.bare_p50),
            paired.service_p50.as_secs_f64() / paired.bare_p50.as_secs_f64(),
            paired.median_ratio
        );
        let [svc_us, queue_us, infer_us, total_us, bare_us] = paired.mean_us;
        println!(
            "paired means: round trip {svc_us:.0} us = queue {queue_us:.0} + inference {infer_us:.0} + in-server rest {:.0} + transport {:.0}; bare plan {bare_us:.0} us",
            total_us - queue_us - infer_us,
            svc_us - total_us
        );

        // Rounds alternate the client counts, so that a shared machine's drift between two
        // windows shows as spread in the per-round gains rather than as a biased gain.
        println!(
            "round  clients  plans/s   gain(x1)  bare gain(batch=clients)  mean batch  p50 ms   p99 ms"
        );
        let mut gains: Vec<(usize, Vec<f64>)> = clients.iter().map(|&c| (c, Vec::new())).collect();
        for round in 1..=rounds {
            let mut base = None;
            for (ci, &c) in clients.iter().enumerate() {
                let (mut all, sizes, elapsed) = clients_window(&url, c, window, obs_dim).await?;
                let thr = all.len() as f64 / elapsed.as_secs_f64();
                let base_thr = *base.get_or_insert(thr);
                gains[ci].1.push(thr / base_thr);
                all.sort();
                let ceiling = ceilings
                    .iter()
                    .find(|(b, _)| *b == c)
                    .map(|(_, t)| format!("{:.2}", t / bare_thr1_before))
                    .unwrap_or_else(|| "1.00".into());
                println!(
                    "{round:>5}  {c:>7}  {thr:>8.1}  {:>8.2}  {ceiling:>24}  {:>10.2}  {:>7.2}  {:>7.2}",
                    thr / base_thr,
                    sizes.iter().sum::<usize>() as f64 / sizes.len().max(1) as f64,
                    ms(percentile(&all, 0.5)),
                    ms(percentile(&all, 0.99))
                );
                if c > 1 {
                    println!("                  batches: {}", batch_histogram(&sizes));
                }
            }
        }
        if rounds > 1 {
            for (c, g) in gains.iter_mut().skip(1) {
                g.sort_by(f64::total_cmp);
                println!(
                    "gain at {c} clients over 1, within each of {rounds} rounds: min {:.2} / median {:.2} / max {:.2}",
                    g[0],
                    g[g.len() / 2],
                    g[g.len() - 1]
                );
            }
        }
        server.shutdown().await?;
        Ok::<_, anyhow::Error>((p50, thr1))
    })?;

    // 4. Bare again, so that drift of a shared machine shows; the ratio uses the faster one.
    let after = bare_on_thread(&dir, window, &[])?;
    after.print("after the service");
    let bare_p50 = before.p50.min(after.p50);
    let bare_thr1 = before.thr1.max(after.thr1);
    println!(
        "service 1-client p50 / bare p50 = {:.3}; bare throughput / service 1-client throughput = {:.3}",
        service_p50.as_secs_f64() / bare_p50.as_secs_f64(),
        bare_thr1 / service_thr1
    );
    Ok(())
}

/// Batch-1 latencies of the bare loop and the service, measured in alternation.
struct Paired {
    pairs: usize,
    service_p50: Duration,
    bare_p50: Duration,
    /// Median over pairs of service / bare.
    median_ratio: f64,
    /// Means in µs: service round trip, its queue, inference and in-server total time (the
    /// server's `timings`), and the bare plan.
    mean_us: [f64; 5],
}

/// Alternate one bare `Planner::plan` (a planner of its own on a thread of its own, like the
/// server's model thread) with one `Plan` call through `client`, for `window`.
async fn paired_latency(
    dir: &std::path::Path,
    client: &mut pb::planner_client::PlannerClient<tonic::transport::Channel>,
    obs_dim: usize,
    window: Duration,
) -> anyhow::Result<Paired> {
    let (req_tx, req_rx) = std::sync::mpsc::channel::<usize>();
    let (lat_tx, lat_rx) = std::sync::mpsc::channel::<anyhow::Result<Duration>>();
    let dir = dir.to_path_buf();
    let bare = std::thread::spawn(move || {
        let mut planner = match offdyn_planner::load_planner(&dir, "bench") {
            Ok(p) => p,
            Err(e) => return lat_tx.send(Err(e.into())).unwrap_or(()),
        };
        for i in req_rx {
            let t = Instant::now();
            let r = planner.plan(&PlanJob::cold(&[domain_request(obs_dim, i)]));
            if lat_tx
                .send(r.map(|_| t.elapsed()).map_err(Into::into))
                .is_err()
            {
                break;
            }
        }
    });
    let bare_once = |i: usize| -> anyhow::Result<Duration> {
        req_tx.send(i)?;
        tokio::task::block_in_place(|| lat_rx.recv())?
    };
    bare_once(0)?;
    let (mut svc, mut raw, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    let (mut queue_us, mut inference_us, mut total_us) = (0u64, 0u64, 0u64);
    let start = Instant::now();
    while start.elapsed() < window || svc.len() < 5 {
        let i = svc.len();
        let mut service = async || -> anyhow::Result<Duration> {
            let t = Instant::now();
            let reply = client.plan(grpc_request(obs_dim, i)).await?.into_inner();
            let took = t.elapsed();
            let timings = reply.timings.unwrap_or_default();
            queue_us += timings.queue_us;
            inference_us += timings.inference_us;
            total_us += timings.total_us;
            Ok(took)
        };
        let (s, b) = if i % 2 == 0 {
            let b = bare_once(i)?;
            (service().await?, b)
        } else {
            let s = service().await?;
            (s, bare_once(i)?)
        };
        ratios.push(s.as_secs_f64() / b.as_secs_f64());
        svc.push(s);
        raw.push(b);
    }
    drop(req_tx);
    bare.join()
        .map_err(|_| anyhow::anyhow!("paired bare thread panicked"))?;
    let n = svc.len() as f64;
    let mean_us = |d: &[Duration]| 1e6 * d.iter().sum::<Duration>().as_secs_f64() / n;
    let (svc_mean, bare_mean) = (mean_us(&svc), mean_us(&raw));
    svc.sort();
    raw.sort();
    ratios.sort_by(f64::total_cmp);
    Ok(Paired {
        mean_us: [
            svc_mean,
            queue_us as f64 / n,
            inference_us as f64 / n,
            total_us as f64 / n,
            bare_mean,
        ],
        pairs: svc.len(),
        service_p50: percentile(&svc, 0.5),
        bare_p50: percentile(&raw, 0.5),
        median_ratio: ratios[ratios.len() / 2],
    })
}

/// What the model alone does: batch-1 latencies and throughput at each batch size.
struct Bare {
    obs_dim: usize,
    p50: Duration,
    p99: Duration,
    n: usize,
    thr1: f64,
    batch_thr: Vec<(usize, f64)>,
}

impl Bare {
    fn print(&self, when: &str) {
        println!(
            "bare plan_batch(1) {when}: p50 {:.3} ms  p99 {:.3} ms  ({:.1} plans/s, n={})",
            ms(self.p50),
            ms(self.p99),
            self.thr1,
            self.n
        );
        for (b, t) in &self.batch_thr {
            println!(
                "bare plan_batch({b}) {when}: {t:.1} plans/s ({:.2}x batch-1)",
                t / self.thr1
            );
        }
    }
}

/// Load the bundle on a fresh thread and time `Planner::plan` there for `window` per point.
fn bare_on_thread(
    dir: &std::path::Path,
    window: Duration,
    sizes: &[usize],
) -> anyhow::Result<Bare> {
    let (dir, sizes) = (dir.to_path_buf(), sizes.to_vec());
    let handle = std::thread::spawn(move || -> anyhow::Result<Bare> {
        let mut planner = offdyn_planner::load_planner(&dir, "bench")?;
        let info = planner.info().clone();
        let obs_dim = info.obs_dim;
        println!(
            "model: {} preset {}, dims {}/{}, horizon {}, {} denoising steps",
            info.env, info.preset, info.obs_dim, info.act_dim, info.horizon, info.default_steps
        );
        planner.plan(&PlanJob::cold(&[domain_request(obs_dim, 0)]))?;
        let mut lat = Vec::new();
        let start = Instant::now();
        while start.elapsed() < window || lat.len() < 5 {
            let t = Instant::now();
            planner.plan(&PlanJob::cold(&[domain_request(obs_dim, lat.len())]))?;
            lat.push(t.elapsed());
        }
        lat.sort();
        let thr1 = lat.len() as f64 / lat.iter().sum::<Duration>().as_secs_f64();
        let mut batch_thr = Vec::new();
        for &b in &sizes {
            let batch: Vec<PlanRequest> = (0..b).map(|i| domain_request(obs_dim, i)).collect();
            let jobs = PlanJob::cold(&batch);
            planner.plan(&jobs)?;
            let t = Instant::now();
            let mut rows = 0;
            while t.elapsed() < window || rows == 0 {
                planner.plan(&jobs)?;
                rows += b;
            }
            batch_thr.push((b, rows as f64 / t.elapsed().as_secs_f64()));
        }
        Ok(Bare {
            obs_dim,
            p50: percentile(&lat, 0.5),
            p99: percentile(&lat, 0.99),
            n: lat.len(),
            thr1,
            batch_thr,
        })
    });
    handle
        .join()
        .map_err(|_| anyhow::anyhow!("bare benchmark thread panicked"))?
}
