//! The sweep's files: `faults.csv` (one flat row per level, through `csv` + serde; the
//! `profile` column names the condition profile the level ran under, its full definition
//! is in `faults.json`),
//! `faults.json` (the rows as they are) and `faults.svg` ([`super::plot`]), written
//! atomically.

use std::path::Path;

use serde::{Serialize, Serializer};

use super::SweepRow;
use super::plot;
use crate::error::{RunError, SimError};

/// Writes `faults.csv`, `faults.json` and `faults.svg` into `dir` (created if missing).
///
/// # Errors
/// The directory cannot be created, a file cannot be rendered or written.
pub fn write(dir: &Path, rows: &[SweepRow]) -> Result<(), RunError> {
    std::fs::create_dir_all(dir).map_err(|source| SimError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let json = serde_json::to_string_pretty(rows).map_err(|e| RunError::Render {
        file: "faults.json",
        reason: e.to_string(),
    })?;
    atomic_file::write(&dir.join("faults.csv"), to_csv(rows)?.as_bytes())?;
    atomic_file::write(&dir.join("faults.json"), (json + "\n").as_bytes())?;
    atomic_file::write(&dir.join("faults.svg"), plot::to_svg(rows)?.as_bytes())?;
    Ok(())
}

/// One line of `faults.csv`: the columns in file order. Floats are written as Rust prints
/// them (`0`, `0.05`), the format the file has always had.
#[derive(Serialize)]
struct CsvRow<'a> {
    fault: &'a str,
    #[serde(serialize_with = "shortest")]
    level: f64,
    profile: &'a str,
    perturbation: &'static str,
    episodes: usize,
    #[serde(serialize_with = "shortest")]
    success_rate: f64,
    sim_faults: usize,
    steps: u64,
    ok: u64,
    firmware_safe: u64,
    harness_safe: u64,
    dropped_tx: u64,
    dropped_rx: u64,
    corrupted_tx: u64,
    corrupted_rx: u64,
    undetected_tx: u64,
    undetected_rx: u64,
    #[serde(serialize_with = "shortest")]
    detection_rate: f64,
    rx_rejected: u64,
    firmware_rejected: u64,
    firmware_gaps: u64,
    stale_rx: u64,
    nacks: u64,
    timeouts: u64,
    latency_p50_us: Option<u32>,
    latency_p99_us: Option<u32>,
}

impl<'a> From<&'a SweepRow> for CsvRow<'a> {
    fn from(r: &'a SweepRow) -> Self {
        let l = &r.link;
        CsvRow {
            fault: r.fault,
            level: r.level,
            profile: &r.profile.name,
            perturbation: r.perturbation.name(),
            episodes: r.episodes,
            success_rate: r.success_rate,
            sim_faults: r.sim_faults,
            steps: l.steps,
            ok: l.ok,
            firmware_safe: l.firmware_safe,
            harness_safe: l.harness_safe,
            dropped_tx: l.dropped_tx,
            dropped_rx: l.dropped_rx,
            corrupted_tx: l.corrupted_tx,
            corrupted_rx: l.corrupted_rx,
            undetected_tx: l.undetected_tx,
            undetected_rx: l.undetected_rx,
            detection_rate: r.detection_rate,
            rx_rejected: l.rx_rejected,
            firmware_rejected: r.firmware_rejected,
            firmware_gaps: r.firmware_gaps,
            stale_rx: l.stale_rx,
            nacks: l.nacks,
            timeouts: l.timeouts,
            latency_p50_us: r.latency_p50_us,
            latency_p99_us: r.latency_p99_us,
        }
    }
}

/// Rust's shortest round-trip `Display` of a float (the `csv` crate's own float format
/// would write `0.0` and `1.0`).
fn shortest<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(v)
}

/// `faults.csv` text: a header line, then one line per row.
///
/// # Errors
/// [`RunError::Render`] (not expected: every field is a number or a plain name).
pub fn to_csv(rows: &[SweepRow]) -> Result<String, RunError> {
    let render = |e: &dyn std::fmt::Display| RunError::Render {
        file: "faults.csv",
        reason: e.to_string(),
    };
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in rows {
        w.serialize(CsvRow::from(r)).map_err(|e| render(&e))?;
    }
    let mut text =
        String::from_utf8(w.into_inner().map_err(|e| render(&e))?).map_err(|e| render(&e))?;
    if rows.is_empty() {
        // The header comes from the row type, so it needs a row: render one, keep its header.
        let one = to_csv(&[SweepRow::default()])?;
        text = one.lines().next().unwrap_or_default().to_string() + "\n";
    }
    Ok(text)
}
