//! How a bundle's `Planner::plan` scales with the batch size: the most the server's dynamic
//! batching can gain on this machine ("bare gain", docs/service.md).
//!
//! ```sh
//! cargo run --release -p offdyn-models --example batch_scaling -- \
//!     --bundle models/bundles/default --sizes 1,8,32,64 --secs 3
//! RAYON_NUM_THREADS=1 cargo run --release -p offdyn-models --example batch_scaling -- ...
//! # an untrained bundle of a preset at hopper's dimensions (the speed report's shapes):
//! cargo run --release -p offdyn-models --example batch_scaling -- --untrained cpu --sizes 1,32
//! ```
//!
//! Each size is timed for `--secs` after one warm-up call, whose plans are hashed into the
//! printed digest (equal across builds = bitwise-equal plans); the requests are the same as the
//! server benchmark's (a fixed state, the target context `[1, 1, 0]`, one seed per row).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, ensure};
use clap::Parser;
use offdyn_models::PlanJob;
use offdyn_models::planner::PlanRequest;

/// Time `Planner::plan` of one bundle at several batch sizes.
#[derive(Parser, Debug)]
struct Args {
    /// Bundle directory (manifest.json and checkpoints).
    #[arg(long, default_value = "models/bundles/default")]
    bundle: PathBuf,
    /// Time an untrained bundle of this preset with hopper's dimensions instead of `--bundle`
    /// (`tiny`, `cpu` or `paper`; speed does not depend on the weights).
    #[arg(long, conflicts_with = "bundle")]
    untrained: Option<offdyn_models::Preset>,
    /// Batch sizes to time, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "1,8,32,64")]
    sizes: Vec<usize>,
    /// Seconds per batch size.
    #[arg(long, default_value_t = 3.0)]
    secs: f64,
    /// Also plan every request of each batch alone and report how many rows of the batch are
    /// bitwise equal to their lone plan, and the largest difference.
    #[arg(long)]
    check_rows: bool,
    /// Write the figures as JSON here as well.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// FNV-1a over the bits of every planned state and action: equal digests from two builds mean
/// bitwise-equal plans (a check that a kernel change left the numbers as they were).
fn plans_digest(plans: &[offdyn_models::Plan]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for p in plans {
        for v in p.states.iter().chain(&p.actions) {
            for byte in v.to_bits().to_le_bytes() {
                h = (h ^ u64::from(byte)).wrapping_mul(0x0100_0000_01b3);
            }
        }
    }
    h
}

fn main() -> Result<()> {
    let args = Args::parse();
    ensure!(
        args.secs.is_finite() && args.secs > 0.0,
        "--secs must be a positive number of seconds, got {}",
        args.secs
    );
    ensure!(
        !args.sizes.is_empty() && args.sizes.iter().all(|&b| b > 0),
        "--sizes must list batch sizes of at least 1"
    );
    let window = Duration::from_secs_f64(args.secs);
    let tmp = tempfile::tempdir()?;
    let bundle = match args.untrained {
        Some(preset) => {
            // Hopper: 11 observations, 3 actions.
            let dir = tmp.path().join("bundle");
            offdyn_models::write_untrained_bundle(&dir, "hopper", 11, 3, preset, 0)?;
            dir
        }
        None => args.bundle.clone(),
    };
    let mut planner = offdyn_models::load_planner(&bundle, "bench")
        .with_context(|| format!("loading {}", bundle.display()))?;
    let info = planner.info().clone();
    println!(
        "model: {} preset {}, dims {}/{}, horizon {}, {} denoising steps; rayon threads {}",
        info.env,
        info.preset,
        info.obs_dim,
        info.act_dim,
        info.horizon,
        info.default_steps,
        std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "all cores".into())
    );
    println!("batch  plans/s   ms/call  gain(batch 1)  plans digest");
    let mut rows = Vec::new();
    let mut thr1 = None;
    for &b in &args.sizes {
        let batch: Vec<PlanRequest> = (0..b)
            .map(|i| PlanRequest {
                state: (0..info.obs_dim).map(|j| 0.01 * j as f32).collect(),
                context: [1.0, 1.0, 0.0],
                guidance: None,
                steps: None,
                seed: Some(i as u64),
                candidates: None,
            })
            .collect();
        let jobs = PlanJob::cold(&batch);
        let plans = planner.plan(&jobs)?;
        let digest = plans_digest(&plans);
        if args.check_rows {
            let (mut equal, mut max_diff) = (0usize, 0f32);
            for (req, plan) in batch.iter().zip(&plans) {
                let alone = planner
                    .plan(&PlanJob::cold(std::slice::from_ref(req)))?
                    .remove(0);
                let pairs = alone.states.iter().chain(&alone.actions);
                let batched = plan.states.iter().chain(&plan.actions);
                let d = pairs
                    .zip(batched)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0f32, f32::max);
                equal +=
                    usize::from(plans_digest(&[alone]) == plans_digest(std::slice::from_ref(plan)));
                max_diff = max_diff.max(d);
            }
            println!(
                "batch {b}: {equal} of {b} rows bitwise equal to their lone plan; max |diff| {max_diff:e}"
            );
        }
        let (start, mut calls) = (Instant::now(), 0usize);
        while start.elapsed() < window || calls < 3 {
            planner.plan(&jobs)?;
            calls += 1;
        }
        let secs = start.elapsed().as_secs_f64();
        let thr = (calls * b) as f64 / secs;
        let gain = thr / *thr1.get_or_insert(thr);
        println!(
            "{b:>5}  {thr:>8.1}  {:>8.3}  {gain:>6.2}         {digest:016x}",
            1e3 * secs / calls as f64
        );
        rows.push(serde_json::json!({
            "batch": b, "plans_per_s": thr, "ms_per_call": 1e3 * secs / calls as f64, "gain": gain,
            "plans_digest": format!("{digest:016x}"),
        }));
    }
    if let Some(path) = &args.json {
        let out = serde_json::json!({
            "bundle": args.bundle, "untrained": args.untrained.map(|p| p.name()), "model": info.name, "preset": info.preset,
            "rayon_threads": std::env::var("RAYON_NUM_THREADS").ok(), "rows": rows,
        });
        std::fs::write(path, serde_json::to_string_pretty(&out)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
