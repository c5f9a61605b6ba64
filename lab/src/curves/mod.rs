//! Learning curves: normalized score against training CPU-seconds, per setting, from two kinds
//! of measurements:
//!
//! - **snapshot curves** (`points.json` of `scripts/curves/ours.sh`): one long Algorithm 1 run
//!   whose bundles after several update counts were each evaluated; the CPU-seconds of a point
//!   are the training process's when that snapshot was written;
//! - **grid points**: finished runs of experiment grids (a grid per `scale`, `offdyn experiment`),
//!   each run one point at the training CPU-seconds its runner measured.
//!
//! Writes a page (a table per setting), one PNG per setting beside it and `curves.json`.
//! Every number is read from those files.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use offdyn_client::stats::{mean, sem};
use serde::Deserialize;

use crate::error::{Context as _, Result, bail};
use crate::provenance::{command_line, git_revision};
use crate::rundir::{TrainSpec, read_json};
use crate::scan::scan;
use plot::Point;

mod plot;
#[cfg(test)]
mod tests;

/// What to read and where to write (the flags of `offdyn curves`).
#[derive(Debug, Clone)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct CurvesOptions {
    /// Directory of snapshot curves (`<setting>/<method>/seed<k>/points.json`).
    #[cfg_attr(feature = "clap", arg(long, value_name = "DIR"))]
    pub snapshots: Option<PathBuf>,
    /// Run directories of experiment grids, one per grid (repeatable).
    #[cfg_attr(feature = "clap", arg(long, value_name = "DIR"))]
    pub grid_runs: Vec<PathBuf>,
    /// `table1.json` whose settings' `target_data` draw the reference line (none when the
    /// file is absent).
    #[cfg_attr(
        feature = "clap",
        arg(long, value_name = "FILE", default_value = "docs/results/table1.json")
    )]
    pub table1: PathBuf,
    /// The page to write; PNGs and curves.json go to `<stem>/` beside it.
    #[cfg_attr(
        feature = "clap",
        arg(long, value_name = "FILE", default_value = "docs/results/curves.md")
    )]
    pub out: PathBuf,
}

/// One point of one training seed.
#[derive(Debug, Clone, PartialEq)]
struct SeedPoint {
    seed: u64,
    updates: u64,
    cpu_s: f64,
    score: f64,
}

/// What `scripts/curves/points.py` writes.
#[derive(Debug, Deserialize)]
struct PointsFile {
    points: Vec<PointEntry>,
}

#[derive(Debug, Deserialize)]
struct PointEntry {
    updates: u64,
    train_cpu_s: Option<f64>,
    #[serde(default)]
    resumed_at: u64,
    normalized_mean: f64,
}

/// (setting, method) -> updates -> per-seed points.
type Curves = BTreeMap<(String, String), BTreeMap<u64, Vec<SeedPoint>>>;

/// Adds `p` unless its seed already has a point at its update count (the first source read
/// wins: a snapshot and a grid run of the same config and seed are one training seed).
fn add(curves: &mut Curves, setting: &str, method: &str, p: SeedPoint) {
    let seeds = curves
        .entry((setting.to_string(), method.to_string()))
        .or_default()
        .entry(p.updates)
        .or_default();
    if seeds.iter().all(|q| q.seed != p.seed) {
        seeds.push(p);
    }
}

fn read_snapshots(root: &Path, curves: &mut Curves) -> Result<()> {
    let dirs = |d: &Path| -> Result<Vec<PathBuf>> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(d)
            .with_context(|| format!("cannot list {}", d.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir())
            .collect();
        v.sort();
        Ok(v)
    };
    for setting in dirs(root)? {
        for method in dirs(&setting)? {
            for seed in dirs(&method)? {
                let file = seed.join("points.json");
                if !file.is_file() {
                    continue;
                }
                let pf: PointsFile = read_json(&file)?;
                let seed_name = name(&seed);
                let Some(k) = seed_name
                    .strip_prefix("seed")
                    .and_then(|k| k.parse::<u64>().ok())
                else {
                    bail!("{}: the directory must be named seed<k>", seed.display());
                };
                for p in pf.points {
                    let Some(cpu_s) = p.train_cpu_s else {
                        bail!("{}: a point without train_cpu_s", file.display());
                    };
                    if p.resumed_at > 0 {
                        tracing::warn!(file = %file.display(), updates = p.updates, "point of a resumed run: its CPU-seconds cover the last process only");
                    }
                    add(
                        curves,
                        &name(&setting),
                        &name(&method),
                        SeedPoint {
                            seed: k,
                            updates: p.updates,
                            cpu_s,
                            score: p.normalized_mean,
                        },
                    );
                }
            }
        }
    }
    Ok(())
}

fn name(p: &Path) -> String {
    p.file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
}

/// The training updates a grid run's spec asks for.
fn spec_updates(t: &TrainSpec) -> u64 {
    match t {
        TrainSpec::Diffusion(c) => c.denoiser.steps as u64,
        TrainSpec::Offline(c) => c.updates + c.finetune_updates,
        TrainSpec::Diffuser(c) => (c.denoiser.steps + c.denoiser.finetune_steps) as u64,
    }
}

