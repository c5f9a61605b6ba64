//! The learning-curve PNG of one setting.

use std::path::Path;

use plotters::prelude::*;

use crate::error::{LabError, Result};

/// A curve's point over training seeds.
#[derive(Debug, Clone, serde::Serialize)]
pub(crate) struct Point {
    pub(crate) updates: u64,
    pub(crate) cpu_s: f64,
    pub(crate) mean: f64,
    pub(crate) sem: f64,
    pub(crate) seeds: usize,
    pub(crate) per_seed: Vec<f64>,
}

/// One setting's curves as a PNG at `path`.
pub(crate) fn plot(
    path: &Path,
    setting: &str,
    methods: &[(String, Vec<Point>)],
    target_data: Option<f64>,
) -> Result<()> {
    let colors = offdyn_client::plot::COLORS;
    let err = |e: String| LabError::msg(format!("plot {}: {e}", path.display()));
    let all = methods.iter().flat_map(|m| m.1.iter());
    let x_max = all.clone().map(|p| p.cpu_s).fold(60.0f64, f64::max) * 1.05;
    let y_hi = all
        .clone()
        .map(|p| p.mean + p.sem)
        .chain(target_data)
        .fold(10.0f64, f64::max)
        * 1.15;
    let y_lo = all.map(|p| p.mean - p.sem).fold(0.0f64, f64::min);
    let io_err =
        |p: &Path, e: std::io::Error| LabError::msg(format!("cannot write {}: {e}", p.display()));
    offdyn_models::io::write_atomic_with(path, io_err, |tmp| {
        let root = BitMapBackend::new(tmp, (820, 520)).into_drawing_area();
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
        Ok(())
    })
}
