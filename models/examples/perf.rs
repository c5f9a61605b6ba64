//! Planner speed in one run: plan latency p50/p99 at batch 1 for the `cpu` and
//! `paper` presets, one guided denoising pass at batch 1, 2 and 64 with burn's layers and with
//! [`Kernels::Unfold`], training steps per second at batch 32, DDIM step counts against the
//! DDPM plan, the PyTorch reference (scripts/perf/reference.py, run as a subprocess in the
//! same run when its Python has torch; skipped with a note otherwise), and the fraction of the
//! machine's peak matmul rate that a plan reaches. Prints a markdown report on stdout.
//!
//! Sizes are hopper's (obs 11, act 3) with untrained weights: speed does not depend on the
//! weights. Concurrent plans through the server are measured by the server's own bench.
//!
//! Run: `cargo run --release -p offdyn-models --example perf -- [--quick] [--json FILE]`
//! (scripts/perf/run.sh pauses the background training job around it).

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result};
use burn::module::Module;
use burn::optim::AdamConfig;
use burn::tensor::Device;
use clap::Parser;
use offdyn_models::PlanJob;
use offdyn_models::bundle::{default_manifest, load_parts, write_untrained_bundle};
use offdyn_models::{
    Backend, ContextSet, DiffusionPlanner, Kernels, PlanOptions, PlanRequest, Planner, Preset,
    Sampler, TARGET_CONTEXT,
};
use serde_json::{Value, json};

#[path = "../benches/common/mod.rs"]
mod common;
use common::{GuidedPass, train_batch};

const OBS: usize = 11;
const ACT: usize = 3;
const ENV: &str = "hopper";

/// Planner speed report: ours (burn flex) next to a PyTorch reference and the machine's peak.
#[derive(Parser, Debug)]
#[command(about, long_about = None)]
struct Args {
    /// Python interpreter with torch for the reference; when it cannot run the reference,
    /// the report says so and leaves the PyTorch columns empty.
    #[arg(long, default_value = ".venv/bin/python")]
    python: PathBuf,
    /// Timed plans per configuration (passes and training steps scale from it).
    #[arg(long, default_value_t = 30)]
    iters: usize,
    /// A smoke run: few iterations, numbers not for reporting.
    #[arg(long)]
    quick: bool,
    /// Also write every figure as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Skip the PyTorch reference.
    #[arg(long)]
    no_reference: bool,
    /// Threads for the PyTorch reference; ours use rayon's pool, sized by the environment
    /// variable RAYON_NUM_THREADS (scripts/perf/run.sh sets both from PERF_THREADS).
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Rounds of training-step timing after the main report, ours and then PyTorch's in each
    /// round, so that both see the machine in the same state; the report prints each round's
    /// ratio and their median. 0 = none.
    #[arg(long, default_value_t = 3)]
    train_rounds: usize,
    /// Timed training steps per preset in each round.
    #[arg(long, default_value_t = 10)]
    train_steps: usize,
    /// Backends for the "Backends" section, comma-separated (flex, tch, tch-cuda:N, wgpu,
    /// wgpu:N, wgpu-cpu). Default: the CPU backends compiled in (flex; tch and wgpu-cpu in a
    /// build with `--features tch,wgpu`).
    #[arg(long, value_delimiter = ',')]
    backends: Option<Vec<Backend>>,
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

/// Latency statistics in milliseconds.
#[derive(Debug, Clone, Copy)]
struct Stats {
    p50: f64,
    p99: f64,
    n: usize,
}

fn timed(iters: usize, warmup: usize, mut f: impl FnMut()) -> Stats {
    for _ in 0..warmup {
        f();
    }
    let mut ts: Vec<f64> = (0..iters.max(1))
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ts.sort_by(f64::total_cmp);
    let q = |p: f64| ts[((p * (ts.len() - 1) as f64).round() as usize).min(ts.len() - 1)];
    Stats {
        p50: q(0.5),
        p99: q(0.99),
        n: ts.len(),
    }
}

fn stats_json(s: Stats) -> Value {
    json!({ "p50_ms": s.p50, "p99_ms": s.p99, "n": s.n })
}

fn request(steps: Option<usize>) -> PlanRequest {
    PlanRequest {
        state: vec![0.0; OBS],
        context: TARGET_CONTEXT,
        guidance: None,
        steps,
        seed: Some(1),
        candidates: None,
    }
}

fn run_reference(args: &Args, iters: usize, train_only: bool) -> Result<Value, String> {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scripts/perf/reference.py");
    let out = Command::new(&args.python)
        .arg(&script)
        .args([
            "--iters",
            &iters.to_string(),
            "--threads",
            &args.threads.to_string(),
        ])
        .args(train_only.then_some("--train-only"))
        .output()
        .map_err(|e| format!("cannot run {}: {e}", args.python.display()))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let last = err.lines().last().unwrap_or("").to_string();
        return Err(format!("{} failed: {last}", script.display()));
    }
    serde_json::from_slice(&out.stdout).map_err(|e| format!("reference output: {e}"))
}

