//! The learning-curve PNG of a training run (plotters).

use std::path::Path;

use plotters::prelude::*;

use crate::error::{AgentError, Result};

/// `(env step, return)`.
pub type CurvePoint = (f64, f64);

/// Draws training-episode returns (light points) and evaluation means (line with markers)
/// against env steps into `path` (PNG, 900x500), through a temporary file.
pub fn plot_learning_curve(
    path: &Path,
    title: &str,
    episodes: &[CurvePoint],
    evals: &[CurvePoint],
) -> Result<()> {
    let err = |e: String| AgentError::Plot {
        path: path.to_path_buf(),
        why: e,
    };
    offdyn_planner::io::write_atomic_with(path, AgentError::io, |tmp| {
        let root = BitMapBackend::new(tmp, (900, 500)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let all = episodes.iter().chain(evals);
        let x_max = all.clone().map(|p| p.0).fold(1.0, f64::max);
        let y_min = all.clone().map(|p| p.1).fold(0.0, f64::min);
        let y_max = all.map(|p| p.1).fold(1.0, f64::max);
        let pad = 0.05 * (y_max - y_min).max(1.0);
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..x_max, (y_min - pad)..(y_max + pad))
            .map_err(|e| err(e.to_string()))?;
        chart
            .configure_mesh()
            .x_desc("environment steps")
            .y_desc("return")
            .draw()
            .map_err(|e| err(e.to_string()))?;
        chart
            .draw_series(
                episodes
                    .iter()
                    .map(|&(x, y)| Circle::new((x, y), 2, BLUE.mix(0.3).filled())),
            )
            .map_err(|e| err(e.to_string()))?
            .label("training episode")
            .legend(|(x, y)| Circle::new((x, y), 3, BLUE.mix(0.5).filled()));
        chart
            .draw_series(LineSeries::new(evals.iter().copied(), RED.stroke_width(2)))
            .map_err(|e| err(e.to_string()))?
            .label("evaluation (deterministic, mean)")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED.stroke_width(2)));
        chart
            .draw_series(
                evals
                    .iter()
                    .map(|&(x, y)| Circle::new((x, y), 3, RED.filled())),
            )
            .map_err(|e| err(e.to_string()))?;
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(|e| err(e.to_string()))?;
        root.present().map_err(|e| err(e.to_string()))?;
        Ok(())
    })
}
