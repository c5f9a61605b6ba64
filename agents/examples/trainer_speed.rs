//! Every trainer's update timed against a PyTorch reference of the same update
//! (`scripts/perf/reference_trainers.py`), in the same run, on the same shapes, in alternating
//! rounds (ours, then PyTorch's, in each round). Prints a markdown table: per trainer its
//! shape, our median time, PyTorch's, each round's ratio and their median; for the denoiser
//! also samples/s and the share of the machine's peak matmul rate (a 2048 x 2048 sgemm).
//!
//! Trainers (hopper sizes, obs 11, act 3): the conditional U-Net's training step at the `cpu`
//! and `paper` presets, batch 32, 128 and 256; Algorithm 1's classifier and inverse model; SAC;
//! CQL; BCQ; the value-guided Diffuser's value model at both presets.
//!
//! `cargo run --release -p offdyn-agents --example trainer_speed -- --threads 1 --rounds 2
//! [--python .venv/bin/python] [--only cql,bcq] [--json FILE]`
//!
//! `--threads` sizes both rayon's global pool (ours) and PyTorch's intra-op pool.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use burn::optim::GradientsParams;
use burn::prelude::*;
use clap::Parser;
use offdyn_agents::bcq::{Bcq, BcqConfig};
use offdyn_agents::cql::{Cql, CqlConfig};
use offdyn_agents::{Batch, Sac, SacConfig};
use offdyn_models::bundle::default_manifest;
use offdyn_models::context::context_mlp_configs;
use offdyn_models::diffusion::LossBatch;
use offdyn_models::nn::{tensor2, tensor3};
use offdyn_models::value::{ValueBatch, ValueConfig, value_loss};
use offdyn_models::{ContextSet, Kernels, Preset};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_distr::StandardNormal;
use serde_json::{Value, json};

const OBS: usize = 11;
const ACT: usize = 3;
const ENV: &str = "hopper";

/// Trainer speed: ours against a PyTorch reference of the same update.
#[derive(Parser, Debug)]
#[command(about, long_about = None)]
struct Args {
    /// Python interpreter with torch for the reference.
    #[arg(long, default_value = ".venv/bin/python")]
    python: PathBuf,
    /// Threads for both sides: rayon's global pool and PyTorch's.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Alternating rounds (ours, then PyTorch's).
    #[arg(long, default_value_t = 2)]
    rounds: usize,
    /// Most timed updates per trainer and round (after two untimed ones).
    #[arg(long, default_value_t = 8)]
    iters: usize,
    /// Seconds per trainer and round after which timing stops (at least 3 updates).
    #[arg(long, default_value_t = 6.0)]
    budget: f64,
    /// Only these trainers (comma-separated names as in the table).
    #[arg(long, value_delimiter = ',')]
    only: Vec<String>,
    /// Also write every figure as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Time ours only (for profiling); the PyTorch columns stay empty.
    #[arg(long)]
    no_reference: bool,
}

/// One trainer's update, ready to be called repeatedly.
type Step = Box<dyn FnMut()>;

/// A trainer of the table: its name, the shape it runs, and how to build its update.
struct Trainer {
    name: String,
    shape: String,
    /// Training samples per update (rows of the batch).
    batch: usize,
    /// FLOPs of one update's forward, backward and nothing else, where counted (the denoiser).
    flops: Option<f64>,
    make: Box<dyn Fn() -> Step>,
}

fn random_batch(n: usize, rng: &mut ChaCha8Rng) -> Batch {
    let mut u =
        |len: usize| -> Vec<f32> { (0..len).map(|_| rng.random_range(-1.0..1.0)).collect() };
    Batch {
        len: n,
        obs: u(n * OBS),
        act: u(n * ACT),
        rew: u(n),
        next_obs: u(n * OBS),
        done: vec![0.0; n],
    }
}

fn normal(rng: &mut ChaCha8Rng, len: usize) -> Vec<f32> {
    (0..len).map(|_| rng.sample(StandardNormal)).collect()
}