fn f(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".into(), |x| format!("{x:.digits$}"))
}

fn main() -> Result<()> {
    let args = Args::parse();
    // The allocator setting of the `offdyn` command, so the trainers are timed as they train.
    offdyn_models::train::keep_freed_memory();
    let iters = if args.quick { 5 } else { args.iters };
    let started = Instant::now();
    let tmp = tempfile::tempdir().context("tempdir")?;
    let mut report = json!({
        "revision": offdyn_models::io::git_revision(),
        "machine": offdyn_planner::kernels::machine_description(),
        "command": std::env::args().collect::<Vec<_>>().join(" "),
        "iters": iters,
        "threads": args.threads,
        "rayon_threads": std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "all cores".into()),
        "loadavg_start": loadavg(),
        "presets": {},
    });

    for preset in [Preset::Cpu, Preset::Paper] {
        let name = preset.name();
        eprintln!("[perf] {name}: passes");
        let dir = tmp.path().join(name);
        write_untrained_bundle(&dir, ENV, OBS, ACT, preset, 0)?;
        let device = Device::flex();
        let parts = load_parts(&dir, &device)?;
        let m = parts.manifest.clone();
        let (h, ch, k) = (m.horizon, OBS + ACT, m.diffusion.n_steps);
        let mut r = json!({
            "params": parts.unet.num_params(),
            "horizon": h,
            "steps": k,
            "flops_per_sample": m.unet.flops_per_sample(h),
        });

        for b in [1usize, 2, 64] {
            let pass = GuidedPass::new(b, h, ch);
            let n = if b == 64 {
                iters.div_ceil(3)
            } else {
                iters * 2
            };
            for kernels in [Kernels::Burn, Kernels::Unfold, Kernels::Fused] {
                let s = timed(n, 3, || {
                    std::hint::black_box(pass.run(&parts.unet, kernels, &device));
                });
                r[format!("pass_b{b}_{}", kernels.name())] = stats_json(s);
            }
        }

        eprintln!("[perf] {name}: plans");
        let mut planner = DiffusionPlanner::new("perf", load_parts(&dir, &device)?, device);
        let jobs = PlanJob::cold(&[request(None)]);
        let s = timed(iters, 2, || {
            std::hint::black_box(planner.plan(&jobs).expect("plan"));
        });
        r["plan_b1"] = stats_json(s);
        let mut ddim = Vec::new();
        let counts: Vec<usize> = match preset {
            Preset::Paper => vec![20, 10, 5, 4, 2],
            _ => vec![k, k / 2, k / 4 + 1, 2],
        };
        for steps in counts {
            let req = [request(Some(steps))];
            let opts = [PlanOptions {
                sampler: Some(Sampler::ddim(0.0)),
                ..PlanOptions::default()
            }];
            let jobs = PlanJob::cold_with_options(&req, &opts).expect("one options per request");
            let s = timed(iters, 2, || {
                std::hint::black_box(planner.plan(&jobs).expect("plan"));
            });
            ddim.push(json!({ "steps": steps, "eta": 0.0, "plan_b1": stats_json(s) }));
        }
        r["ddim"] = Value::Array(ddim);

        eprintln!("[perf] {name}: training");
        // Under autodiff Kernels::Fused runs Kernels::Unfold.
        for kernels in [Kernels::Burn, Kernels::Unfold] {
            let s = train_steps(preset, kernels, (iters / 3).max(3), &Device::flex());
            r[format!("train_b32_{}", kernels.name())] = stats_json(s);
        }
        report["presets"][name] = r;
    }
    eprintln!("[perf] peak matmul");
    report["flex_sgemm_2048_gflops"] = json!(offdyn_planner::kernels::flex_sgemm_gflops(
        2048,
        if args.quick { 2 } else { 5 }
    ));

    let reference = if args.no_reference {
        Err("skipped (--no-reference)".to_string())
    } else {
        eprintln!("[perf] PyTorch reference");
        run_reference(&args, iters, false)
    };
    let reference_runs = reference.is_ok();
    match &reference {
        Ok(v) => report["pytorch"] = v.clone(),
        Err(e) => report["pytorch_skipped"] = json!(e),
    }
    let mut rounds = Vec::new();
    for round in 0..args.train_rounds {
        eprintln!("[perf] training round {}/{}", round + 1, args.train_rounds);
        let mut entry = json!({ "ours": {} });
        for preset in [Preset::Cpu, Preset::Paper] {
            let s = train_steps(preset, Kernels::Unfold, args.train_steps, &Device::flex());
            entry["ours"][preset.name()] = stats_json(s);
        }
        if reference_runs {
            match run_reference(&args, args.train_steps, true) {
                Ok(v) => entry["pytorch"] = v["presets"].clone(),
                Err(e) => entry["pytorch_skipped"] = json!(e),
            }
        }
        rounds.push(entry);
    }
    report["train_rounds"] = Value::Array(rounds);
    let backends = args.backends.clone().unwrap_or_else(|| {
        Backend::compiled()
            .into_iter()
            .filter(|b| b.is_cpu())
            .collect()
    });
    let mut per_backend = Vec::new();
    for backend in backends {
        eprintln!("[perf] backend {backend}");
        per_backend.push(backend_figures(backend, iters, tmp.path())?);
    }
    report["backends"] = Value::Array(per_backend);
    report["wall_s"] = json!(started.elapsed().as_secs_f64());
    report["loadavg_end"] = json!(loadavg());
    print_report(&report);
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&report)?;
        offdyn_models::bundle::write_atomic(path, text.as_bytes())?;
    }
    Ok(())
}

