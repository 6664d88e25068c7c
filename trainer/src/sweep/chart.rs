//! `sweep.svg`: per-seed success of the f32 and int8 blobs and of the heads sequenced by
//! the expert, with the f32 interval as an error bar.

use plotters::prelude::*;

use super::table::{Row, Status};

const SIZE: (u32, u32) = (820, 440);

/// The series drawn: (name, value, colour, x offset within the seed's slot).
type Series = (&'static str, fn(&Row) -> Option<f64>, RGBColor, f64);

const SERIES: [Series; 3] = [
    (
        "f32 (arbiter), 95 % CI",
        |r| r.f32_success,
        RGBColor(31, 119, 180),
        -0.2,
    ),
    (
        "int8 (arbiter)",
        |r| r.int8_success,
        RGBColor(255, 127, 14),
        0.0,
    ),
    (
        "heads, expert-sequenced",
        |r| r.heads_expert_success,
        RGBColor(44, 160, 44),
        0.2,
    ),
];

/// The completed rows with their slot on the x axis.
fn done_rows(rows: &[Row]) -> impl Iterator<Item = (usize, &Row)> {
    rows.iter()
        .enumerate()
        .filter(|(_, r)| r.status == Status::Ok)
}

/// Renders the completed rows; seeds without figures leave their slot empty.
pub fn svg(rows: &[Row]) -> Result<String, String> {
    let done: Vec<&Row> = rows.iter().filter(|r| r.status == Status::Ok).collect();
    let lowest = done
        .iter()
        .flat_map(|r| SERIES.iter().filter_map(|s| (s.1)(r)).chain(r.f32_ci_low))
        .fold(0.95f64, f64::min);
    // Percent axis from a round value below the worst figure to 100.
    let y_min = ((lowest * 100.0 - 1.0) / 5.0).floor() * 5.0;
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let n = rows.len().max(1);
        let mut chart = ChartBuilder::on(&root)
            .caption("trainer sweep: success per seed", ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(52)
            .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), y_min..100.5f64)
            .map_err(|e| e.to_string())?;
        let seeds: Vec<u64> = rows.iter().map(|r| r.seed).collect();
        chart
            .configure_mesh()
            .x_labels(n.min(40))
            .x_label_formatter(&|x| {
                let i = x.round();
                if (x - i).abs() < 1e-6 && i >= 0.0 {
                    seeds.get(i as usize).map_or(String::new(), u64::to_string)
                } else {
                    String::new()
                }
            })
            .x_desc("seed")
            .y_desc("success, % of evaluation episodes")
            .draw()
            .map_err(|e| e.to_string())?;
        let at = |i: usize, value: f64| (i as f64, 100.0 * value);
        chart
            .draw_series(done_rows(rows).filter_map(|(i, r)| {
                let (lo, hi) = (r.f32_ci_low?, r.f32_ci_high?);
                let x = i as f64 + SERIES[0].3;
                Some(ErrorBar::new_vertical(
                    x,
                    100.0 * lo,
                    at(i, r.f32_success?).1,
                    100.0 * hi,
                    SERIES[0].2.stroke_width(1),
                    6,
                ))
            }))
            .map_err(|e| e.to_string())?;
        for (name, value, colour, offset) in SERIES {
            chart
                .draw_series(done_rows(rows).filter_map(|(i, r)| {
                    let (x, y) = at(i, value(r)?);
                    Some(Circle::new((x + offset, y), 4, colour.filled()))
                }))
                .map_err(|e| e.to_string())?
                .label(name)
                .legend(move |(x, y)| Circle::new((x, y), 4, colour.filled()));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_marker_per_figure_and_the_seeds_on_the_axis() {
        let mut a = Row::pending(11);
        a.status = Status::Ok;
        a.f32_success = Some(0.97);
        a.f32_ci_low = Some(0.96);
        a.f32_ci_high = Some(0.98);
        a.int8_success = Some(0.96);
        let mut b = Row::pending(12);
        b.status = Status::Ok;
        b.heads_expert_success = Some(0.99);
        let svg = svg(&[a, b, Row::pending(13)]).expect("svg");
        assert!(svg.starts_with("<svg"), "{}", &svg[..svg.len().min(80)]);
        // Three figures plus three legend markers, filled; the error bar's centre, open.
        let open = svg.matches(r##"fill="none" stroke="#1F77B4""##).count();
        assert_eq!(svg.matches("<circle").count() - open, 6, "{svg}");
        assert_eq!(open, 1, "one f32 interval: {svg}");
        for seed in ["11", "12", "13"] {
            assert!(svg.lines().any(|l| l.trim() == seed), "seed {seed} missing");
        }
    }
}
