//! `trainer robustness`: how blobs and the expert fare under the harness's condition
//! profiles and knocks, on the same episode seeds.
//!
//! For every profile (ideal, realistic, harsh) and perturbation (none, knock) it measures
//! the expert on the true state (the profile's world, seen exactly and at once), the expert
//! on the corrupted observation, the expert on the estimated observation (the corrupted
//! observation through [`sim_harness::estimator`], configured with the profile's sensor
//! noise and delay: the ceiling of a policy over that estimator), each blob as it ships (a deployed blob's arbiter deciding
//! every step), and a deployed blob on the paper's on-completion schedule
//! ([`OnCompletion`]). Two sweeps follow under nominal dynamics: success against sensor
//! noise (multiples of `realistic`'s, no delay) and against latency (no noise), for the
//! expert on the observation, the expert on the estimated observation and each blob. Episode `i` of every cell uses harness episode
//! seed `i` of `--seed` (the seeds of `sim-harness conditions`, `parity` and `faults`), and
//! every condition draw is seeded by the episode seed, so results do not depend on
//! `--threads`. Files: [`report`].

pub mod cli;
pub mod report;
pub mod schedule;

use std::collections::BTreeMap;
use std::path::PathBuf;

use policy_core::Policy;
use policy_core::arch::{Head, ModelKind};
use serde::Serialize;
use sim_harness::conditions::{Perturbation, Profile};
use sim_harness::estimator::{Estimated, EstimatorConfig, for_profile};
use sim_harness::rollout::{Conditions, EpisodeResult, PolicyController, Sequencing};
use sim_harness::seeds::harness_episode_seeds;
use sim_harness::{Object, Scene, Task};

pub use schedule::OnCompletion;

use crate::a3c::Schedule;
use crate::error::{Result, TrainError};
use crate::expert::{Expert, ExpertConfig, Input};
use crate::stats::wilson95;

/// Sensor-noise levels of the noise sweep, multiples of `realistic`'s.
pub const NOISE_LEVELS: [f64; 5] = [0.0, 0.5, 1.0, 1.5, 2.0];
/// Latency levels of the latency sweep, control steps.
pub const DELAY_LEVELS: [usize; 4] = [0, 1, 2, 3];

/// A blob under test, read and validated.
#[derive(Clone, Debug)]
pub struct BlobUnderTest {
    /// Its name in the tables (`--blob LABEL=PATH`, or the file stem).
    pub label: String,
    pub path: PathBuf,
    pub bytes: Vec<u8>,
}

/// What a report measures.
#[derive(Clone, Debug)]
pub struct RobustnessConfig {
    pub task: Task,
    pub object: Object,
    pub blobs: Vec<BlobUnderTest>,
    /// Episodes per cell (every cell uses the same seeds).
    pub episodes: usize,
    pub seed: u64,
    pub threads: usize,
    pub profiles: Vec<Profile>,
    pub perturbations: Vec<Perturbation>,
    pub noise_levels: Vec<f64>,
    pub delay_levels: Vec<usize>,
}

impl RobustnessConfig {
    /// The full report: all three profiles, with and without knocks, and both sweeps.
    pub fn new(task: Task, object: Object, blobs: Vec<BlobUnderTest>) -> RobustnessConfig {
        RobustnessConfig {
            task,
            object,
            blobs,
            episodes: 200,
            seed: 0,
            threads: 1,
            profiles: vec![Profile::ideal(), Profile::realistic(), Profile::harsh()],
            perturbations: vec![Perturbation::None, Perturbation::Knock],
            noise_levels: NOISE_LEVELS.to_vec(),
            delay_levels: DELAY_LEVELS.to_vec(),
        }
    }
}

/// Who drives the robot in one cell.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Subject {
    /// The expert acting on the true state (a privileged observer of the same world).
    ExpertTrueState,
    /// The expert acting on what the profile's sensor reports.
    ExpertObserved,
    /// The expert acting on the [`sim_harness::estimator::Estimator`]'s output for what the sensor reports (the
    /// estimator knows the profile's per-step noise and delay, not its calibration bias).
    ExpertEstimated,
    /// Blob number `blob`, on `schedule` (on-completion only for deployed blobs).
    Blob { blob: usize, schedule: Schedule },
    /// Deployed blob number `blob`, its arbiter deciding every step, behind the estimator
    /// (as [`Subject::ExpertEstimated`]; the blob is not retrained for it).
    BlobEstimated { blob: usize },
}

