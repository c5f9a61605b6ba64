//! Figure 2: the context ablation (a PNG beside the page and its table).

use std::fmt::Write as _;
use std::path::Path;

use plotters::prelude::*;

use super::cells::{ABLATION_METHODS, Cell, CellMap, Cells, ablation_label, list_w};
use super::page::rel_fig;
use crate::error::{LabError, Result};
use crate::method::Method;

/// The Figure 2 section; draws `ablation.png` into `fig_dir` when an ablation run finished.
pub(crate) fn ablation(w: &mut String, settings: &[&str], c: &Cells, fig_dir: &Path) -> Result<()> {
    let (cells, cells_w0, configured_w) = (&c.at_w, &c.w0, &c.configured_w);
    writeln!(w, "\n## Figure 2: context ablation\n")?;
    let abl_settings: Vec<&str> = settings
        .iter()
        .copied()
        .filter(|s| {
            ABLATION_METHODS
                .iter()
                .filter(|&&m| m != Method::Ours)
                .any(|&m| cells.contains_key(&(s.to_string(), m)))
        })
        .collect();
    if abl_settings.is_empty() {
        writeln!(
            w,
            "Not run: no finished ablation run (r, r+oh, r+ds, r+ds+ia)."
        )?;
    } else {
        let png = fig_dir.join("ablation.png");
        let bars = |map: &CellMap, s: &str| -> Vec<Option<(f64, f64)>> {
            ABLATION_METHODS
                .iter()
                .map(|&m| {
                    map.get(&(s.to_string(), m))
                        .and_then(|c| c.mean().map(|v| (v, c.std())))
                })
                .collect()
        };
        let groups: Vec<BarGroup> = abl_settings
            .iter()
            .map(|s| (s.to_string(), bars(cells, s), bars(cells_w0, s)))
            .collect();
        let any_w0 = groups.iter().any(|g| g.2.iter().any(Option::is_some));
        plot_ablation(&png, &groups)?;
        writeln!(w, "![ablation]({})\n", rel_fig(fig_dir, "ablation.png"))?;
        let abl_w: Vec<f32> = ABLATION_METHODS
            .iter()
            .filter_map(|m| configured_w.get(m))
            .flatten()
            .copied()
            .collect();
        let abl_w = list_w(&abl_w);
        if any_w0 {
            writeln!(
                w,
                "Solid bars and rows `configured`: each bundle's configured guidance (w = \
                 {abl_w}); outlined bars and rows `w = 0`: the same bundles, seeds and episodes \
                 sampled at w = 0 (unconditionally: the context is ignored).\n"
            )?;
        }
        write!(w, "| setting | guidance |")?;
        for m in ABLATION_METHODS {
            write!(w, " {} |", ablation_label(m))?;
        }
        writeln!(w)?;
        writeln!(w, "|---|---|{}", "---|".repeat(ABLATION_METHODS.len()))?;
        for s in &abl_settings {
            let mut rows = vec![(format!("configured (w = {abl_w})"), cells)];
            if any_w0 {
                rows.push(("w = 0".to_string(), cells_w0));
            }
            for (label, map) in rows {
                write!(w, "| {s} | {label} |")?;
                for m in ABLATION_METHODS {
                    let t = map
                        .get(&(s.to_string(), m))
                        .and_then(Cell::render)
                        .unwrap_or_else(|| "not run".into());
                    write!(w, " {t} |")?;
                }
                writeln!(w)?;
            }
        }
        order_check(w, &abl_settings, cells)?;
    }

    Ok(())
}

/// The paper's Figure 2 order, `R < R+OH < R+DS < R+DS+ID` and `R+DS+IA < R+DS` (Section V-C),
/// as `(lower, higher)` pairs.
const PAPER_ORDER: [(Method, Method); 4] = [
    (Method::R, Method::ROh),
    (Method::ROh, Method::RDs),
    (Method::RDs, Method::Ours),
    (Method::RDsIa, Method::RDs),
];

/// Per setting, whether each relation of [`PAPER_ORDER`] holds at the configured guidance,
/// and whether the gap is resolved (more than twice the two cells' combined standard error).
fn order_check(w: &mut String, settings: &[&str], cells: &CellMap) -> Result<()> {
    writeln!(
        w,
        "\nThe paper's order, checked per setting at the configured guidance: `holds` or \
         `fails`, and `resolved` where the gap is more than twice the two cells' combined \
         standard error (the sem of a one-seed cell is over its episodes).\n"
    )?;
    write!(w, "| setting |")?;
    for (lo, hi) in PAPER_ORDER {
        write!(w, " {} < {} |", ablation_label(lo), ablation_label(hi))?;
    }
    writeln!(w, " holds |")?;
    writeln!(w, "|---|{}---|", "---|".repeat(PAPER_ORDER.len()))?;
    for s in settings {
        write!(w, "| {s} |")?;
        let mut held = 0;
        let mut checked = 0;
        for (lo, hi) in PAPER_ORDER {
            let cell = |m: Method| {
                cells
                    .get(&(s.to_string(), m))
                    .filter(|c| c.mean().is_some())
            };
            let text = match (cell(lo), cell(hi)) {
                (Some(a), Some(b)) => {
                    let (ma, mb) = (a.mean().unwrap_or(0.0), b.mean().unwrap_or(0.0));
                    let gap = mb - ma;
                    let resolved = gap.abs() > 2.0 * a.sem().hypot(b.sem());
                    checked += 1;
                    if gap > 0.0 {
                        held += 1;
                    }
                    format!(
                        "{} ({gap:+.1}{})",
                        if gap > 0.0 { "holds" } else { "fails" },
                        if resolved { ", resolved" } else { "" }
                    )
                }
                _ => "not run".into(),
            };
            write!(w, " {text} |")?;
        }
        writeln!(w, " {held} of {checked} |")?;
    }
    Ok(())
}

