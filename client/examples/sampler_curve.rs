//! Table and PNG of the sampler curve: normalized score against planning speed.
//!
//! ```sh
//! cargo run --release -p offdyn-client --example sampler_curve -- \
//!     docs/perf/sampler-curve.png docs/perf/sampler-curve-*.json
//! ```
//!
//! Reads the JSON files written by `scripts/perf/sampler-curve.sh`, prints one markdown table
//! per env (score as a share of the 20-step DDPM row, env steps per second as a multiple of
//! it, U-Net passes per env step), and draws every row as a point: x = env steps/s relative to
//! DDPM-20 (log scale), y = normalized score relative to DDPM-20, error bars = the per-episode
//! standard deviation relative to the same mean. The PNG is written to a temp file, then renamed.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use plotters::prelude::*;
use serde_json::Value;

struct Row {
    setting: String,
    score: f64,
    score_std: f64,
    seed_std: f64,
    plans_per_s: f64,
    steps_per_s: f64,
    nfe_per_step: f64,
    k: u64,
    /// Speeds come from the timing pass (medians) rather than the score run.
    timed: bool,
}

struct EnvCurve {
    env: String,
    revision: String,
    rows: Vec<Row>,
}

fn num(v: &Value, path: &[&str]) -> anyhow::Result<f64> {
    let mut cur = v;
    for p in path {
        cur = &cur[*p];
    }
    cur.as_f64()
        .with_context(|| format!("field {} is missing or not a number", path.join(".")))
}

fn load(path: &Path) -> anyhow::Result<EnvCurve> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let doc: Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let mut rows = Vec::new();
    for r in doc["rows"].as_array().context("no `rows` array")? {
        let steps = r["denoising_steps"].as_f64().unwrap_or(20.0);
        let passes = match r["warm_start_steps"].as_f64() {
            Some(w) => w.min(steps),
            None => steps,
        };
        let k = r["actions_per_plan"].as_u64().unwrap_or(1);
        rows.push(Row {
            setting: r["setting"].as_str().unwrap_or("?").to_string(),
            score: num(r, &["normalized_score", "mean"])?,
            score_std: num(r, &["normalized_score", "std"])?,
            seed_std: num(r, &["normalized_score_over_seeds", "std"])?,
            plans_per_s: num(r, &["speed", "median_plans_per_s"])
                .or_else(|_| num(r, &["plans_per_s"]))?,
            steps_per_s: num(r, &["speed", "median_env_steps_per_s"])
                .or_else(|_| num(r, &["env_steps_per_s"]))?,
            timed: r.get("speed").is_some(),
            nfe_per_step: passes / k as f64,
            k,
        });
    }
    Ok(EnvCurve {
        env: doc["env"].as_str().unwrap_or("?").to_string(),
        revision: doc["git_revision"].as_str().unwrap_or("?").to_string(),
        rows,
    })
}

fn baseline(c: &EnvCurve) -> anyhow::Result<&Row> {
    c.rows
        .iter()
        .find(|r| r.setting == "ddpm20")
        .with_context(|| format!("{}: no ddpm20 row to compare with", c.env))
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let png = PathBuf::from(
        args.next()
            .context("usage: sampler_curve OUT.png CURVE.json...")?,
    );
    let curves: Vec<EnvCurve> = args
        .map(|p| load(Path::new(&p)))
        .collect::<Result<_, _>>()?;
    if curves.is_empty() {
        bail!("give at least one curve JSON");
    }
    for c in &curves {
        let b = baseline(c)?;
        println!(
            "\n**{}** (revision `{}`; speeds: {})\n",
            c.env,
            &c.revision[..c.revision.len().min(7)],
            if c.rows.iter().all(|r| r.timed) {
                "medians of the timing pass"
            } else {
                "the score runs"
            }
        );
        println!(
            "| setting | k | U-Net passes / env step | normalized score (mean ± std over episodes; std over seed means) | score / DDPM-20 | plans/s | env steps/s | speed / DDPM-20 |"
        );
        println!("|---|---|---|---|---|---|---|---|");
        for r in &c.rows {
            println!(
                "| {} | {} | {:.2} | {:.1} ± {:.1}; {:.1} | {:.0}% | {:.1} | {:.1} | {:.2}x |",
                r.setting,
                r.k,
                r.nfe_per_step,
                r.score,
                r.score_std,
                r.seed_std,
                100.0 * r.score / b.score,
                r.plans_per_s,
                r.steps_per_s,
                r.steps_per_s / b.steps_per_s
            );
        }
    }
    draw(&png, &curves)?;
    println!("\nwrote {}", png.display());
    Ok(())
}