fn denoiser(preset: Preset, b: usize) -> Trainer {
    let tm = default_manifest(ENV, OBS, ACT, preset, ContextSet::RDsId);
    let (h, c) = (tm.horizon, OBS + ACT);
    // Forward and backward: three times the forward's multiply-adds.
    let flops = 3.0 * tm.unet.flops_per_sample(h) as f64 * b as f64;
    Trainer {
        name: format!("denoiser-{}-b{b}", preset.name()),
        shape: format!("U-Net {}, horizon {h}, batch {b}", preset.name()),
        batch: b,
        flops: Some(flops),
        make: Box::new(move || {
            let tm = default_manifest(ENV, OBS, ACT, preset, ContextSet::RDsId);
            let ad = Device::flex().autodiff();
            let mut model = tm.unet.init(&ad);
            let mut optim = offdyn_models::train::adam(Some(1.0));
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            let k = tm.diffusion.n_steps;
            Box::new(move || {
                let lb = LossBatch {
                    x0: tensor3(normal(&mut rng, b * h * c), [b, h, c], &ad),
                    context: tensor2(vec![0.5; b * 3], [b, 3], &ad),
                    keep: tensor2(vec![1.0; b * 3], [b, 3], &ad),
                    steps: (0..b).map(|_| rng.random_range(0..k)).collect(),
                    noise: tensor3(normal(&mut rng, b * h * c), [b, h, c], &ad),
                };
                let (_, grads) = offdyn_models::parallel::diffusion_grads(
                    &model,
                    &tm.diffusion,
                    ACT,
                    lb,
                    Kernels::default(),
                )
                .expect("training step");
                model = optim.step(2e-4, model.clone(), grads);
            })
        }),
    }
}

/// Algorithm 1's context models as `models/src/train/context.rs` fits them (Eq. 6, Eq. 7).
fn context(classifier: bool) -> Trainer {
    let hidden = Preset::Cpu.context_hidden();
    let b = 256;
    Trainer {
        name: if classifier { "classifier" } else { "inverse" }.into(),
        shape: format!("MLP {hidden:?} Mish, batch {b}"),
        batch: b,
        flops: None,
        make: Box::new(move || {
            let (ccfg, icfg) = context_mlp_configs(OBS, ACT, &hidden);
            let cfg = if classifier { ccfg } else { icfg };
            let ad = Device::flex().autodiff();
            let mut model = cfg.init(&ad);
            let mut optim = offdyn_models::train::adam(Some(1.0));
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            Box::new(move || {
                let x: Vec<f32> = (0..b * cfg.input)
                    .map(|_| rng.random_range(-1.0..1.0))
                    .collect();
                let x = tensor2(x, [b, cfg.input], &ad);
                let loss = if classifier {
                    let y: Vec<f32> = (0..b).map(|i| if i < b / 2 { 0.0 } else { 1.0 }).collect();
                    let y = tensor2(y, [b, 1], &ad);
                    let z = model.forward(x);
                    let softplus = z.clone().clamp_min(0.0) + (z.clone().abs().neg().exp()).log1p();
                    (softplus - z * y).mean()
                } else {
                    let y: Vec<f32> = (0..b * ACT).map(|_| rng.random_range(-1.0..1.0)).collect();
                    (model.forward(x) - tensor2(y, [b, ACT], &ad))
                        .powi_scalar(2)
                        .mean()
                };
                let grads = GradientsParams::from_grads(loss.backward(), &model);
                model = optim.step(1e-3, model.clone(), grads);
            })
        }),
    }
}

fn sac() -> Trainer {
    Trainer {
        name: "sac".into(),
        shape: "2x256 ReLU, batch 256".into(),
        batch: 256,
        flops: None,
        make: Box::new(|| {
            let mut l = Sac::new(SacConfig::default(), OBS, ACT, 0).expect("valid config");
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            Box::new(move || {
                let b = random_batch(256, &mut rng);
                l.update(&b, &mut rng);
            })
        }),
    }
}

fn cql() -> Trainer {
    Trainer {
        name: "cql".into(),
        shape: "3x256 ReLU, batch 256, 10 actions x 3 proposals".into(),
        batch: 256,
        flops: None,
        make: Box::new(|| {
            let mut l = Cql::new(CqlConfig::default(), OBS, ACT, 0).expect("valid config");
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            Box::new(move || {
                let b = random_batch(256, &mut rng);
                l.update(&b, &mut rng);
            })
        }),
    }
}

