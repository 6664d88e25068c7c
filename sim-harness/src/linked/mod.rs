//! The linked-run engine: closed-loop episodes whose actions come over a
//! [`PolicyLink`](crate::link::PolicyLink), one link per thread, under a condition profile
//! and with optional link faults. Parity runs it without link faults; fault sweeps
//! ([`crate::faults`]) run it once per fault level.
//!
//! What the policy sees and how the world behaves (sensor noise, delay, dynamics, knocks)
//! come from [`Conditions`], the same model every other command uses, applied around the
//! link by [`crate::rollout::run_episode_in`]; dropped and corrupted frames are applied
//! inside framed links (see [`crate::link`]). Condition draws are seeded by the episode
//! seed, link faults by the fault seed and the episode seed ([`crate::seeds`]), so a run is
//! reproducible and independent of the thread count.

use std::path::Path;

use firmware::frame::Counters;

use crate::env::{FetchEnv, RewardKind, Task};
use crate::error::{RunError, SimError};
use crate::layout::{POLICY_ACTION_LEN, POLICY_INPUT_LEN};
use crate::link::{ControllerSpec, LinkError, LinkOptions, LinkStats};
use crate::rollout::{Conditions, EpisodeResult, run_episode_in};
use crate::scene::Scene;
use crate::seeds::episode_fault_seed;

mod controller;

pub use controller::LinkedController;

/// Link fault levels of one run; all zero means no faults. Sensor noise and latency are
/// not link faults: they belong to the run's [`Conditions`] (a profile's `sensor` and
/// `delay_steps`), so every command shares one noise model.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Faults {
    /// Probability that a frame (either direction) is lost. Framed links only.
    pub drop_prob: f64,
    /// Probability that a frame (either direction) has bytes flipped. Framed links only.
    pub corrupt_prob: f64,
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
    /// Policy inputs as the controller received them, one per step (what the profile's
    /// sensor reported; the true state's under `ideal`).
    pub inputs: Vec<[f32; POLICY_INPUT_LEN]>,
    /// Actions the link returned (or the safe action substituted).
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

/// Everything a linked run needs besides the seeds.
pub struct RunConfig<'a> {
    pub scene: &'a Scene,
    pub task: Task,
    pub blob: &'a [u8],
    pub controller: &'a ControllerSpec,
    pub link: LinkOptions,
    /// What the policy sees and how the world behaves ([`Conditions::ideal`]: the plain
    /// simulator, bit for bit).
    pub conditions: &'a Conditions,
    pub faults: Faults,
    pub fault_seed: u64,
    pub threads: usize,
}

/// What one thread's link produced.
struct Part {
    episodes: Vec<Episode>,
    stats: LinkStats,
    counters: Option<Counters>,
    log: String,
}

/// Runs one episode per seed over links opened from `cfg.controller` (one per thread; one
/// thread for serial devices). Results are in seed order.
///
/// # Errors
/// Opening a link, a link failure during an episode (a dead peer is an error, not a
/// fault), [`RunError::FaultsNeedFramedController`] for drops or corruption asked of
/// `inproc`, or a simulator error.
pub fn run_linked(cfg: &RunConfig<'_>, seeds: &[u64]) -> Result<Run, RunError> {
    if cfg.faults.needs_frames() && !cfg.controller.is_framed() {
        return Err(RunError::FaultsNeedFramedController {
            controller: cfg.controller.clone(),
        });
    }
    let link_opts = LinkOptions {
        drop_prob: cfg.faults.drop_prob,
        corrupt_prob: cfg.faults.corrupt_prob,
        ..cfg.link.clone()
    };
    let parts = in_chunks(seeds, link_threads(cfg.controller, cfg.threads), |part| {
        run_part(cfg, &link_opts, part)
    })?;
    let mut run = Run {
        episodes: Vec::with_capacity(seeds.len()),
        link: LinkStats::default(),
        firmware: None,
        logs: Vec::new(),
    };
    for part in parts {
        run.episodes.extend(part.episodes);
        run.link.merge(&part.stats);
        if let Some(c) = part.counters {
            run.firmware.get_or_insert_default().merge(&c);
        }
        if !part.log.is_empty() {
            run.logs.push(part.log);
        }
    }
    Ok(run)
}

/// One thread's episodes over its own environment and link.
fn run_part(cfg: &RunConfig<'_>, link_opts: &LinkOptions, seeds: &[u64]) -> Result<Part, RunError> {
    let mut env = FetchEnv::new(cfg.scene, cfg.task, RewardKind::Sparse)?;
    let link = cfg.controller.connect(cfg.blob, link_opts)?;
    let mut ctl = LinkedController::new(link);
    let mut conditions = cfg.conditions.clone();
    let mut episodes = Vec::with_capacity(seeds.len());
    for &seed in seeds {
        ctl.set_fault_seed(episode_fault_seed(cfg.fault_seed, seed));
        let result = run_episode_in(&mut env, &mut ctl, seed, &mut conditions)?;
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
    let link = ctl.link_mut();
    let counters = link.firmware_counters();
    let stats = link.stats().clone();
    let log = link.close();
    Ok(Part {
        episodes,
        stats,
        counters,
        log,
    })
}

fn format_log(log: &str) -> String {
    if log.trim().is_empty() {
        String::new()
    } else {
        format!("; it logged:\n{}", log.trim_end())
    }
}

/// How many links of `controller` may run at once when `threads` are asked for.
pub(crate) fn link_threads(controller: &ControllerSpec, threads: usize) -> usize {
    if controller.parallel() { threads } else { 1 }
}

/// Runs `work` on `items` split into at most `threads` contiguous chunks, one scoped
/// thread per chunk. Results are in item order; the first failing chunk's error wins.
pub(crate) fn in_chunks<T: Sync, R: Send>(
    items: &[T],
    threads: usize,
    work: impl Fn(&[T]) -> Result<R, RunError> + Sync,
) -> Result<Vec<R>, RunError> {
    let threads = threads.clamp(1, items.len().max(1));
    let chunk = items.len().div_ceil(threads).max(1);
    let work = &work;
    let parts: Vec<Result<R, RunError>> = std::thread::scope(|s| {
        let handles: Vec<_> = items
            .chunks(chunk)
            .map(|part| s.spawn(move || work(part)))
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(SimError::WorkerPanicked.into()))
            })
            .collect()
    });
    parts.into_iter().collect()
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
