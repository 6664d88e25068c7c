//! The trainer's learning curves (success rate against training episodes) for run
//! directories and comparisons, drawn with plotters.

use plotters::prelude::*;

use crate::error::{Result, TrainError};

/// One named series of (x, y) points, y in [0, 1].
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

const SIZE: (u32, u32) = (760, 420);
const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// An SVG document with one line per series, y in percent.
///
/// # Errors
/// [`TrainError::Plot`] if plotters cannot draw it.
pub fn line_plot(title: &str, x_label: &str, y_label: &str, series: &[Series]) -> Result<String> {
    let x_max = series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.0))
        .fold(1.0f64, f64::max);
    let mut text = String::new();
    draw(&mut text, (title, x_label, y_label), series, x_max)
        .map_err(|e| TrainError::Plot(e.to_string()))?;
    Ok(text)
}

fn draw(
    text: &mut String,
    (title, x_label, y_label): (&str, &str, &str),
    series: &[Series],
    x_max: f64,
) -> std::result::Result<(), Box<dyn std::error::Error>> {
    let root = SVGBackend::with_string(text, SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 16))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(52)
        .build_cartesian_2d(0f64..x_max, 0f64..100.5f64)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .y_label_formatter(&|y| format!("{y:.0}%"))
        .draw()?;
    for (k, s) in series.iter().enumerate() {
        let colour = COLOURS[k % COLOURS.len()];
        let points = s
            .points
            .iter()
            .map(|&(x, y)| (x, 100.0 * y.clamp(0.0, 1.0)));
        chart
            .draw_series(LineSeries::new(points, colour.stroke_width(2)))?
            .label(s.name.as_str())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], colour.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::LowerRight)
        .draw()?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_path_per_series_and_the_labels_are_in_the_document() {
        let series = [
            Series {
                name: "approach (rolling)".into(),
                points: vec![(0.0, 0.1), (10.0, 0.5), (20.0, 0.97)],
            },
            Series {
                name: "choreographer (rolling)".into(),
                points: vec![(20.0, 0.2), (40.0, 0.99)],
            },
        ];
        let svg = line_plot("run", "training episodes", "success rate", &series).unwrap();
        assert!(svg.starts_with("<svg"), "{}", &svg[..40]);
        assert!(svg.contains("approach (rolling)") && svg.contains("choreographer (rolling)"));
        assert!(svg.contains("training episodes") && svg.contains("success rate"));
        assert!(svg.matches("<polyline").count() >= 2, "one line per series");
    }
}