fn read_grid_runs(dir: &Path, curves: &mut Curves) -> Result<()> {
    for r in scan(dir)? {
        let Some(s) = &r.summary else { continue };
        let updates = spec_updates(&r.run.spec.train);
        add(
            curves,
            &s.key.setting,
            s.key.method.name(),
            SeedPoint {
                seed: s.key.seed,
                updates,
                cpu_s: s.compute.train.cpu_s,
                score: s.normalized_score.mean,
            },
        );
    }
    Ok(())
}

fn points(by_updates: &BTreeMap<u64, Vec<SeedPoint>>) -> Vec<Point> {
    let mut v: Vec<Point> = by_updates
        .values()
        .filter_map(|seeds| {
            let scores: Vec<f64> = seeds.iter().map(|p| p.score).collect();
            let cpu: Vec<f64> = seeds.iter().map(|p| p.cpu_s).collect();
            let m = mean(&scores)?;
            let sem = sem(&scores).unwrap_or(0.0);
            Some(Point {
                updates: seeds[0].updates,
                cpu_s: mean(&cpu)?,
                mean: m,
                sem,
                seeds: scores.len(),
                per_seed: scores,
            })
        })
        .collect();
    v.sort_by(|a, b| a.cpu_s.total_cmp(&b.cpu_s));
    v
}

/// Reads every point and writes the page, one PNG per setting and `curves.json` (into
/// `<stem>/` beside the page).
pub fn write(a: &CurvesOptions) -> Result<()> {
    let mut curves = Curves::new();
    if let Some(d) = &a.snapshots {
        read_snapshots(d, &mut curves)?;
    }
    for d in &a.grid_runs {
        read_grid_runs(d, &mut curves)?;
    }
    if curves.is_empty() {
        bail!("no points found (give --snapshots and/or --grid-runs with finished runs)");
    }
    let table1: serde_json::Value = if a.table1.is_file() {
        read_json(&a.table1)?
    } else {
        serde_json::Value::Null
    };
    let target_data = |s: &str| table1["settings"][s]["target_data"].as_f64();
    let fig_dir = a.out.with_extension("");
    std::fs::create_dir_all(&fig_dir)
        .with_context(|| format!("cannot create {}", fig_dir.display()))?;
    let rel = name(&fig_dir);

    let mut by_setting: BTreeMap<String, Vec<(String, Vec<Point>)>> = BTreeMap::new();
    for ((setting, method), pts) in &curves {
        by_setting
            .entry(setting.clone())
            .or_default()
            .push((method.clone(), points(pts)));
    }
    let mut page = String::new();
    let w = &mut page;
    writeln!(w, "# Learning curves\n")?;
    writeln!(
        w,
        "Normalized score against training CPU-seconds. Written by `{}` at revision {}.\n",
        command_line(),
        git_revision()
    )?;
    writeln!(
        w,
        "A point is the mean over training seeds of each run's mean normalized score (its \
         evaluation episodes), ± one standard error over those seeds (0 with one seed). \
         Training CPU-seconds are the training process's user + system time (data \
         preparation and, for the method, the classifier and inverse model included; \
         evaluation excluded). The method's points come from one run per seed evaluated \
         after several update counts; a baseline's points are separate runs at scaled \
         budgets. The dashed line is the target data's own score.\n"
    )?;
    let mut json = serde_json::Map::new();
    for (setting, methods) in &by_setting {
        let td = target_data(setting);
        writeln!(w, "## {setting}\n")?;
        let png = fig_dir.join(format!("{setting}.png"));
        plot::plot(&png, setting, methods, td)?;
        writeln!(w, "![{setting}]({rel}/{setting}.png)\n")?;
        if let Some(t) = td {
            writeln!(w, "Target data: {t:.1}.\n")?;
        }
        writeln!(
            w,
            "| method | updates | training CPU-s | normalized score | seeds | per seed |"
        )?;
        writeln!(w, "|---|---:|---:|---:|---:|---|")?;
        for (m, pts) in methods {
            for p in pts {
                let per: Vec<String> = p.per_seed.iter().map(|s| format!("{s:.1}")).collect();
                writeln!(
                    w,
                    "| {m} | {} | {:.0} | {:.1} ± {:.1} | {} | {} |",
                    p.updates,
                    p.cpu_s,
                    p.mean,
                    p.sem,
                    p.seeds,
                    per.join(", ")
                )?;
            }
        }
        writeln!(w)?;
        json.insert(
            setting.clone(),
            serde_json::json!({
                "target_data": td,
                "methods": methods.iter().map(|(m, p)| (m.clone(), serde_json::json!(p))).collect::<serde_json::Map<_, _>>(),
            }),
        );
    }
    let json_path = fig_dir.join("curves.json");
    offdyn_models::bundle::write_json_atomic(&json_path, &serde_json::Value::Object(json))?;
    offdyn_models::train::write_file_atomic(&a.out, page.as_bytes())?;
    tracing::info!(page = %a.out.display(), settings = by_setting.len(), "wrote learning curves");
    Ok(())
}
