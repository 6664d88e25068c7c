//! The trainer's one plotting module: minimal SVG line plots (success rate against
//! training episodes) for run directories and comparisons, no dependencies.

use std::fmt::Write;

/// One named series of (x, y) points, y in [0, 1].
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

const COLOURS: [&str; 6] = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b",
];

/// The plot area inside the SVG document: pixel size, margins, and the x range.
struct Frame {
    w: f64,
    h: f64,
    left: f64,
    right: f64,
    top: f64,
    bottom: f64,
    x_max: f64,
}

impl Frame {
    fn px(&self, x: f64) -> f64 {
        self.left + (self.w - self.left - self.right) * x / self.x_max
    }
    fn py(&self, y: f64) -> f64 {
        self.top + (self.h - self.top - self.bottom) * (1.0 - y.clamp(0.0, 1.0))
    }

    /// Grid lines with percent labels, x ticks, both axes and their labels.
    fn axes(&self, svg: &mut String, x_label: &str, y_label: &str) {
        let (w, h, left, right, top, bottom) =
            (self.w, self.h, self.left, self.right, self.top, self.bottom);
        for k in 0..=5 {
            let y = k as f64 / 5.0;
            let _ = write!(
                svg,
                r##"<line x1="{l}" x2="{r}" y1="{y0}" y2="{y0}" stroke="#ddd"/><text x="{t}" y="{y1}" text-anchor="end">{p}%</text>"##,
                l = left,
                r = w - right,
                y0 = self.py(y),
                t = left - 6.0,
                y1 = self.py(y) + 4.0,
                p = (y * 100.0) as u32
            );
            let x = self.x_max * k as f64 / 5.0;
            let _ = write!(
                svg,
                r#"<text x="{}" y="{}" text-anchor="middle">{:.0}</text>"#,
                self.px(x),
                h - bottom + 18.0,
                x
            );
        }
        let _ = write!(
            svg,
            r#"<line x1="{left}" x2="{left}" y1="{top}" y2="{}" stroke="black"/><line x1="{left}" x2="{}" y1="{}" y2="{}" stroke="black"/>"#,
            h - bottom,
            w - right,
            h - bottom,
            h - bottom
        );
        let _ = write!(
            svg,
            r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
            (w - right + left) / 2.0,
            h - 12.0,
            escape(x_label)
        );
        let _ = write!(
            svg,
            r#"<text transform="translate(16,{}) rotate(-90)" text-anchor="middle">{}</text>"#,
            (h - bottom + top) / 2.0,
            escape(y_label)
        );
    }

    /// Series `i` as a polyline with its legend entry.
    fn series(&self, svg: &mut String, i: usize, s: &Series) {
        let colour = COLOURS[i % COLOURS.len()];
        let path: Vec<String> = s
            .points
            .iter()
            .map(|(x, y)| format!("{:.1},{:.1}", self.px(*x), self.py(*y)))
            .collect();
        let _ = write!(
            svg,
            r#"<polyline fill="none" stroke="{colour}" stroke-width="2" points="{}"/>"#,
            path.join(" ")
        );
        let ly = self.top + 18.0 * i as f64 + 10.0;
        let x = self.w - self.right;
        let _ = write!(
            svg,
            r#"<line x1="{}" x2="{}" y1="{ly}" y2="{ly}" stroke="{colour}" stroke-width="3"/><text x="{}" y="{}">{}</text>"#,
            x + 10.0,
            x + 30.0,
            x + 36.0,
            ly + 4.0,
            escape(&s.name)
        );
    }
}

/// Renders `series` as an SVG document with axes, a legend and a title.
pub fn line_plot(title: &str, x_label: &str, y_label: &str, series: &[Series]) -> String {
    let x_max = series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.0))
        .fold(1.0f64, f64::max);
    let frame = Frame {
        w: 720.0,
        h: 420.0,
        left: 60.0,
        right: 170.0,
        top: 40.0,
        bottom: 50.0,
        x_max,
    };
    let (w, h) = (frame.w, frame.h);
    let mut svg = String::new();
    let _ = write!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = write!(svg, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
    let _ = write!(
        svg,
        r#"<text x="{}" y="22" font-size="15" text-anchor="middle">{}</text>"#,
        (w - frame.right + frame.left) / 2.0,
        escape(title)
    );
    frame.axes(&mut svg, x_label, y_label);
    for (i, s) in series.iter().enumerate() {
        frame.series(&mut svg, i, s);
    }
    svg.push_str("</svg>\n");
    svg
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plot_contains_every_series_and_escapes_text() {
        let svg = line_plot(
            "a < b",
            "episodes",
            "success",
            &[
                Series {
                    name: "one".into(),
                    points: vec![(0.0, 0.0), (10.0, 1.0)],
                },
                Series {
                    name: "two".into(),
                    points: vec![(5.0, 0.5)],
                },
            ],
        );
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert_eq!(svg.matches("<polyline").count(), 2);
        assert!(svg.contains("a &lt; b") && svg.contains(">one<") && svg.contains(">two<"));
    }
}