/// Success of one controller under one set of conditions.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Row {
    pub profile: String,
    pub perturbation: &'static str,
    pub controller: String,
    pub episodes: usize,
    pub successes: usize,
    pub success_rate: f64,
    pub ci95_low: f64,
    pub ci95_high: f64,
    pub sim_faults: usize,
}

/// One point of a sweep: `sweep` is `noise_scale` or `delay_steps`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SweepRow {
    pub sweep: &'static str,
    pub level: f64,
    pub controller: String,
    pub episodes: usize,
    pub successes: usize,
    pub success_rate: f64,
    pub ci95_low: f64,
    pub ci95_high: f64,
}

/// Everything a report measured.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Report {
    pub task: String,
    pub object: String,
    pub episodes: usize,
    pub seed: u64,
    /// (label, path, precision, kind) of every blob.
    pub blobs: Vec<[String; 4]>,
    pub profiles: Vec<Profile>,
    pub rows: Vec<Row>,
    pub sweeps: Vec<SweepRow>,
}

/// The episodes, scene and expert every cell shares, and the results measured so far.
struct Bench<'c> {
    config: &'c RobustnessConfig,
    scene: Scene,
    expert: Expert,
    seeds: Vec<u64>,
    /// Results by (profile name, perturbation, controller), so the sweeps' zero levels
    /// reuse the table's ideal cells.
    done: BTreeMap<(String, &'static str, String), Vec<EpisodeResult>>,
}

/// Runs the report's table and sweeps.
///
/// # Errors
/// A blob policy-core refuses, or a simulator error.
pub fn run(config: &RobustnessConfig) -> Result<Report> {
    let mut bench = Bench::new(config)?;
    let rows = bench.table()?;
    let sweeps = bench.sweeps()?;
    Ok(Report {
        task: config.task.name().into(),
        object: config.object.name().into(),
        episodes: config.episodes,
        seed: config.seed,
        blobs: config.blobs.iter().map(describe).collect(),
        profiles: config.profiles.clone(),
        rows,
        sweeps,
    })
}

fn policy(blob: &BlobUnderTest) -> Result<Policy<'_>> {
    Policy::from_blob(&blob.bytes).map_err(|e| TrainError::Blob {
        what: blob.path.display().to_string(),
        problem: e.to_string(),
    })
}

fn describe(b: &BlobUnderTest) -> [String; 4] {
    let (precision, kind) = match Policy::from_blob(&b.bytes) {
        Ok(p) => (format!("{:?}", p.precision()), p.kind().name().to_string()),
        Err(_) => (String::new(), String::new()),
    };
    [
        b.label.clone(),
        b.path.display().to_string(),
        precision,
        kind,
    ]
}

/// The episodes of one cell: `subject` under `profile` and `perturbation`, on the
/// configuration's seeds.
///
/// # Errors
/// As [`run`].
pub fn measure(
    config: &RobustnessConfig,
    subject: Subject,
    profile: &Profile,
    perturbation: Perturbation,
) -> Result<Vec<EpisodeResult>> {
    episodes(&Bench::new(config)?, subject, profile, perturbation)
}

