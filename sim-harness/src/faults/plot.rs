//! `faults.svg`: success rate against fault level, one panel per fault kind (plotters).

use plotters::prelude::*;

use super::{FaultKind, SweepRow};
use crate::error::RunError;

/// Size of the whole figure, pixels (two by two panels).
const SIZE: (u32, u32) = (800, 600);
const LINE: RGBColor = RGBColor(0x1f, 0x77, 0xb4);

/// The SVG text: for each fault kind, success (0–100 %) against level, points joined in
/// sweep order. A kind without rows gets an empty panel.
///
/// # Errors
/// [`RunError::Render`] if plotters fails to lay the figure out.
pub fn to_svg(rows: &[SweepRow]) -> Result<String, RunError> {
    let mut svg = String::new();
    draw(&mut svg, rows).map_err(|e| RunError::Render {
        file: "faults.svg",
        reason: e.to_string(),
    })?;
    Ok(svg)
}

type DrawResult = Result<(), Box<dyn std::error::Error>>;

fn draw(svg: &mut String, rows: &[SweepRow]) -> DrawResult {
    let root = SVGBackend::with_string(svg, SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    for (panel, kind) in root.split_evenly((2, 2)).iter().zip(FaultKind::ALL) {
        let points: Vec<(f64, f64)> = rows
            .iter()
            .filter(|r| r.fault == kind.name())
            .map(|r| (r.level, 100.0 * r.success_rate))
            .collect();
        panel_of(panel, kind.name(), &points)?;
    }
    root.present()?;
    Ok(())
}

fn panel_of<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    kind: &str,
    points: &[(f64, f64)],
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let xmax = points.iter().map(|p| p.0).fold(0.0f64, f64::max).max(1e-9);
    let mut chart = ChartBuilder::on(area)
        .caption(format!("success vs {kind}"), ("sans-serif", 16))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(44)
        .build_cartesian_2d(0.0..xmax, 0.0..100.0)?;
    chart
        .configure_mesh()
        .max_light_lines(0)
        .x_desc(kind)
        .y_desc("success")
        .y_labels(5)
        .y_label_formatter(&|y| format!("{y:.0}%"))
        .draw()?;
    chart.draw_series(LineSeries::new(
        points.iter().copied(),
        LINE.stroke_width(2),
    ))?;
    chart.draw_series(points.iter().map(|&p| Circle::new(p, 3, LINE.filled())))?;
    Ok(())
}
