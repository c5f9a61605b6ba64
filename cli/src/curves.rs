//! `offdyn curves`: normalized score against training CPU-seconds, per setting, from two kinds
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

use anyhow::Context as _;
use clap::Args;
use offdyn_client::stats::{mean, sem};
use plotters::prelude::*;
use serde::Deserialize;

use crate::experiment::{TrainSpec, read_json};
use crate::report::scan;
use crate::util::{command_line, git_revision};

/// Flags of `offdyn curves`.
#[derive(Debug, Args)]
#[command(
    long_about = "Draw learning curves: normalized score against training CPU-seconds for each \
setting, one line per method (the mean over training seeds, bars of one standard error), with \
the target data's own score as a dashed line.\n\n\
Reads snapshot curves (OUT/<setting>/<method>/seed<k>/points.json written by \
scripts/curves/ours.sh: one long run evaluated after several update counts) and finished runs \
of experiment grids (--grid-runs, one directory per grid: each run is one point at its \
measured training CPU-seconds). Writes the page, <stem>/<setting>.png and <stem>/curves.json."
)]
pub struct CurvesArgs {
    /// Directory of snapshot curves (`<setting>/<method>/seed<k>/points.json`).
    #[arg(long, value_name = "DIR")]
    snapshots: Option<PathBuf>,
    /// Run directories of experiment grids, one per grid (repeatable).
    #[arg(long, value_name = "DIR")]
    grid_runs: Vec<PathBuf>,
    /// `table1.json` whose settings' `target_data` draw the reference line.
    #[arg(long, value_name = "FILE", default_value = "docs/results/table1.json")]
    table1: PathBuf,
    /// The page to write; PNGs and curves.json go to `<stem>/` beside it.
    #[arg(long, value_name = "FILE", default_value = "docs/results/curves.md")]
    out: PathBuf,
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

/// A curve's point over training seeds.
#[derive(Debug, Clone, serde::Serialize)]
struct Point {
    updates: u64,
    cpu_s: f64,
    mean: f64,
    sem: f64,
    seeds: usize,
    per_seed: Vec<f64>,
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

fn read_snapshots(root: &Path, curves: &mut Curves) -> anyhow::Result<()> {
    let dirs = |d: &Path| -> anyhow::Result<Vec<PathBuf>> {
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
                    anyhow::bail!("{}: the directory must be named seed<k>", seed.display());
                };
                for p in pf.points {
                    let Some(cpu_s) = p.train_cpu_s else {
                        anyhow::bail!("{}: a point without train_cpu_s", file.display());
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

fn read_grid_runs(dir: &Path, curves: &mut Curves) -> anyhow::Result<()> {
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

/// Run `offdyn curves`.
pub fn run(a: CurvesArgs) -> anyhow::Result<()> {
    let mut curves = Curves::new();
    if let Some(d) = &a.snapshots {
        read_snapshots(d, &mut curves)?;
    }
    for d in &a.grid_runs {
        read_grid_runs(d, &mut curves)?;
    }
    anyhow::ensure!(
        !curves.is_empty(),
        "no points found (give --snapshots and/or --grid-runs with finished runs)"
    );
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
        plot(&png, setting, methods, td)?;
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

fn plot(
    path: &Path,
    setting: &str,
    methods: &[(String, Vec<Point>)],
    target_data: Option<f64>,
) -> anyhow::Result<()> {
    let colors = offdyn_client::plot::COLORS;
    let err = |e: String| anyhow::anyhow!("plot {}: {e}", path.display());
    let all = methods.iter().flat_map(|m| m.1.iter());
    let x_max = all.clone().map(|p| p.cpu_s).fold(60.0f64, f64::max) * 1.05;
    let y_hi = all
        .clone()
        .map(|p| p.mean + p.sem)
        .chain(target_data)
        .fold(10.0f64, f64::max)
        * 1.15;
    let y_lo = all.map(|p| p.mean - p.sem).fold(0.0f64, f64::min);
    let tmp = path.with_extension("tmp.png");
    {
        let root = BitMapBackend::new(&tmp, (820, 520)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!("{setting}: score against training CPU-seconds"),
                ("sans-serif", 20),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..x_max, y_lo..y_hi)
            .map_err(|e| err(e.to_string()))?;
        chart
            .configure_mesh()
            .x_desc("training CPU-seconds")
            .y_desc("normalized score")
            .draw()
            .map_err(|e| err(e.to_string()))?;
        if let Some(t) = target_data {
            chart
                .draw_series(DashedLineSeries::new(
                    [(0.0, t), (x_max, t)],
                    6,
                    4,
                    BLACK.stroke_width(1),
                ))
                .map_err(|e| err(e.to_string()))?
                .label(format!("target data {t:.1}"))
                .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], BLACK));
        }
        for (i, (m, pts)) in methods.iter().enumerate() {
            let c = colors[i % colors.len()];
            chart
                .draw_series(LineSeries::new(
                    pts.iter().map(|p| (p.cpu_s, p.mean)),
                    c.stroke_width(2),
                ))
                .map_err(|e| err(e.to_string()))?
                .label(m.clone())
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], c.stroke_width(2)));
            chart
                .draw_series(pts.iter().map(|p| {
                    ErrorBar::new_vertical(
                        p.cpu_s,
                        p.mean - p.sem,
                        p.mean,
                        p.mean + p.sem,
                        c.filled(),
                        6,
                    )
                }))
                .map_err(|e| err(e.to_string()))?;
            chart
                .draw_series(
                    pts.iter()
                        .map(|p| Circle::new((p.cpu_s, p.mean), 3, c.filled())),
                )
                .map_err(|e| err(e.to_string()))?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerRight)
            .draw()
            .map_err(|e| err(e.to_string()))?;
        root.present().map_err(|e| err(e.to_string()))?;
    }
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points of several seeds at one update count average their scores and CPU-seconds, and
    /// the standard error is over the seeds.
    #[test]
    fn seed_points_average_into_one_point() {
        let mut m = BTreeMap::new();
        m.insert(
            10,
            vec![
                SeedPoint {
                    seed: 0,
                    updates: 10,
                    cpu_s: 100.0,
                    score: 40.0,
                },
                SeedPoint {
                    seed: 1,
                    updates: 10,
                    cpu_s: 110.0,
                    score: 60.0,
                },
            ],
        );
        m.insert(
            5,
            vec![SeedPoint {
                seed: 0,
                updates: 5,
                cpu_s: 50.0,
                score: 20.0,
            }],
        );
        let p = points(&m);
        assert_eq!(p.len(), 2);
        assert_eq!((p[0].updates, p[0].seeds, p[0].sem), (5, 1, 0.0));
        assert_eq!((p[1].cpu_s, p[1].mean), (105.0, 50.0));
        // Sample std of (40, 60) is 14.14; over sqrt(2): 10.
        assert!((p[1].sem - 10.0).abs() < 1e-12);
    }