impl<'c> Bench<'c> {
    fn new(config: &'c RobustnessConfig) -> Result<Bench<'c>> {
        for b in &config.blobs {
            policy(b)?;
        }
        let scene = Scene::load(config.object)?;
        let expert = Expert::new(
            config.object,
            scene.initial().height_offset,
            ExpertConfig::default(),
        );
        Ok(Bench {
            config,
            scene,
            expert,
            seeds: harness_episode_seeds(config.seed, config.episodes),
            done: BTreeMap::new(),
        })
    }
}

impl Bench<'_> {
    /// The table's subjects: both experts, then each blob as it ships and, for deployed
    /// blobs, on the on-completion schedule.
    fn table_subjects(&self) -> Vec<Subject> {
        let mut subjects = vec![
            Subject::ExpertTrueState,
            Subject::ExpertObserved,
            Subject::ExpertEstimated,
        ];
        for (i, b) in self.config.blobs.iter().enumerate() {
            subjects.push(Subject::Blob {
                blob: i,
                schedule: Schedule::EveryStep,
            });
            if policy(b).is_ok_and(|p| p.kind() == ModelKind::Deployed) {
                subjects.push(Subject::Blob {
                    blob: i,
                    schedule: Schedule::OnCompletion,
                });
                subjects.push(Subject::BlobEstimated { blob: i });
            }
        }
        subjects
    }

    /// The subject's name in the tables.
    pub fn label(&self, subject: Subject) -> String {
        match subject {
            Subject::ExpertTrueState => "expert, true state".into(),
            Subject::ExpertObserved => "expert, observation".into(),
            Subject::ExpertEstimated => "expert, estimated observation".into(),
            Subject::Blob { blob, schedule } => {
                let b = &self.config.blobs[blob];
                let how = match (policy(b).map(|p| p.kind()), schedule) {
                    (Ok(ModelKind::Deployed), Schedule::EveryStep) => "arbiter every step",
                    (Ok(ModelKind::Deployed), Schedule::OnCompletion) => "on-completion",
                    (Ok(ModelKind::EndToEnd), _) => "end-to-end",
                    _ => "heads, expert-sequenced",
                };
                format!("{}, {how}", b.label)
            }
            Subject::BlobEstimated { blob } => {
                format!(
                    "{}, arbiter every step, estimated observation",
                    self.config.blobs[blob].label
                )
            }
        }
    }

    fn table(&mut self) -> Result<Vec<Row>> {
        let mut rows = Vec::new();
        let config = self.config;
        for profile in &config.profiles {
            for &perturbation in &config.perturbations {
                for subject in self.table_subjects() {
                    let results = self.measure(subject, profile, perturbation)?;
                    let row = row(profile, perturbation, self.label(subject), &results);
                    eprintln!(
                        "robustness: {:10} {:5} {:40} {:5.1} % ({}/{})",
                        row.profile,
                        row.perturbation,
                        row.controller,
                        100.0 * row.success_rate,
                        row.successes,
                        row.episodes
                    );
                    rows.push(row);
                }
            }
        }
        Ok(rows)
    }

