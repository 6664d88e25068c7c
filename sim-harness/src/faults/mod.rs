//! The fault sweep behind `sim-harness faults`: every level of every fault kind run by the
//! linked-run engine ([`crate::linked`]) on the same episode seeds, one [`SweepRow`] each.
//! Its files (`faults.csv`, `faults.json`, `faults.svg`) are written by [`report`] and
//! [`plot`].

use crate::error::RunError;
use crate::link::LinkStats;
use crate::linked::{Faults, RunConfig, run_linked};

pub mod plot;
pub mod report;

/// A fault type swept by `sim-harness faults`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FaultKind {
    Noise,
    Drop,
    Corrupt,
    Latency,
}

impl FaultKind {
    pub const ALL: [FaultKind; 4] = [
        FaultKind::Noise,
        FaultKind::Drop,
        FaultKind::Corrupt,
        FaultKind::Latency,
    ];

    /// The kind's column value in `faults.csv` (the [`Faults`] field it sets).
    pub fn name(self) -> &'static str {
        match self {
            FaultKind::Noise => "noise_sigma",
            FaultKind::Drop => "drop_prob",
            FaultKind::Corrupt => "corrupt_prob",
            FaultKind::Latency => "latency_steps",
        }
    }

    /// Faults with only this kind at `level`.
    pub fn at(self, level: f64) -> Faults {
        let mut f = Faults::default();
        match self {
            FaultKind::Noise => f.noise_sigma = level,
            FaultKind::Drop => f.drop_prob = level,
            FaultKind::Corrupt => f.corrupt_prob = level,
            FaultKind::Latency => f.latency_steps = level.max(0.0).round() as usize,
        }
        f
    }

    /// Default sweep levels.
    pub fn default_levels(self) -> Vec<f64> {
        match self {
            FaultKind::Noise => vec![0.0, 0.005, 0.01, 0.02, 0.05],
            FaultKind::Drop => vec![0.0, 0.01, 0.05, 0.1, 0.2],
            FaultKind::Corrupt => vec![0.0, 0.01, 0.05, 0.1, 0.2],
            FaultKind::Latency => vec![0.0, 1.0, 2.0, 3.0, 5.0],
        }
    }
}

/// One row of the sweep (`faults.json`; `faults.csv` flattens `link`).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct SweepRow {
    pub fault: &'static str,
    pub level: f64,
    pub episodes: usize,
    pub success_rate: f64,
    pub sim_faults: usize,
    pub link: LinkStats,
    pub detection_rate: f64,
    pub firmware_rejected: u64,
    pub firmware_gaps: u64,
    pub latency_p50_us: Option<u32>,
    pub latency_p99_us: Option<u32>,
}

/// Runs every level of every kind in `levels` on the same episode seeds. A zero level is
/// the fault-free baseline; it is run once and reported under every kind.
///
/// # Errors
/// As [`run_linked`].
pub fn sweep(
    cfg: &RunConfig<'_>,
    seeds: &[u64],
    levels: &[(FaultKind, Vec<f64>)],
) -> Result<Vec<SweepRow>, RunError> {
    let mut baseline: Option<SweepRow> = None;
    let mut rows = Vec::new();
    for (kind, levels) in levels {
        for &level in levels {
            let faults = kind.at(level);
            if faults.needs_frames() && !cfg.controller.is_framed() {
                eprintln!(
                    "sim-harness: skipping {} = {level}: needs a framed controller",
                    kind.name()
                );
                continue;
            }
            let row = match &baseline {
                Some(b) if faults == Faults::default() => b.clone(),
                _ => measure(cfg, seeds, faults)?,
            };
            if faults == Faults::default() {
                baseline.get_or_insert_with(|| row.clone());
            }
            let row = SweepRow {
                fault: kind.name(),
                level,
                ..row
            };
            log_row(&row);
            rows.push(row);
        }
    }
    Ok(rows)
}

/// One linked run at `faults`, summarised (`fault` and `level` left for the caller).
fn measure(cfg: &RunConfig<'_>, seeds: &[u64], faults: Faults) -> Result<SweepRow, RunError> {
    let run = run_linked(
        &RunConfig {
            faults,
            link: cfg.link.clone(),
            ..*cfg
        },
        seeds,
    )?;
    let fw = run.firmware.unwrap_or_default();
    Ok(SweepRow {
        fault: "",
        level: 0.0,
        episodes: run.episodes.len(),
        success_rate: run.success_rate(),
        sim_faults: run.sim_faults(),
        detection_rate: run.link.detection_rate(),
        firmware_rejected: u64::from(fw.rejected()),
        firmware_gaps: u64::from(fw.gaps),
        latency_p50_us: run.link.latency_us(0.5),
        latency_p99_us: run.link.latency_us(0.99),
        link: run.link,
    })
}

fn log_row(row: &SweepRow) {
    eprintln!(
        "sim-harness: {} = {:<6} success {:5.1} %  safe {}  undetected {}",
        row.fault,
        row.level,
        100.0 * row.success_rate,
        row.link.harness_safe + row.link.firmware_safe,
        row.link.undetected_tx + row.link.undetected_rx
    );
}
