//! The fault sweep behind `sim-harness faults`: every level of every fault kind run by the
//! linked-run engine ([`crate::linked`]) on the same episode seeds, one [`SweepRow`] each.
//! Its files (`faults.csv`, `faults.json`, `faults.svg`) are written by [`report`] and
//! [`plot`].
//!
//! Every level is a change to the run's condition profile or its link: sensor noise is a
//! multiple of the `realistic` profile's (per quantity, in physical units, with
//! finite-difference velocities; [`Profile::with_noise_scale`]), latency is the profile's
//! `delay_steps` (the observation is that many steps old; [`Profile::with_delay`]), and
//! dropped or corrupted frames are link faults on top of the profile.

use crate::conditions::{Perturbation, Profile};
use crate::error::RunError;
use crate::link::LinkStats;
use crate::linked::{Faults, RunConfig, run_linked};
use crate::rollout::Conditions;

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

    /// The kind's column value in `faults.csv`: what its level sets (`noise_scale`: the
    /// sensor noise as a multiple of `realistic`'s; `delay_steps`: the profile's latency).
    pub fn name(self) -> &'static str {
        match self {
            FaultKind::Noise => "noise_scale",
            FaultKind::Drop => "drop_prob",
            FaultKind::Corrupt => "corrupt_prob",
            FaultKind::Latency => "delay_steps",
        }
    }

    /// The profile and link faults of this kind at `level`, on top of `base`.
    pub fn at(self, level: f64, base: &Profile) -> (Profile, Faults) {
        let mut f = Faults::default();
        let profile = match self {
            FaultKind::Noise => base.with_noise_scale(level.max(0.0)),
            FaultKind::Latency => base.with_delay(level.max(0.0).round() as usize),
            FaultKind::Drop => {
                f.drop_prob = level;
                base.clone()
            }
            FaultKind::Corrupt => {
                f.corrupt_prob = level;
                base.clone()
            }
        };
        (profile, f)
    }

    /// Default sweep levels.
    pub fn default_levels(self) -> Vec<f64> {
        match self {
            FaultKind::Noise => vec![0.0, 0.5, 1.0, 1.5, 2.0],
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
    /// The condition profile this level ran under (the base profile with the level applied).
    pub profile: Profile,
    pub perturbation: Perturbation,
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

/// Runs every level of every kind in `levels` on the same episode seeds, each on top of
/// `cfg.conditions` (the base profile and perturbation). A level that leaves the base
/// unchanged (zero noise on an exact sensor, the base delay, no link faults) is the
/// baseline; it is run once and reported under every kind.
///
/// # Errors
/// As [`run_linked`].
pub fn sweep(
    cfg: &RunConfig<'_>,
    seeds: &[u64],
    levels: &[(FaultKind, Vec<f64>)],
) -> Result<Vec<SweepRow>, RunError> {
    let base = &cfg.conditions.profile;
    let mut baseline: Option<SweepRow> = None;
    let mut rows = Vec::new();
    for (kind, levels) in levels {
        for &level in levels {
            let (profile, faults) = kind.at(level, base);
            if faults.needs_frames() && !cfg.controller.is_framed() {
                eprintln!(
                    "sim-harness: skipping {} = {level}: needs a framed controller",
                    kind.name()
                );
                continue;
            }
            let is_base = faults == Faults::default() && profile.same_conditions(base);
            let row = match &baseline {
                Some(b) if is_base => b.clone(),
                _ => measure(cfg, seeds, profile, faults)?,
            };
            if is_base {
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

/// One linked run under `profile` with `faults`, summarised (`fault` and `level` left for
/// the caller).
fn measure(
    cfg: &RunConfig<'_>,
    seeds: &[u64],
    profile: Profile,
    faults: Faults,
) -> Result<SweepRow, RunError> {
    let perturbation = cfg.conditions.perturbation;
    let conditions = Conditions::new(profile.clone(), perturbation, cfg.scene.object());
    let run = run_linked(
        &RunConfig {
            faults,
            link: cfg.link.clone(),
            conditions: &conditions,
            ..*cfg
        },
        seeds,
    )?;
    let fw = run.firmware.unwrap_or_default();
    Ok(SweepRow {
        fault: "",
        level: 0.0,
        profile,
        perturbation,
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
        "sim-harness: {} = {:<6} ({}, {}) success {:5.1} %  safe {}  undetected {}",
        row.fault,
        row.level,
        row.profile.name,
        row.perturbation.name(),
        100.0 * row.success_rate,
        row.link.harness_safe + row.link.firmware_safe,
        row.link.undetected_tx + row.link.undetected_rx
    );
}
