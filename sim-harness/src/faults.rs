//! Closed-loop runs over a [`PolicyLink`] with injected faults, and the fault sweep behind
//! `sim-harness faults` (`faults.csv` plus an SVG of success rate against fault level).
//!
//! Observation noise and added latency are applied here, around the link, so they work
//! for every controller; dropped and corrupted frames are applied inside framed links (see
//! [`crate::link`]). Every random draw comes from ChaCha8 seeded by the fault seed and the
//! episode seed, so a run is reproducible and independent of the thread count.

use std::collections::VecDeque;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use firmware::frame::Counters;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::env::{FetchEnv, RewardKind, Task};
use crate::error::SimError;
use crate::layout::{ACTION_GRIPPER, OBS_LEN, POLICY_ACTION_LEN, POLICY_INPUT_LEN};
use crate::link::{ControllerSpec, LinkError, LinkOptions, LinkStats, Outcome, PolicyLink};
use crate::rollout::{Controller, EpisodeResult, run_episode};
use crate::scene::Scene;
use crate::seeds::Stream;

/// Errors of closed-loop runs, parity and sweeps.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error("{path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Blob {
        path: PathBuf,
        source: policy_core::BlobError,
    },
    #[error("{0}")]
    Invalid(String),
}

/// Fault levels of one run; all zero means no faults.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Faults {
    /// Standard deviation of Gaussian noise added to the 25 observation floats (not the
    /// goal, which a rig knows exactly).
    pub noise_sigma: f64,
    /// Probability that a frame (either direction) is lost. Framed links only.
    pub drop_prob: f64,
    /// Probability that a frame (either direction) has bytes flipped. Framed links only.
    pub corrupt_prob: f64,
    /// Actions are applied this many control steps late; the first steps apply the safe
    /// action.
    pub latency_steps: usize,
}

impl Faults {
    /// Whether the faults need frames on a wire.
    pub fn needs_frames(&self) -> bool {
        self.drop_prob > 0.0 || self.corrupt_prob > 0.0
    }
}

/// What one episode's controller saw and did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Trace {
    /// Clean policy inputs, one per step (before noise).
    pub inputs: Vec<[f32; POLICY_INPUT_LEN]>,
    /// Actions the link returned (or the safe action substituted), before added latency.
    pub actions: Vec<[f32; POLICY_ACTION_LEN]>,
    /// Behaviour reported per step.
    pub behaviours: Vec<Option<u8>>,
    /// Steps whose action was the harness's safe action.
    pub harness_safe: usize,
}

/// One episode of a linked run.
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    pub result: EpisodeResult,
    pub trace: Trace,
}

/// A linked run: episodes in seed order, link counts summed over all links, firmware
/// counters summed over all firmwares that answered.
#[derive(Clone, Debug)]
pub struct Run {
    pub episodes: Vec<Episode>,
    pub link: LinkStats,
    pub firmware: Option<Counters>,
    /// What `exec:` peers logged on stderr.
    pub logs: Vec<String>,
}

impl Run {
    /// Share of successful episodes.
    pub fn success_rate(&self) -> f64 {
        let n = self.episodes.len().max(1);
        self.episodes.iter().filter(|e| e.result.success).count() as f64 / n as f64
    }

    /// Episodes ended by a simulator fault.
    pub fn sim_faults(&self) -> usize {
        self.episodes.iter().filter(|e| e.result.sim_fault).count()
    }
}

/// Box–Muller standard normal (keeps the dependency list short).
fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

pub use crate::seeds::episode_fault_seed;

/// A [`Controller`] over a link: noise before it, added latency after it, the safe action
/// whenever it gives none, and a [`Trace`].
pub struct LinkedController<'l> {
    link: Box<dyn PolicyLink + 'l>,
    faults: Faults,
    rng: ChaCha8Rng,
    queue: VecDeque<[f32; POLICY_ACTION_LEN]>,
    last_applied: [f32; POLICY_ACTION_LEN],
    trace: Trace,
    fault_seed: u64,
    error: Option<LinkError>,
}

impl<'l> LinkedController<'l> {
    pub fn new(link: Box<dyn PolicyLink + 'l>, faults: Faults) -> Self {
        LinkedController {
            link,
            faults,
            rng: ChaCha8Rng::seed_from_u64(0),
            queue: VecDeque::new(),
            last_applied: policy_core::SAFE_ACTION,
            trace: Trace::default(),
            fault_seed: 0,
            error: None,
        }
    }