fn bcq() -> Trainer {
    Trainer {
        name: "bcq".into(),
        shape: "VAE 750-750, actor/critics 400-300, batch 100, 10 candidates".into(),
        batch: 100,
        flops: None,
        make: Box::new(|| {
            let mut l = Bcq::new(BcqConfig::default(), OBS, ACT, 0).expect("valid config");
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            Box::new(move || {
                let b = random_batch(100, &mut rng);
                l.update(&b, &mut rng);
            })
        }),
    }
}

/// The value model's step as `models/src/diffuser.rs` fits it (batch 32, lr 2e-4, clipping 1).
fn value(preset: Preset) -> Trainer {
    let b = 32;
    Trainer {
        name: format!("value-{}", preset.name()),
        shape: format!(
            "U-Net down half {}, horizon {}, batch {b}",
            preset.name(),
            preset.horizon(ENV)
        ),
        batch: b,
        flops: None,
        make: Box::new(move || {
            let (h, c) = (preset.horizon(ENV), OBS + ACT);
            let cfg = ValueConfig {
                unet: preset.unet(ENV, c),
                horizon: h,
                head_hidden: 64,
            };
            let k = preset.diffusion().n_steps;
            let ad = Device::flex().autodiff();
            let mut model = cfg.init(&ad);
            let mut optim = offdyn_models::train::adam(Some(1.0));
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            Box::new(move || {
                let vb = ValueBatch {
                    x0: tensor3(normal(&mut rng, b * h * c), [b, h, c], &ad),
                    steps: (0..b).map(|_| rng.random_range(0..k)).collect(),
                    noise: tensor3(normal(&mut rng, b * h * c), [b, h, c], &ad),
                    targets: tensor2(
                        (0..b).map(|_| rng.random_range(0.0..1.0)).collect(),
                        [b, 1],
                        &ad,
                    ),
                };
                let loss = value_loss(&model, k, ACT, vb);
                let grads = GradientsParams::from_grads(loss.backward(), &model);
                model = optim.step(2e-4, model.clone(), grads);
            })
        }),
    }
}

fn trainers() -> Vec<Trainer> {
    let mut t = Vec::new();
    for preset in [Preset::Cpu, Preset::Paper] {
        for b in [32, 128, 256] {
            t.push(denoiser(preset, b));
        }
    }
    t.push(context(true));
    t.push(context(false));
    t.push(sac());
    t.push(cql());
    t.push(bcq());
    t.push(value(Preset::Cpu));
    t.push(value(Preset::Paper));
    t
}

/// Median of `v` (NaN when empty).
fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    match s.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => s[n / 2],
        n => (s[n / 2 - 1] + s[n / 2]) / 2.0,
    }
}