/// The "Backends" figures of `backend`: per preset, the batch-1 plan, one guided pass at
/// batch 1 with burn's layers and with the unfold kernels, and the training step with each.
/// flex is timed here again, next to the others, rather than taken from the main block, so
/// that each backend's ratio to flex compares runs of the same minutes on this noisy VM.
fn backend_figures(backend: Backend, iters: usize, tmp: &std::path::Path) -> Result<Value> {
    let device = backend.device()?;
    let mut out = json!({ "backend": backend.to_string(), "presets": {} });
    for preset in [Preset::Cpu, Preset::Paper] {
        let dir = tmp.join(preset.name());
        let parts = load_parts(&dir, &device)?;
        let m = parts.manifest.clone();
        let (h, ch) = (m.horizon, OBS + ACT);
        let mut r = json!({});
        let pass = GuidedPass::new(1, h, ch);
        for kernels in [Kernels::Burn, Kernels::Unfold] {
            let s = timed(iters * 2, 3, || {
                std::hint::black_box(pass.run(&parts.unet, kernels, &device));
            });
            r[format!("pass_b1_{}", kernels.name())] = stats_json(s);
        }
        let mut planner = DiffusionPlanner::new("perf", parts, device.clone());
        let jobs = PlanJob::cold(&[request(None)]);
        let s = timed(iters, 2, || {
            std::hint::black_box(planner.plan(&jobs).expect("plan"));
        });
        r["plan_b1"] = stats_json(s);
        for kernels in [Kernels::Burn, Kernels::Unfold] {
            let s = train_steps(preset, kernels, (iters / 3).max(3), &device);
            r[format!("train_b32_{}", kernels.name())] = stats_json(s);
        }
        out["presets"][preset.name()] = r;
    }
    Ok(out)
}