    /// Sets the seed of the next episode's fault draws (call before each episode).
    pub fn set_fault_seed(&mut self, seed: u64) {
        self.fault_seed = seed;
    }

    /// The trace of the episode so far, leaving an empty one.
    pub fn take_trace(&mut self) -> Trace {
        std::mem::take(&mut self.trace)
    }

    /// A link failure from the last episode (reset handshake, dead peer).
    pub fn take_error(&mut self) -> Option<LinkError> {
        self.error.take()
    }

    /// The link.
    pub fn link_mut(&mut self) -> &mut dyn PolicyLink {
        &mut *self.link
    }

    fn safe(&self) -> [f32; POLICY_ACTION_LEN] {
        policy_core::safe_action(self.last_applied[ACTION_GRIPPER])
    }
}

impl Controller for LinkedController<'_> {
    fn reset(&mut self) {
        self.rng = ChaCha8Rng::seed_from_u64(Stream::ObservationNoise.of(self.fault_seed));
        self.queue.clear();
        self.last_applied = policy_core::SAFE_ACTION;
        self.trace = Trace::default();
        if let Err(e) = self.link.begin_episode(self.fault_seed) {
            self.error.get_or_insert(e);
        }
    }

    fn act(&mut self, input: &[f32; POLICY_INPUT_LEN]) -> [f32; POLICY_ACTION_LEN] {
        self.trace.inputs.push(*input);
        let mut noisy = *input;
        if self.faults.noise_sigma > 0.0 {
            for x in noisy.iter_mut().take(OBS_LEN) {
                *x += (self.faults.noise_sigma * standard_normal(&mut self.rng)) as f32;
            }
        }
        let reply = self.link.step(&noisy);
        if reply.outcome == Outcome::Down && self.error.is_none() {
            self.error = Some(LinkError::Down { log: String::new() });
        }
        let action = match reply.action {
            Some(a) => a,
            None => {
                self.trace.harness_safe += 1;
                self.safe()
            }
        };
        self.trace.actions.push(action);
        self.trace.behaviours.push(reply.behaviour);
        self.queue.push_back(action);
        let applied = if self.queue.len() > self.faults.latency_steps {
            self.queue.pop_front().unwrap_or_else(|| self.safe())
        } else {
            self.safe()
        };
        self.last_applied = applied;
        applied
    }
}

/// Everything a linked run needs besides the seeds.
pub struct RunConfig<'a> {
    pub scene: &'a Scene,
    pub task: Task,
    pub blob: &'a [u8],
    pub controller: &'a ControllerSpec,
    pub link: LinkOptions,
    pub faults: Faults,
    pub fault_seed: u64,
    pub threads: usize,
}