const COLORS: [RGBColor; 4] = [
    RGBColor(230, 120, 20),
    RGBColor(40, 110, 200),
    RGBColor(40, 160, 60),
    RGBColor(200, 40, 40),
];

fn draw(path: &Path, curves: &[EnvCurve]) -> anyhow::Result<()> {
    offdyn_planner::io::write_atomic_with(
        path,
        |p, e| anyhow::Error::new(e).context(format!("writing {}", p.display())),
        |tmp| draw_to(tmp, curves).map_err(|e| anyhow::anyhow!("drawing {}: {e}", path.display())),
    )
}

fn draw_to(path: &Path, curves: &[EnvCurve]) -> Result<(), Box<dyn std::error::Error>> {
    let mut pts = Vec::new();
    for c in curves {
        let b = baseline(c)?;
        for r in &c.rows {
            pts.push((
                r.steps_per_s / b.steps_per_s,
                100.0 * r.score / b.score,
                100.0 * r.score_std / b.score.abs().max(1e-9),
            ));
        }
    }
    let x1 = pts.iter().map(|p| p.0).fold(1.0f64, f64::max) * 1.3;
    let y0 = pts.iter().map(|p| p.1 - p.2).fold(80.0f64, f64::min) - 5.0;
    let y1 = pts.iter().map(|p| p.1 + p.2).fold(110.0f64, f64::max) + 5.0;
    let root = BitMapBackend::new(path, (1000, 640)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Closed-loop score vs planning speed (relative to 20-step DDPM)",
            ("sans-serif", 22),
        )
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(64)
        .build_cartesian_2d((0.7f64..x1).log_scale(), y0..y1)?;
    chart
        .configure_mesh()
        .x_desc("env steps per second / DDPM-20's (log)")
        .y_desc("normalized score, % of DDPM-20's")
        .draw()?;
    // The goal region: >= 95% of the score at >= 4x the speed.
    chart.draw_series(std::iter::once(Rectangle::new(
        [(4.0, 95.0), (x1, y1)],
        RGBColor(40, 160, 60).mix(0.10).filled(),
    )))?;
    for (i, c) in curves.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        let b = baseline(c)?;
        let xy: Vec<(f64, f64, f64, &str)> = c
            .rows
            .iter()
            .map(|r| {
                (
                    r.steps_per_s / b.steps_per_s,
                    100.0 * r.score / b.score,
                    100.0 * r.score_std / b.score.abs().max(1e-9),
                    r.setting.as_str(),
                )
            })
            .collect();
        chart.draw_series(xy.iter().map(|&(x, y, s, _)| {
            ErrorBar::new_vertical(x, y - s, y, y + s, color.stroke_width(1), 6)
        }))?;
        chart
            .draw_series(
                xy.iter()
                    .map(|&(x, y, _, _)| Circle::new((x, y), 5, color.filled())),
            )?
            .label(c.env.clone())
            .legend(move |(x, y)| Circle::new((x + 10, y), 5, color.filled()));
        chart.draw_series(xy.iter().map(|&(x, y, _, label)| {
            Text::new(
                label.to_string(),
                (x, y),
                ("sans-serif", 14).into_font().color(&color),
            )
        }))?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::LowerLeft)
        .draw()?;
    root.present()?;
    Ok(())
}