    /// A snapshot directory is read into per-seed points and a page with a PNG per setting.
    #[test]
    fn snapshot_curves_make_a_page_and_a_png() {
        let tmp = tempfile::tempdir().unwrap();
        for (seed, score) in [(0, 30.0), (1, 50.0)] {
            let d = tmp
                .path()
                .join("curves/hopper-foot-friction/ours")
                .join(format!("seed{seed}"));
            std::fs::create_dir_all(&d).unwrap();
            let pts = serde_json::json!({"config": {}, "points": [
                {"updates": 4000, "train_cpu_s": 80.0 + seed as f64, "resumed_at": 0, "normalized_mean": score, "normalized_std": 5.0, "episodes": 30},
                {"updates": 8000, "train_cpu_s": 160.0, "resumed_at": 0, "normalized_mean": score + 10.0, "normalized_std": 5.0, "episodes": 30}
            ]});
            std::fs::write(d.join("points.json"), pts.to_string()).unwrap();
        }
        let out = tmp.path().join("docs/curves.md");
        run(CurvesArgs {
            snapshots: Some(tmp.path().join("curves")),
            grid_runs: vec![],
            table1: tmp.path().join("absent.json"),
            out: out.clone(),
        })
        .unwrap();
        let page = std::fs::read_to_string(&out).unwrap();
        assert!(
            page.contains("| ours | 4000 | 80 | 40.0 ± 10.0 | 2 | 30.0, 50.0 |"),
            "{page}"
        );
        assert!(
            page.contains("| ours | 8000 | 160 | 50.0 ± 10.0 | 2 |"),
            "{page}"
        );
        let png = tmp.path().join("docs/curves/hopper-foot-friction.png");
        assert!(std::fs::metadata(&png).unwrap().len() > 1000);
        let json: serde_json::Value =
            read_json(&tmp.path().join("docs/curves/curves.json")).unwrap();
        assert_eq!(
            json["hopper-foot-friction"]["methods"]["ours"][1]["updates"],
            8000
        );

        // A point without its CPU-seconds is an error naming the file.
        let bad = tmp.path().join("curves/hopper-foot-friction/ours/seed2");
        std::fs::create_dir_all(&bad).unwrap();
        std::fs::write(
            bad.join("points.json"),
            r#"{"points": [{"updates": 1, "train_cpu_s": null, "normalized_mean": 1.0}]}"#,
        )
        .unwrap();
        let e = run(CurvesArgs {
            snapshots: Some(tmp.path().join("curves")),
            grid_runs: vec![],
            table1: tmp.path().join("absent.json"),
            out,
        })
        .unwrap_err();
        assert!(format!("{e:#}").contains("seed2"), "{e:#}");

        // One point per training seed: a second source of the same seed and count is dropped.
        let mut c = Curves::new();
        for score in [1.0, 2.0] {
            add(
                &mut c,
                "s",
                "m",
                SeedPoint {
                    seed: 0,
                    updates: 4,
                    cpu_s: 1.0,
                    score,
                },
            );
        }
        assert_eq!(c[&("s".into(), "m".into())][&4].len(), 1);
        assert_eq!(c[&("s".into(), "m".into())][&4][0].score, 1.0);
    }
}