    fn sweeps(&mut self) -> Result<Vec<SweepRow>> {
        let ideal = Profile::ideal();
        let mut subjects = vec![Subject::ExpertObserved, Subject::ExpertEstimated];
        for (blob, b) in self.config.blobs.iter().enumerate() {
            subjects.push(Subject::Blob {
                blob,
                schedule: Schedule::EveryStep,
            });
            if policy(b).is_ok_and(|p| p.kind() == ModelKind::Deployed) {
                subjects.push(Subject::BlobEstimated { blob });
            }
        }
        let mut points: Vec<(&'static str, f64, Profile)> = Vec::new();
        for &k in &self.config.noise_levels {
            points.push(("noise_scale", k, ideal.with_noise_scale(k)));
        }
        for &n in &self.config.delay_levels {
            points.push(("delay_steps", n as f64, ideal.with_delay(n)));
        }
        let mut rows = Vec::new();
        for (sweep, level, profile) in points {
            for &subject in &subjects {
                let results = self.measure(subject, &profile, Perturbation::None)?;
                let r = row(&profile, Perturbation::None, self.label(subject), &results);
                eprintln!(
                    "robustness: {sweep} {level:<4} {:40} {:5.1} %",
                    r.controller,
                    100.0 * r.success_rate
                );
                rows.push(SweepRow {
                    sweep,
                    level,
                    controller: r.controller,
                    episodes: r.episodes,
                    successes: r.successes,
                    success_rate: r.success_rate,
                    ci95_low: r.ci95_low,
                    ci95_high: r.ci95_high,
                });
            }
        }
        Ok(rows)
    }

    /// The subject's episodes under `profile` and `perturbation` (measured once).
    fn measure(
        &mut self,
        subject: Subject,
        profile: &Profile,
        perturbation: Perturbation,
    ) -> Result<Vec<EpisodeResult>> {
        let key = (
            profile.name.clone(),
            perturbation.name(),
            self.label(subject),
        );
        if let Some(r) = self.done.get(&key) {
            return Ok(r.clone());
        }
        let results = episodes(self, subject, profile, perturbation)?;
        self.done.insert(key, results.clone());
        Ok(results)
    }
}

/// Runs `subject` on the bench's seeds under `profile` and `perturbation`.
fn episodes(
    bench: &Bench<'_>,
    subject: Subject,
    profile: &Profile,
    perturbation: Perturbation,
) -> Result<Vec<EpisodeResult>> {
    let c = bench.config;
    // The expert teaches as it would train under this perturbation (knocks: with transit
    // clearance), so its columns are the teacher's.
    let expert = Expert {
        config: ExpertConfig::teaching(perturbation),
        ..bench.expert
    };
    let observed = Conditions::new(profile.clone(), perturbation, c.object);
    let by_expert = move || move |x: &Input| expert.act(x);
    match subject {
        Subject::ExpertTrueState => {
            let truth = Conditions::new(profile.true_state(), perturbation, c.object);
            run_with(bench, &truth, by_expert)
        }
        Subject::ExpertObserved => run_with(bench, &observed, by_expert),
        Subject::ExpertEstimated => {
            let estimator = estimator_for(c, profile);
            run_with(bench, &observed, || Estimated::new(estimator, by_expert()))
        }
        Subject::BlobEstimated { blob } => {
            let p = policy(&c.blobs[blob])?;
            let estimator = estimator_for(c, profile);
            run_with(bench, &observed, || {
                Estimated::new(estimator, PolicyController::new(p, Sequencing::Arbiter))
            })
        }
        Subject::Blob { blob, schedule } => {
            let p = policy(&c.blobs[blob])?;
            let phase = move |x: &Input| expert.phase(x).head();
            let with =
                |s: Sequencing<'_>| run_with(bench, &observed, || PolicyController::new(p, s));
            match (p.kind(), schedule) {
                (ModelKind::Deployed, Schedule::OnCompletion) => {
                    run_with(bench, &observed, || OnCompletion::new(p, expert))
                }
                (ModelKind::Deployed, Schedule::EveryStep) => with(Sequencing::Arbiter),
                (ModelKind::EndToEnd, _) => with(Sequencing::Head(Head::EndToEnd)),
                (ModelKind::Behaviours, _) => with(Sequencing::Selector(&phase)),
            }
        }
    }
}

/// The estimator for `profile` on the bench's task and object.
fn estimator_for(c: &RobustnessConfig, profile: &Profile) -> EstimatorConfig {
    for_profile(profile, c.object.yaw_period(), c.task == Task::Rotated)
}

/// The bench's episodes under `conditions`, one controller per thread from `make`.
fn run_with<C, F>(bench: &Bench<'_>, conditions: &Conditions, make: F) -> Result<Vec<EpisodeResult>>
where
    C: sim_harness::rollout::Controller,
    F: Fn() -> C + Sync,
{
    let c = bench.config;
    Ok(sim_harness::rollout::run_episodes_in(
        &bench.scene,
        c.task,
        &bench.seeds,
        c.threads,
        make,
        conditions,
    )?)
}

fn row(
    profile: &Profile,
    perturbation: Perturbation,
    controller: String,
    results: &[EpisodeResult],
) -> Row {
    let n = results.len();
    let ok = results.iter().filter(|r| r.success).count();
    let [lo, hi] = wilson95(ok, n);
    Row {
        profile: profile.name.clone(),
        perturbation: perturbation.name(),
        controller,
        episodes: n,
        successes: ok,
        success_rate: if n == 0 { 0.0 } else { ok as f64 / n as f64 },
        ci95_low: lo,
        ci95_high: hi,
        sim_faults: results.iter().filter(|r| r.sim_fault).count(),
    }
}