/// Runs one episode per seed over links opened from `cfg.controller` (one per thread; one
/// thread for serial devices). Results are in seed order.
///
/// # Errors
/// Opening a link, a link failure during an episode (a dead peer is an error, not a
/// fault), drops or corruption asked of `inproc`, or a simulator error.
pub fn run_linked(cfg: &RunConfig<'_>, seeds: &[u64]) -> Result<Run, RunError> {
    if cfg.faults.needs_frames() && !cfg.controller.is_framed() {
        return Err(RunError::Invalid(
            "dropped or corrupted frames need a framed controller (loopback, exec:, serial:)"
                .into(),
        ));
    }
    let link_opts = LinkOptions {
        drop_prob: cfg.faults.drop_prob,
        corrupt_prob: cfg.faults.corrupt_prob,
        ..cfg.link.clone()
    };
    let threads = if cfg.controller.parallel() {
        cfg.threads.clamp(1, seeds.len().max(1))
    } else {
        1
    };
    let chunk = seeds.len().div_ceil(threads).max(1);
    type Part = Result<(Vec<Episode>, LinkStats, Option<Counters>, String), RunError>;
    let parts: Vec<Part> = std::thread::scope(|s| {
        let handles: Vec<_> = seeds
            .chunks(chunk)
            .map(|part| {
                let link_opts = &link_opts;
                s.spawn(move || -> Part {
                    let mut env = FetchEnv::new(cfg.scene, cfg.task, RewardKind::Sparse)?;
                    let link = cfg.controller.connect(cfg.blob, link_opts)?;
                    let mut ctl = LinkedController::new(link, cfg.faults);
                    let mut episodes = Vec::with_capacity(part.len());
                    for &seed in part {
                        ctl.set_fault_seed(episode_fault_seed(cfg.fault_seed, seed));
                        let result = run_episode(&mut env, &mut ctl, seed)?;
                        if let Some(e) = ctl.take_error() {
                            let log = ctl.link_mut().close();
                            return Err(match e {
                                LinkError::Down { .. } => LinkError::Down {
                                    log: format_log(&log),
                                }
                                .into(),
                                e => e.into(),
                            });
                        }
                        episodes.push(Episode {
                            result,
                            trace: ctl.take_trace(),
                        });
                    }
                    let counters = ctl.link_mut().firmware_counters();
                    let stats = ctl.link_mut().stats().clone();
                    let log = ctl.link_mut().close();
                    Ok((episodes, stats, counters, log))
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(SimError::WorkerPanicked.into()))
            })
            .collect()
    });
    let mut run = Run {
        episodes: Vec::with_capacity(seeds.len()),
        link: LinkStats::default(),
        firmware: None,
        logs: Vec::new(),
    };
    for part in parts {
        let (episodes, stats, counters, log) = part?;
        run.episodes.extend(episodes);
        run.link.merge(&stats);
        if let Some(c) = counters {
            run.firmware = Some(add_counters(run.firmware.unwrap_or_default(), &c));
        }
        if !log.is_empty() {
            run.logs.push(log);
        }
    }
    Ok(run)
}

fn format_log(log: &str) -> String {
    if log.trim().is_empty() {
        String::new()
    } else {
        format!("; it logged:\n{}", log.trim_end())
    }
}

fn add_counters(mut a: Counters, b: &Counters) -> Counters {
    macro_rules! add {
        ($($f:ident),*) => { $( a.$f = a.$f.saturating_add(b.$f); )* };
    }
    add!(
        frames_rx,
        frames_ok,
        cobs_errors,
        crc_errors,
        non_canonical,
        version_errors,
        malformed,
        oversized,
        unexpected,
        gaps,
        frames_missed,
        stale,
        refused,
        steps,
        resets,
        encode_errors
    );
    a
}

/// The seeds of episodes `0..n` of a harness run ([`crate::seeds::harness_episode_seeds`]).
pub fn episode_seeds(seed: u64, n: usize) -> Vec<u64> {
    crate::seeds::harness_episode_seeds(seed, n)
}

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

/// One row of `faults.csv`.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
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
            let row = if faults == Faults::default() && baseline.is_some() {
                baseline.clone().map(|b| SweepRow {
                    fault: kind.name(),
                    level,
                    ..b
                })
            } else {
                None
            };
            let row = match row {
                Some(r) => r,
                None => {
                    let run = run_linked(
                        &RunConfig {
                            faults,
                            link: cfg.link.clone(),
                            ..*cfg
                        },
                        seeds,
                    )?;
                    let fw = run.firmware.unwrap_or_default();
                    let r = SweepRow {
                        fault: kind.name(),
                        level,
                        episodes: run.episodes.len(),
                        success_rate: run.success_rate(),
                        sim_faults: run.sim_faults(),
                        detection_rate: run.link.detection_rate(),
                        firmware_rejected: u64::from(fw.rejected()),
                        firmware_gaps: u64::from(fw.gaps),
                        latency_p50_us: run.link.latency_us(0.5),
                        latency_p99_us: run.link.latency_us(0.99),
                        link: run.link,
                    };
                    if faults == Faults::default() {
                        baseline = Some(r.clone());
                    }
                    r
                }
            };
            eprintln!(
                "sim-harness: {} = {:<6} success {:5.1} %  safe {}  undetected {}",
                row.fault,
                row.level,
                100.0 * row.success_rate,
                row.link.harness_safe + row.link.firmware_safe,
                row.link.undetected_tx + row.link.undetected_rx
            );
            rows.push(row);
        }
    }
    Ok(rows)
}

/// Column names of `faults.csv`.
pub const CSV_HEADER: &str = "fault,level,episodes,success_rate,sim_faults,steps,ok,firmware_safe,harness_safe,\
dropped_tx,dropped_rx,corrupted_tx,corrupted_rx,undetected_tx,undetected_rx,detection_rate,rx_rejected,\
firmware_rejected,firmware_gaps,stale_rx,nacks,timeouts,latency_p50_us,latency_p99_us";

