//! PNG plots (plotters, bitmap backend).

use std::path::Path;

use plotters::prelude::*;

use crate::ClientError;

/// One line: `(x, mean, std)` points.
#[derive(Debug, Clone, PartialEq)]
pub struct Line {
    /// Legend label.
    pub label: String,
    /// Points, in x order.
    pub points: Vec<(f64, f64, f64)>,
}

/// The series colours of every plot of the project, in order.
pub const COLORS: [RGBColor; 6] = [
    RGBColor(230, 120, 20),
    RGBColor(40, 110, 200),
    RGBColor(40, 160, 60),
    RGBColor(200, 40, 40),
    RGBColor(140, 80, 180),
    RGBColor(100, 100, 100),
];

/// Mean +- std against mass, one line per model, the interpolation range `(lo, hi)` shaded
/// (the paper's Figure 3 layout). Written to a temp file and renamed into `path`.
pub fn plot_sweep(
    path: &Path,
    title: &str,
    lines: &[Line],
    shade: (f64, f64),
) -> Result<(), ClientError> {
    offdyn_planner::io::write_atomic_with(path, ClientError::io, |tmp| {
        draw(tmp, title, lines, shade).map_err(|message| ClientError::Plot {
            path: path.display().to_string(),
            message,
        })
    })
}

fn draw(path: &Path, title: &str, lines: &[Line], shade: (f64, f64)) -> Result<(), String> {
    let all: Vec<&(f64, f64, f64)> = lines.iter().flat_map(|l| &l.points).collect();
    let (mut x0, mut x1) = (shade.0.min(shade.1), shade.0.max(shade.1));
    let (mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY);
    for &&(x, m, s) in &all {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(m - s);
        y1 = y1.max(m + s);
    }
    if !y0.is_finite() || !y1.is_finite() {
        (y0, y1) = (0.0, 1.0);
    }
    let pad = ((y1 - y0) * 0.08).max(1.0);
    let (y0, y1) = (y0 - pad, y1 + pad);
    let (x0, x1) = (x0 - 0.5, x1 + 0.5);

    let root = BitMapBackend::new(path, (960, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(72)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("total mass (kg)")
        .y_desc("mean return")
        .draw()
        .map_err(|e| e.to_string())?;
    chart
        .draw_series(std::iter::once(Rectangle::new(
            [(shade.0.min(shade.1), y0), (shade.0.max(shade.1), y1)],
            RGBColor(120, 120, 120).mix(0.12).filled(),
        )))
        .map_err(|e| e.to_string())?;
    for (i, line) in lines.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        chart
            .draw_series(LineSeries::new(
                line.points.iter().map(|&(x, m, _)| (x, m)),
                color.stroke_width(2),
            ))
            .map_err(|e| e.to_string())?
            .label(line.label.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
        chart
            .draw_series(line.points.iter().map(|&(x, m, s)| {
                ErrorBar::new_vertical(x, m - s, m, m + s, color.stroke_width(1), 8)
            }))
            .map_err(|e| e.to_string())?;
        chart
            .draw_series(
                line.points
                    .iter()
                    .map(|&(x, m, _)| Circle::new((x, m), 4, color.filled())),
            )
            .map_err(|e| e.to_string())?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(|e| e.to_string())?;
    root.present().map_err(|e| e.to_string())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_a_png() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("sweep.png");
        let lines = vec![
            Line {
                label: "a".into(),
                points: vec![(3.0, 10.0, 2.0), (7.0, 30.0, 1.0), (14.0, 20.0, 5.0)],
            },
            Line {
                label: "b".into(),
                points: vec![(3.0, -5.0, 0.0)],
            },
        ];
        plot_sweep(&path, "t", &lines, (7.0, 14.0)).expect("draws");
        let bytes = std::fs::read(&path).expect("written");
        assert_eq!(&bytes[1..4], b"PNG");
        assert!(!dir.path().join(".tmp-sweep.png").exists());
    }
}
