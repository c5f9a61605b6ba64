//! Loss curves of a run's stages.

use std::fs;

use super::run_dir::RunDir;

/// Draw the loss curve of `stage` from `metrics.jsonl` into `loss_<stage>.png` (best effort:
/// a plotting failure is logged, not fatal).
pub fn plot_stage(run: &RunDir, stage: &str) {
    if let Err(e) = plot_stage_inner(run, stage) {
        tracing::warn!(stage, error = %e, "could not draw the loss curve");
    }
}

fn plot_stage_inner(run: &RunDir, stage: &str) -> Result<(), Box<dyn std::error::Error>> {
    use plotters::prelude::*;
    let text = fs::read_to_string(run.path.join("metrics.jsonl"))?;
    let pts: Vec<(f64, f64)> = text
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["stage"] == stage)
        .filter_map(|v| Some((v["step"].as_f64()?, v["loss"].as_f64()?)))
        .filter(|(_, l)| l.is_finite() && *l > 0.0)
        .collect();
    if pts.is_empty() {
        return Ok(());
    }
    let xmax = pts.iter().map(|p| p.0).fold(1.0, f64::max);
    let ymin = pts.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
    let ymax = pts.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
    let final_path = run.path.join(format!("loss_{stage}.png"));
    crate::io::write_atomic_with(
        &final_path,
        |_, e| e.into(),
        |tmp| {
            let root = BitMapBackend::new(tmp, (800, 480)).into_drawing_area();
            root.fill(&WHITE)?;
            let mut chart = ChartBuilder::on(&root)
                .caption(format!("{stage} loss"), ("sans-serif", 24))
                .margin(12)
                .x_label_area_size(36)
                .y_label_area_size(60)
                .build_cartesian_2d(0f64..xmax, (ymin * 0.9..ymax * 1.1).log_scale())?;
            chart
                .configure_mesh()
                .x_desc("step")
                .y_desc("loss")
                .draw()?;
            chart.draw_series(LineSeries::new(pts.iter().copied(), &BLUE))?;
            root.present()?;
            Ok(())
        },
    )
}