/// `faults.csv` text.
pub fn to_csv(rows: &[SweepRow]) -> String {
    let mut s = String::from(CSV_HEADER);
    s.push('\n');
    let opt = |v: Option<u32>| v.map_or(String::new(), |v| v.to_string());
    for r in rows {
        let l = &r.link;
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.fault,
            r.level,
            r.episodes,
            r.success_rate,
            r.sim_faults,
            l.steps,
            l.ok,
            l.firmware_safe,
            l.harness_safe,
            l.dropped_tx,
            l.dropped_rx,
            l.corrupted_tx,
            l.corrupted_rx,
            l.undetected_tx,
            l.undetected_rx,
            r.detection_rate,
            l.rx_rejected,
            r.firmware_rejected,
            r.firmware_gaps,
            l.stale_rx,
            l.nacks,
            l.timeouts,
            opt(r.latency_p50_us),
            opt(r.latency_p99_us)
        );
    }
    s
}

/// A hand-written SVG: one panel per fault kind, success rate (0–100 %) against level.
pub fn to_svg(rows: &[SweepRow]) -> String {
    let (pw, ph, margin) = (300.0, 200.0, 50.0);
    let kinds: Vec<&'static str> = FaultKind::ALL.iter().map(|k| k.name()).collect();
    let (w, h) = (2.0 * (pw + margin) + margin, 2.0 * (ph + margin) + margin);
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" \
         font-family=\"sans-serif\" font-size=\"11\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
    );
    for (i, kind) in kinds.iter().enumerate() {
        let ox = margin + (i % 2) as f64 * (pw + margin);
        let oy = margin / 2.0 + (i / 2) as f64 * (ph + margin);
        let pts: Vec<(f64, f64)> = rows
            .iter()
            .filter(|r| r.fault == *kind)
            .map(|r| (r.level, r.success_rate))
            .collect();
        let xmax = pts.iter().map(|p| p.0).fold(0.0f64, f64::max).max(1e-9);
        let _ = writeln!(
            s,
            "<g transform=\"translate({ox},{oy})\"><text x=\"{}\" y=\"-6\" text-anchor=\"middle\" font-size=\"13\">success vs {kind}</text>\
             <rect width=\"{pw}\" height=\"{ph}\" fill=\"none\" stroke=\"#444\"/>",
            pw / 2.0
        );
        for t in [0.0, 0.25, 0.5, 0.75, 1.0] {
            let y = ph * (1.0 - t);
            let _ = writeln!(
                s,
                "<line x1=\"0\" x2=\"{pw}\" y1=\"{y}\" y2=\"{y}\" stroke=\"#ddd\"/><text x=\"-4\" y=\"{}\" text-anchor=\"end\">{:.0}%</text>",
                y + 4.0,
                t * 100.0
            );
        }
        for &(x, _) in &pts {
            let px = pw * x / xmax;
            let _ = writeln!(
                s,
                "<text x=\"{px}\" y=\"{}\" text-anchor=\"middle\">{x}</text>",
                ph + 14.0
            );
        }
        let path: Vec<String> = pts
            .iter()
            .map(|&(x, y)| format!("{:.1},{:.1}", pw * x / xmax, ph * (1.0 - y)))
            .collect();
        let _ = writeln!(
            s,
            "<polyline fill=\"none\" stroke=\"#1f77b4\" stroke-width=\"2\" points=\"{}\"/>",
            path.join(" ")
        );
        for &(x, y) in &pts {
            let _ = writeln!(
                s,
                "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"3\" fill=\"#1f77b4\"/>",
                pw * x / xmax,
                ph * (1.0 - y)
            );
        }
        let _ = writeln!(
            s,
            "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">{kind}</text></g>",
            pw / 2.0,
            ph + 30.0
        );
    }
    s.push_str("</svg>\n");
    s
}

/// Reads a blob file.
///
/// # Errors
/// [`RunError::Read`] or [`RunError::Blob`] (it is validated here so errors name the file).
pub fn read_blob(path: &Path) -> Result<Vec<u8>, RunError> {
    let bytes = std::fs::read(path).map_err(|source| RunError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    policy_core::Policy::from_blob(&bytes).map_err(|source| RunError::Blob {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(bytes)
}