/// Time `n` training steps (batch 32: forward, backward, Adam) of a freshly initialised
/// U-Net of `preset`'s shapes with `kernels` on `device` (under autodiff), after two untimed
/// ones. Each step ends with a device sync, so a GPU's queued work is inside the timing.
fn train_steps(preset: Preset, kernels: Kernels, n: usize, device: &Device) -> Stats {
    let ad = device.clone().autodiff();
    let tm = default_manifest(ENV, OBS, ACT, preset, ContextSet::RDsId);
    let (h, ch, k) = (tm.horizon, OBS + ACT, tm.diffusion.n_steps);
    let mut model = tm.unet.init(&ad);
    let mut optim = AdamConfig::new().init();
    timed(n, 2, || {
        let lb = train_batch(32, h, ch, k, &ad);
        // As `offdyn train` does: the batch split across rayon's threads.
        let (_, grads) =
            offdyn_models::parallel::diffusion_grads(&model, &tm.diffusion, ACT, lb, kernels)
                .expect("training step");
        model = optim.step(2e-4, model.clone(), grads);
        ad.sync().expect("device sync");
    })
}

/// The training rounds' table: per round, ours and PyTorch's steps/s and the time ratio per
/// preset, then the median ratio.
fn print_train_rounds(r: &Value) {
    let Some(rounds) = r["train_rounds"].as_array().filter(|v| !v.is_empty()) else {
        return;
    };
    println!("\n## Training step, batch 32, in alternating rounds (ours, then PyTorch)\n");
    println!(
        "| round | cpu: ours / PyTorch steps/s | cpu time ratio | paper: ours / PyTorch steps/s | paper time ratio |"
    );
    println!("|---|---|---|---|---|");
    let mut ratios: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    for (i, round) in rounds.iter().enumerate() {
        let mut cells = Vec::new();
        for (p, preset) in ["cpu", "paper"].iter().enumerate() {
            let ours = round["ours"][preset]["p50_ms"].as_f64();
            let theirs = round["pytorch"][preset]["train_b32"]["p50_ms"].as_f64();
            let ratio = ours.zip(theirs).map(|(a, b)| a / b);
            if let Some(x) = ratio {
                ratios[p].push(x);
            }
            cells.push(format!(
                "{} / {} | {}",
                f(ours.map(|m| 1e3 / m), 2),
                f(theirs.map(|m| 1e3 / m), 2),
                f(ratio, 2)
            ));
        }
        println!("| {} | {} | {} |", i + 1, cells[0], cells[1]);
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        (!v.is_empty()).then(|| {
            let n = v.len();
            if n % 2 == 1 {
                v[n / 2]
            } else {
                (v[n / 2 - 1] + v[n / 2]) / 2.0
            }
        })
    };
    let [cpu, paper] = &mut ratios;
    println!(
        "| **median** | | **{}** | | **{}** |",
        f(median(cpu), 2),
        f(median(paper), 2)
    );
}

/// The "Backends" table: each backend's plan, pass and training figures, and its times over
/// flex's.
fn print_backends(r: &Value) {
    let Some(rows) = r["backends"].as_array().filter(|v| !v.is_empty()) else {
        return;
    };
    let p50 = |b: &Value, preset: &str, key: &str| b["presets"][preset][key]["p50_ms"].as_f64();
    let flex = rows.iter().find(|b| b["backend"] == "flex");
    println!("\n## Backends (same run, same shapes; p50 ms, training steps/s)\n");
    println!(
        "| backend | preset | plan b1 ms | plan / flex | pass b1 burn layers | pass b1 unfold | train steps/s burn layers | train steps/s unfold | best train time / flex |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    let best = |b: &Value, preset: &str| {
        let a = p50(b, preset, "train_b32_burn");
        let c = p50(b, preset, "train_b32_unfold");
        match (a, c) {
            (Some(a), Some(c)) => Some(a.min(c)),
            (a, c) => a.or(c),
        }
    };
    for b in rows {
        for preset in ["cpu", "paper"] {
            let plan = p50(b, preset, "plan_b1");
            let flex_plan = flex.and_then(|x| p50(x, preset, "plan_b1"));
            let flex_train = flex.and_then(|x| best(x, preset));
            println!(
                "| {} | {preset} | {} | {} | {} | {} | {} | {} | {} |",
                b["backend"].as_str().unwrap_or("?"),
                f(plan, 2),
                f(plan.zip(flex_plan).map(|(a, c)| a / c), 2),
                f(p50(b, preset, "pass_b1_burn"), 2),
                f(p50(b, preset, "pass_b1_unfold"), 2),
                f(p50(b, preset, "train_b32_burn").map(|m| 1e3 / m), 2),
                f(p50(b, preset, "train_b32_unfold").map(|m| 1e3 / m), 2),
                f(best(b, preset).zip(flex_train).map(|(a, c)| a / c), 2),
            );
        }
    }
}