/// One group of bars: a setting and, per ablation method, `(mean, std)` when it has runs, at
/// the configured guidance and at w = 0.
type BarGroup = (String, Vec<Option<(f64, f64)>>, Vec<Option<(f64, f64)>>);

/// Grouped bars: one group per setting, per ablation method a solid bar at the configured
/// guidance and, where a run has it, a light bar at w = 0 beside it (mean, whisker ± std).
fn plot_ablation(path: &Path, groups: &[BarGroup]) -> Result<()> {
    let colors = [
        RGBColor(255, 140, 0),   // r: orange
        RGBColor(135, 206, 250), // r+oh: light blue
        RGBColor(30, 90, 200),   // r+ds: blue
        RGBColor(0, 150, 60),    // r+ds+id: green
        RGBColor(150, 220, 140), // r+ds+ia: light green
    ];
    let err = |e: String| LabError::msg(format!("plot {}: {e}", path.display()));
    let io_err =
        |p: &Path, e: std::io::Error| LabError::msg(format!("cannot write {}: {e}", p.display()));
    offdyn_models::io::write_atomic_with(path, io_err, |tmp| {
        let width = (240 * groups.len() as u32 + 200).max(700);
        let root = BitMapBackend::new(tmp, (width, 480)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let vals = groups
            .iter()
            .flat_map(|g| g.1.iter().chain(g.2.iter()).flatten());
        let y_max = vals.clone().map(|(m, s)| m + s).fold(10.0f64, f64::max) * 1.4; // headroom for the legend
        let y_min = vals.map(|(m, s)| m - s).fold(0.0f64, f64::min);
        let n = groups.len();
        let names: Vec<String> = groups.iter().map(|g| g.0.clone()).collect();
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "Ablation: normalized score by context set",
                ("sans-serif", 22),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..n as f64, y_min..y_max)
            .map_err(|e| err(e.to_string()))?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n.max(1) * 2 + 1)
            .x_label_formatter(&|x| {
                let i = x.floor() as usize;
                if (x - i as f64 - 0.5).abs() < 0.01 && i < names.len() {
                    names[i].clone()
                } else {
                    String::new()
                }
            })
            .y_desc("normalized score")
            .draw()
            .map_err(|e| err(e.to_string()))?;
        let any_w0 = groups.iter().any(|g| g.2.iter().any(Option::is_some));
        // Bars per method: configured guidance, and w = 0 beside it when any run has it.
        let per = if any_w0 { 2.0 } else { 1.0 };
        let k = ABLATION_METHODS.len() as f64 * per;
        for (mi, m) in ABLATION_METHODS.iter().enumerate() {
            let color = colors[mi];
            for (si, light) in [false, true].into_iter().enumerate() {
                if light && !any_w0 {
                    continue;
                }
                let bar = |gi: usize| {
                    let x0 = gi as f64 + 0.1 + 0.8 * (mi as f64 * per + si as f64) / k;
                    (x0, x0 + 0.8 / k * 0.9)
                };
                let value = |g: &BarGroup| if light { g.2[mi] } else { g.1[mi] };
                // w = 0: an outline in the method's colour (the fills stay distinct).
                let style = if light {
                    color.stroke_width(3)
                } else {
                    color.filled()
                };
                let drawn = chart
                    .draw_series(groups.iter().enumerate().filter_map(|(gi, g)| {
                        let (v, _) = value(g)?;
                        let (x0, x1) = bar(gi);
                        Some(Rectangle::new([(x0, 0.0), (x1, v)], style))
                    }))
                    .map_err(|e| err(e.to_string()))?;
                if !light {
                    drawn.label(ablation_label(*m)).legend(move |(x, y)| {
                        Rectangle::new([(x, y - 5), (x + 15, y + 5)], color.filled())
                    });
                }
                chart
                    .draw_series(groups.iter().enumerate().filter_map(|(gi, g)| {
                        let (v, s) = value(g)?;
                        let (x0, x1) = bar(gi);
                        let xc = (x0 + x1) / 2.0;
                        Some(PathElement::new(vec![(xc, v - s), (xc, v + s)], BLACK))
                    }))
                    .map_err(|e| err(e.to_string()))?;
            }
        }
        if any_w0 {
            chart
                .draw_series(std::iter::empty::<Rectangle<(f64, f64)>>())
                .map_err(|e| err(e.to_string()))?
                .label("solid: configured w; outlined: w = 0")
                .legend(|(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 15, y + 5)], BLACK.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| err(e.to_string()))?;
        root.present().map_err(|e| err(e.to_string()))?;
        Ok(())
    })
}
