//! The report's files, written atomically into one directory: `robustness.csv` (one row per
//! controller and conditions), `sweeps.csv` (one row per controller and sweep level),
//! `robustness.json` (all of it, with the profiles' definitions and the blobs),
//! `noise.svg` and `latency.svg` (success against each sweep, through [`crate::plot`]) and
//! `robustness.md` (the tables, ready for the README).

use std::path::Path;

use super::{Report, Row, SweepRow};
use crate::error::{Result, TrainError};
use crate::plot::{Series, line_plot};
use crate::run::output::write_json;
use crate::table::write_csv;

/// Writes every file of `report` into `dir` (created if missing).
///
/// # Errors
/// The directory cannot be created, or a file cannot be drawn or written.
pub fn write(dir: &Path, report: &Report) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(TrainError::io(dir))?;
    write_csv(&dir.join("robustness.csv"), &report.rows)?;
    write_csv(&dir.join("sweeps.csv"), &report.sweeps)?;
    write_json(&dir.join("robustness.json"), report)?;
    let noise = sweep_svg(
        report,
        "noise_scale",
        "success against sensor noise (no delay, nominal dynamics)",
        "sensor noise, multiples of the realistic profile's",
    )?;
    atomic_file::write(&dir.join("noise.svg"), noise.as_bytes())?;
    let latency = sweep_svg(
        report,
        "delay_steps",
        "success against latency (exact sensor, nominal dynamics)",
        "observation delay, control steps of 40 ms",
    )?;
    atomic_file::write(&dir.join("latency.svg"), latency.as_bytes())?;
    atomic_file::write(&dir.join("robustness.md"), markdown(report).as_bytes())?;
    Ok(())
}

/// One line per controller: success against the sweep's level.
///
/// # Errors
/// [`TrainError::Plot`] if plotters cannot draw it.
pub fn sweep_svg(report: &Report, sweep: &str, title: &str, x_label: &str) -> Result<String> {
    let rows: Vec<&SweepRow> = report.sweeps.iter().filter(|r| r.sweep == sweep).collect();
    let series: Vec<Series> = in_order(rows.iter().map(|r| r.controller.as_str()))
        .into_iter()
        .map(|name| Series {
            points: rows
                .iter()
                .filter(|r| r.controller == name)
                .map(|r| (r.level, r.success_rate))
                .collect(),
            name,
        })
        .collect();
    line_plot(title, x_label, "success", &series)
}

/// The distinct names of `names`, in order of first appearance.
fn in_order<'a>(names: impl Iterator<Item = &'a str>) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for n in names {
        if !out.iter().any(|o| o == n) {
            out.push(n.to_string());
        }
    }
    out
}

/// `98.9 % (98.0–99.4)`.
fn cell(rate: f64, lo: f64, hi: f64) -> String {
    format!(
        "{:.1} % ({:.1}–{:.1})",
        100.0 * rate,
        100.0 * lo,
        100.0 * hi
    )
}

/// A Markdown table: `header`, then one line per controller with `value(controller, column)`.
fn table(
    header: &[String],
    controllers: &[String],
    value: impl Fn(&str, usize) -> Option<String>,
) -> String {
    let mut md = format!("| controller | {} |\n", header.join(" | "));
    md += &format!("|---|{}\n", "---|".repeat(header.len()));
    for c in controllers {
        let cells: Vec<String> = (0..header.len())
            .map(|k| value(c, k).unwrap_or_else(|| "–".into()))
            .collect();
        md += &format!("| {c} | {} |\n", cells.join(" | "));
    }
    md
}

/// The conditions table and both sweeps as Markdown.
pub fn markdown(report: &Report) -> String {
    let columns: Vec<(String, &str)> = {
        let mut cols: Vec<(String, &str)> = Vec::new();
        for r in &report.rows {
            if !cols
                .iter()
                .any(|(p, k)| *p == r.profile && *k == r.perturbation)
            {
                cols.push((r.profile.clone(), r.perturbation));
            }
        }
        cols
    };
    let header: Vec<String> = columns
        .iter()
        .map(|(p, k)| match *k {
            "none" => format!("`{p}`"),
            k => format!("`{p}` + {k}"),
        })
        .collect();
    let controllers = in_order(report.rows.iter().map(|r| r.controller.as_str()));
    let find = |c: &str, k: usize| -> Option<&Row> {
        let (p, kind) = &columns[k];
        report
            .rows
            .iter()
            .find(|r| r.controller == c && r.profile == *p && r.perturbation == *kind)
    };
    let mut md = format!(
        "Success, {} episodes per cell (the same harness episode seeds of seed {} in every \
         cell; Wilson 95 % intervals):\n\n",
        report.episodes, report.seed
    );
    md += &table(&header, &controllers, |c, k| {
        find(c, k).map(|r| cell(r.success_rate, r.ci95_low, r.ci95_high))
    });
    for (sweep, what, unit) in [
        (
            "noise_scale",
            "sensor noise (multiples of `realistic`'s, no delay, nominal dynamics)",
            "×",
        ),
        (
            "delay_steps",
            "latency (columns: the observation this many 40 ms control steps old; exact sensor)",
            "",
        ),
    ] {
        let rows: Vec<&SweepRow> = report.sweeps.iter().filter(|r| r.sweep == sweep).collect();
        let mut levels: Vec<f64> = Vec::new();
        for r in &rows {
            if !levels.contains(&r.level) {
                levels.push(r.level);
            }
        }
        let header: Vec<String> = levels.iter().map(|l| format!("{l}{unit}")).collect();
        let controllers = in_order(rows.iter().map(|r| r.controller.as_str()));
        md += &format!("\nSuccess against {what}:\n\n");
        md += &table(&header, &controllers, |c, k| {
            rows.iter()
                .find(|r| r.controller == c && r.level == levels[k])
                .map(|r| format!("{:.1} %", 100.0 * r.success_rate))
        });
    }
    md
}