fn print_report(r: &Value) {
    let py = r.get("pytorch");
    let g = |v: &Value, path: &[&str]| -> Option<f64> {
        let mut v = v;
        for p in path {
            v = v.get(p)?;
        }
        v.as_f64()
    };
    let ours = |preset: &str, path: &[&str]| {
        let mut p = vec!["presets", preset];
        p.extend_from_slice(path);
        g(r, &p)
    };
    let theirs = |preset: &str, path: &[&str]| {
        let mut p = vec!["presets", preset];
        p.extend_from_slice(path);
        py.and_then(|v| g(v, &p))
    };
    let ratio = |a: Option<f64>, b: Option<f64>| a.zip(b).map(|(a, b)| a / b);
    let peak_torch = py.and_then(|v| g(v, &["sgemm", "best_gflops"]));
    let peak_flex = g(r, &["flex_sgemm_2048_gflops"]);
    let peak = peak_torch.or(peak_flex);

    println!("# offdyn planner performance\n");
    println!(
        "- command: `{}`\n- revision: {}\n- machine: {} (load average {} at the start, {} at the end)\n- iterations: {} plans per figure; burn flex (rayon threads: {}), {}",
        r["command"].as_str().unwrap_or(""),
        r["revision"].as_str().unwrap_or(""),
        r["machine"].as_str().unwrap_or(""),
        r["loadavg_start"].as_str().unwrap_or("?"),
        r["loadavg_end"].as_str().unwrap_or("?"),
        r["iters"],
        r["rayon_threads"].as_str().unwrap_or("?"),
        match py {
            Some(v) => format!(
                "PyTorch {} ({} threads) in the same run",
                v["torch"].as_str().unwrap_or("?"),
                v["threads"]
            ),
            None => format!(
                "PyTorch reference not run: {}",
                r["pytorch_skipped"].as_str().unwrap_or("?")
            ),
        }
    );
    println!("\nHopper sizes (obs 11, act 3), untrained weights, one request = one guided plan");
    println!(
        "(conditional + unconditional halves in one U-Net batch, DDPM, the preset's steps).\n"
    );

    println!("## Plan latency, batch 1\n");
    println!(
        "| preset | params | steps | ours p50 ms | ours p99 ms | PyTorch p50 ms | PyTorch p99 ms | ours / PyTorch | GFLOP per plan | fraction of peak |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for p in ["cpu", "paper"] {
        let steps = ours(p, &["steps"]).unwrap_or(0.0);
        let fl = ours(p, &["flops_per_sample"]).map(|x| x * 2.0 * steps / 1e9);
        let p50 = ours(p, &["plan_b1", "p50_ms"]);
        let frac = fl
            .zip(p50)
            .zip(peak)
            .map(|((fl, t), pk)| fl / (t / 1e3) / pk);
        println!(
            "| {p} | {} | {steps} | {} | {} | {} | {} | {} | {} | {} |",
            ours(p, &["params"]).unwrap_or(0.0),
            f(p50, 2),
            f(ours(p, &["plan_b1", "p99_ms"]), 2),
            f(theirs(p, &["plan_b1", "p50_ms"]), 2),
            f(theirs(p, &["plan_b1", "p99_ms"]), 2),
            f(ratio(p50, theirs(p, &["plan_b1", "p50_ms"])), 2),
            f(fl, 3),
            frac.map_or("-".into(), |x| format!("{:.1}%", 100.0 * x)),
        );
    }

    println!("\n## One guided denoising pass (U-Net on 2 x batch rows), median ms\n");
    println!(
        "| preset | batch | burn layers | unfold | fused | burn / fused | PyTorch | fused / PyTorch |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for p in ["cpu", "paper"] {
        for b in [1, 2, 64] {
            let burn = ours(p, &[&format!("pass_b{b}_burn"), "p50_ms"]);
            let unf = ours(p, &[&format!("pass_b{b}_unfold"), "p50_ms"]);
            let fused = ours(p, &[&format!("pass_b{b}_fused"), "p50_ms"]);
            let t = theirs(p, &[&format!("pass_b{b}"), "p50_ms"]);
            println!(
                "| {p} | {b} | {} | {} | {} | {}x | {} | {} |",
                f(burn, 2),
                f(unf, 2),
                f(fused, 2),
                f(ratio(burn, fused), 2),
                f(t, 2),
                f(ratio(fused, t), 2)
            );
        }
    }

    println!("\n## Training step, batch 32 (forward, backward, Adam)\n");
    println!(
        "| preset | burn layers steps/s | unfold kernels steps/s | PyTorch steps/s | ours time / PyTorch time |"
    );
    println!("|---|---|---|---|---|");
    for p in ["cpu", "paper"] {
        let sps = |ms: Option<f64>| ms.map(|m| 1e3 / m);
        let burn = ours(p, &["train_b32_burn", "p50_ms"]);
        let unf = ours(p, &["train_b32_unfold", "p50_ms"]);
        let t = theirs(p, &["train_b32", "p50_ms"]);
        let best = match (burn, unf) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        };
        println!(
            "| {p} | {} | {} | {} | {} |",
            f(sps(burn), 2),
            f(sps(unf), 2),
            f(sps(t), 2),
            f(ratio(best, t), 2)
        );
    }

    print_train_rounds(r);
    print_backends(r);

    println!("\n## Fewer steps: DDIM (eta 0) against the DDPM plan, batch 1\n");
    println!("| preset | sampler | steps | p50 ms | plans/s | x DDPM |");
    println!("|---|---|---|---|---|---|");
    for p in ["cpu", "paper"] {
        let base = ours(p, &["plan_b1", "p50_ms"]);
        let k = ours(p, &["steps"]).unwrap_or(0.0);
        println!(
            "| {p} | ddpm | {k} | {} | {} | 1.00 |",
            f(base, 2),
            f(base.map(|t| 1e3 / t), 1)
        );
        for d in r["presets"][p]["ddim"].as_array().into_iter().flatten() {
            let t = g(d, &["plan_b1", "p50_ms"]);
            println!(
                "| {p} | ddim | {} | {} | {} | {} |",
                d["steps"],
                f(t, 2),
                f(t.map(|t| 1e3 / t), 1),
                f(ratio(base, t), 2)
            );
        }
    }

    println!("\n## Machine limit\n");
    println!(
        "- peak f32 matmul 2048x2048: PyTorch {} GFLOP/s (best; median {}), burn flex {} GFLOP/s (best)",
        f(peak_torch, 0),
        f(py.and_then(|v| g(v, &["sgemm", "median_gflops"])), 0),
        f(peak_flex, 0)
    );
    for p in ["cpu", "paper"] {
        println!(
            "- {p}: {} MFLOP per trajectory per pass (ours, counted from the config; PyTorch FlopCounter: {})",
            f(ours(p, &["flops_per_sample"]).map(|x| x / 1e6), 2),
            f(theirs(p, &["flops_per_sample"]).map(|x| x / 1e6), 2)
        );
    }
    println!(
        "- fraction of peak = FLOPs of one plan / its p50 latency / the best peak above ({}).",
        if peak_torch.is_some() {
            "PyTorch's"
        } else {
            "burn flex's"
        }
    );
    println!(
        "\n(wall time of this run: {:.0} s)",
        r["wall_s"].as_f64().unwrap_or(0.0)
    );
}