/// Median ms of `step` over at most `iters` updates (at least 3, fewer once `budget` seconds
/// have passed), after two untimed ones.
fn time_step(step: &mut Step, iters: usize, budget: f64) -> (f64, usize) {
    step();
    step();
    let start = Instant::now();
    let mut ts = Vec::new();
    while ts.len() < iters && (ts.len() < 3 || start.elapsed().as_secs_f64() < budget) {
        let t0 = Instant::now();
        step();
        ts.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    (median(&ts), ts.len())
}

fn run_reference(args: &Args, names: &[String], sgemm: bool) -> Result<Value> {
    let script =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scripts/perf/reference_trainers.py");
    let out = Command::new(&args.python)
        .arg(&script)
        .args(["--threads", &args.threads.to_string()])
        .args(["--iters", &args.iters.to_string()])
        .args(["--budget", &args.budget.to_string()])
        .args(["--only", &names.join(",")])
        .args(sgemm.then_some("--sgemm"))
        .output()
        .with_context(|| format!("cannot run {}", args.python.display()))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        bail!("{} failed: {}", script.display(), err.trim());
    }
    serde_json::from_slice(&out.stdout).context("reference output")
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

fn main() -> Result<()> {
    let args = Args::parse();
    // The allocator setting of the `offdyn` command, so the trainers are timed as they train.
    offdyn_models::train::keep_freed_memory();
    rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads)
        .build_global()
        .context("rayon pool")?;
    let all = trainers();
    let chosen: Vec<&Trainer> = all
        .iter()
        .filter(|t| args.only.is_empty() || args.only.contains(&t.name))
        .collect();
    if chosen.is_empty() {
        bail!("no trainer matches --only {:?}", args.only);
    }
    let names: Vec<String> = chosen.iter().map(|t| t.name.clone()).collect();
    let started = Instant::now();
    let load_start = loadavg();
    // ours[name][round], theirs[name][round] in ms.
    let mut ours: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut theirs: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut torch_version = String::new();
    let mut torch_peak = None;
    for round in 0..args.rounds {
        for t in &chosen {
            eprintln!("[trainer_speed] round {}: ours {}", round + 1, t.name);
            let mut step = (t.make)();
            let (ms, _) = time_step(&mut step, args.iters, args.budget);
            ours.entry(t.name.clone()).or_default().push(ms);
        }
        if args.no_reference {
            continue;
        }
        eprintln!("[trainer_speed] round {}: PyTorch", round + 1);
        let r = run_reference(&args, &names, round == 0)?;
        torch_version = r["torch"].as_str().unwrap_or("?").to_string();
        if let Some(g) = r["sgemm"]["best_gflops"].as_f64() {
            torch_peak = Some(g);
        }
        for n in &names {
            let ms = r["trainers"][n]["p50_ms"].as_f64().unwrap_or(f64::NAN);
            theirs.entry(n.clone()).or_default().push(ms);
        }
    }
    let flex_peak = offdyn_planner::kernels::flex_sgemm_gflops(2048, 5);
    let peak = torch_peak.unwrap_or(flex_peak).max(flex_peak);

    println!("# Trainer speed: ours against PyTorch\n");
    println!(
        "- command: `{}`\n- revision: {}\n- machine: {} (load average {} at the start, {} at the end)\n- threads: {} (rayon's pool and PyTorch's), PyTorch {}, {} alternating rounds (ours, then PyTorch)\n- peak f32 sgemm 2048: PyTorch {:.0} GFLOP/s, burn flex {:.0} GFLOP/s",
        std::env::args().collect::<Vec<_>>().join(" "),
        offdyn_planner::io::git_revision(),
        offdyn_planner::kernels::machine_description(),
        load_start,
        loadavg(),
        args.threads,
        torch_version,
        args.rounds,
        torch_peak.unwrap_or(f64::NAN),
        flex_peak,
    );
    println!(
        "\nHopper sizes (obs 11, act 3). Times are the median update of each round (ms); the ratio is ours / PyTorch's per round, and its median.\n"
    );
    println!(
        "| trainer | shape | ours ms | PyTorch ms | ratio per round | ratio (median) | ours samples/s | ours % of peak |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    let mut rows = Vec::new();
    for t in &chosen {
        let o = &ours[&t.name];
        let p = theirs.get(&t.name).cloned().unwrap_or_default();
        let ratios: Vec<f64> = o.iter().zip(&p).map(|(a, b)| a / b).collect();
        let (om, pm, rm) = (median(o), median(&p), median(&ratios));
        let sps = t.batch as f64 / (om / 1e3);
        let pct = t.flops.map(|f| 100.0 * f / (om / 1e3) / (peak * 1e9));
        println!(
            "| {} | {} | {:.2} | {:.2} | {} | **{:.2}** | {:.0} | {} |",
            t.name,
            t.shape,
            om,
            pm,
            ratios
                .iter()
                .map(|r| format!("{r:.2}"))
                .collect::<Vec<_>>()
                .join(", "),
            rm,
            sps,
            pct.map_or("-".into(), |x| format!("{x:.1}%")),
        );
        rows.push(json!({
            "trainer": t.name, "shape": t.shape, "ours_ms": o, "pytorch_ms": p,
            "ratios": ratios, "ratio_median": rm, "samples_per_s": sps, "percent_of_peak": pct,
        }));
    }
    println!(
        "\n% of peak: the denoiser's forward and backward FLOPs (3x the forward's, counted from the config) per second over the higher of the two sgemm peaks ({peak:.0} GFLOP/s).\n\n(wall time of this run: {:.0} s)",
        started.elapsed().as_secs_f64()
    );
    if let Some(path) = &args.json {
        let report = json!({
            "revision": offdyn_planner::io::git_revision(), "machine": offdyn_planner::kernels::machine_description(), "threads": args.threads,
            "rounds": args.rounds, "torch": torch_version, "torch_sgemm_gflops": torch_peak,
            "flex_sgemm_gflops": flex_peak, "command": std::env::args().collect::<Vec<_>>(),
            "trainers": rows,
        });
        std::fs::write(path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("write {}", path.display()))?;
    }
    Ok(())
}
