//! Headless rendering of rollouts to a GIF, an MP4 or a directory of PNG frames.
//!
//! Each episode runs exactly as an evaluation runs it, recorded ([`record`]), and is then
//! replayed from the same initial conditions with one frame per control step (25 Hz) from
//! a fixed camera ([`view`]), with an overlay ([`overlay`]): episode, step, the active
//! behaviour with the arbiter's probability, and success. A title card opens every episode
//! and its verdict (a green or red border) closes it. Nothing is written until every frame
//! is encoded ([`encode`]).

pub mod cli;
pub mod encode;
pub mod font;
pub mod overlay;
pub mod record;
pub mod view;

use std::path::{Path, PathBuf};
use std::time::Instant;

use policy_core::Policy;

use crate::env::{FetchEnv, RewardKind, Task};
use crate::error::SimError;
use crate::layout::{POLICY_ACTION_LEN, POLICY_INPUT_LEN};
use crate::rollout::{Conditions, EpisodeResult, PolicyController, Sequencing};
use crate::scene::Scene;
use overlay::{Canvas, Status};
use record::{Decision, Narrated, RecordedEpisode};
pub use view::View;

/// Frames of the title card before each episode, and of the verdict after it (0.48 s each).
pub const TITLE_FRAMES: usize = 12;
pub const VERDICT_FRAMES: usize = 12;

/// Episodes `trainer eval --render` shows.
pub const EVAL_RENDER_EPISODES: usize = 3;

/// Frames an episode of `steps` control steps takes: title, reset state, one per step,
/// verdict.
pub const fn frames_per_episode(steps: usize) -> usize {
    TITLE_FRAMES + steps + 1 + VERDICT_FRAMES
}

/// Why rendering failed.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error(
        "offscreen rendering is unavailable: {0}\nIt needs EGL and Mesa's software renderer: \
         run `cargo xtask setup` (as root it installs them), or `sudo apt-get install -y \
         libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1`"
    )]
    Unavailable(String),
    #[error("MuJoCo's renderer failed: {0}")]
    Gl(String),
    #[error(
        "MP4 output needs an `ffmpeg` binary on PATH and none was found; write a .gif or a \
         PNG directory instead, or install ffmpeg"
    )]
    FfmpegMissing,
    #[error("{0} exists and is not an empty directory; PNG frames go to a new directory")]
    OutputExists(PathBuf),
    #[error("encoding {path} failed: {reason}")]
    Encode { path: PathBuf, reason: String },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the replay of episode seed {seed} left the recorded rollout at step {step}")]
    ReplayDiverged { seed: u64, step: usize },
    /// The frame size is outside what the offscreen buffer holds.
    #[error(
        "frame size {width}x{height}: each side must be 1..={max_width} x 1..={max_height} (the \
         Fetch model's offscreen buffer)",
        max_width = view::MAX_WIDTH,
        max_height = view::MAX_HEIGHT
    )]
    FrameSize { width: usize, height: usize },
    /// A GIF stores each side in 16 bits.
    #[error(
        "{width}x{height} is too large for a GIF (each side at most {max}); write an MP4 or \
         PNG frames instead",
        max = u16::MAX
    )]
    GifTooLarge { width: usize, height: usize },
    /// The output path ends in no file name (`/`, `..`), so no directory of PNG frames can
    /// be named after it.
    #[error("{0} names no directory; give a new directory for the PNG frames (or F.gif, F.mp4)")]
    NoDirectoryName(PathBuf),
    /// The list of episode seeds is empty.
    #[error("no episodes to render: the list of episode seeds is empty; ask for at least one")]
    NoEpisodes,
    /// A command-line option needed here was not given.
    #[error("{option} is missing: rendering needs --blob and --out (only --check needs neither)")]
    MissingOption { option: &'static str },
    /// The file given as the policy blob is not one.
    #[error("{path} is not a policy blob: {source}")]
    BadBlob {
        path: PathBuf,
        source: policy_core::BlobError,
    },
    /// The policy blob handed over in memory is not one.
    #[error("the policy blob is invalid: {0}")]
    BadBlobBytes(policy_core::BlobError),
    /// A blob of behaviours without an arbiter: only the trainer's expert can sequence them.
    #[error(
        "{path} holds behaviours without an arbiter; they need the expert's phase logic: \
         `trainer eval --blob {path} --sequencing expert --render F.gif`"
    )]
    BehavioursNeedExpert { path: PathBuf },
    /// `--profile` or `--perturb` names no known profile or perturbation.
    #[error(transparent)]
    Conditions(#[from] crate::conditions::ConditionArgsError),
    #[error(transparent)]
    Sim(#[from] SimError),
}

/// Frame size and labels of a rendering.
#[derive(Clone, Debug)]
pub struct RenderOptions {
    pub width: usize,
    pub height: usize,
    /// Shown on every title card (for example the blob's file name).
    pub title: String,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            width: view::MAX_WIDTH,
            height: view::MAX_HEIGHT,
            title: String::new(),
        }
    }
}

/// What a rendering did.
#[derive(Debug)]
pub struct RenderReport {
    pub episodes: Vec<RecordedEpisode>,
    pub frames: usize,
    /// Seconds in MuJoCo's renderer (scene update, draw, read-back), over all frames.
    pub render_s: f64,
    /// Seconds drawing overlays and encoding, over all frames.
    pub encode_s: f64,
}

/// A [`PolicyController`] that also names the head an outside rule or a fixed head picked.
pub struct Sequenced<'a> {
    controller: PolicyController<'a>,
    sequencing: Sequencing<'a>,
}

impl<'a> Sequenced<'a> {
    pub fn new(policy: Policy<'a>, sequencing: Sequencing<'a>) -> Sequenced<'a> {
        Sequenced {
            controller: PolicyController::new(policy, sequencing),
            sequencing,
        }
    }
}

impl Narrated for Sequenced<'_> {
    fn reset(&mut self) {
        Narrated::reset(&mut self.controller);
    }

    fn decide(&mut self, input: &[f32; POLICY_INPUT_LEN]) -> ([f32; POLICY_ACTION_LEN], Decision) {
        let (action, mut decision) = self.controller.decide(input);
        if decision.behaviour.is_none() {
            decision.behaviour = match self.sequencing {
                Sequencing::Arbiter => None,
                Sequencing::Head(head) => Some(head.name()),
                Sequencing::Selector(select) => Some(select(input).name()),
            };
        }
        (action, decision)
    }
}

/// Records one episode per seed with `controller`, then renders them in order to `out`
/// (`.gif`, `.mp4`, or a directory of PNG frames).
///
/// # Errors
/// [`RenderError::Unavailable`] when offscreen rendering does not work here (checked in a
/// child process before anything else), an invalid size or output, an encoder or I/O
/// error; `out` is left untouched on any error.
pub fn render_episodes<N: Narrated + ?Sized>(
    scene: &Scene,
    task: Task,
    seeds: &[u64],
    controller: &mut N,
    out: &Path,
    options: &RenderOptions,
) -> Result<RenderReport, RenderError> {
    let ideal = Conditions::ideal(scene.object());
    render_episodes_in(scene, task, seeds, controller, out, options, &ideal)
}

/// [`render_episodes`] under `conditions`: each episode is recorded as
/// [`crate::rollout::run_episode_in`] runs it (the controller sees the sensor's report) and
/// replayed under the same conditions; the frames show the true state.
///
/// # Errors
/// As [`render_episodes`].
pub fn render_episodes_in<N: Narrated + ?Sized>(
    scene: &Scene,
    task: Task,
    seeds: &[u64],
    controller: &mut N,
    out: &Path,
    options: &RenderOptions,
    conditions: &Conditions,
) -> Result<RenderReport, RenderError> {
    if seeds.is_empty() {
        return Err(RenderError::NoEpisodes);
    }
    let view = View::new(scene, options.width, options.height)?;
    let sink = encode::open(out, options.width, options.height)?;
    let mut env = FetchEnv::new(scene, task, RewardKind::Sparse)?;
    let mut recording = conditions.clone();
    let episodes = seeds
        .iter()
        .map(|&seed| record::record_episode_in(&mut env, controller, seed, &mut recording))
        .collect::<Result<Vec<_>, _>>()?;
    let mut film = Film {
        conditions,
        view,
        sink,
        options,
        frame: vec![0u8; 3 * options.width * options.height],
        frames: 0,
        render_s: 0.0,
        encode_s: 0.0,
    };
    for (i, episode) in episodes.iter().enumerate() {
        film.episode(&mut env, (i, episodes.len()), episode)?;
    }
    let t = Instant::now();
    film.sink.finish()?;
    Ok(RenderReport {
        episodes,
        frames: film.frames,
        render_s: film.render_s,
        encode_s: film.encode_s + t.elapsed().as_secs_f64(),
    })
}

/// The renderer, the sink and the frame being drawn, with their timings.
struct Film<'o> {
    conditions: &'o Conditions,
    view: View,
    sink: Box<dyn encode::FrameSink>,
    options: &'o RenderOptions,
    frame: Vec<u8>,
    frames: usize,
    render_s: f64,
    encode_s: f64,
}

impl Film<'_> {
    fn canvas<'f>(&self, rgb: &'f mut [u8]) -> Canvas<'f> {
        Canvas {
            rgb,
            width: self.options.width,
            height: self.options.height,
        }
    }

    /// Encodes `rgb` `times` times.
    fn push(&mut self, rgb: &[u8], times: usize) -> Result<(), RenderError> {
        let t = Instant::now();
        for _ in 0..times {
            self.sink.push(rgb)?;
        }
        self.encode_s += t.elapsed().as_secs_f64();
        self.frames += times;
        Ok(())
    }

    /// Replays `episode` (number `i.0` of `i.1`): title card, one frame per state, verdict.
    fn episode(
        &mut self,
        env: &mut FetchEnv,
        (i, n): (usize, usize),
        episode: &RecordedEpisode,
    ) -> Result<(), RenderError> {
        let steps = episode.actions.len();
        let conditions = self.conditions;
        let success = record::replay_episode(env, episode, conditions, |env, k, observation| {
            let t = Instant::now();
            let mut frame = std::mem::take(&mut self.frame);
            frame.copy_from_slice(self.view.frame(env)?);
            self.render_s += t.elapsed().as_secs_f64();
            if k == 0 {
                let mut card = frame.clone();
                let lines = title_lines(i, n, episode, &self.options.title);
                overlay::title_card(&mut self.canvas(&mut card), &lines);
                if i == 0 {
                    self.sink.learn_palette(&[&frame, &card]);
                }
                self.push(&card, TITLE_FRAMES)?;
            }
            let decision = episode.decisions.get(k.min(steps.saturating_sub(1)));
            let status = Status {
                episode: (i + 1, n),
                step: (k, env.episode_steps()),
                behaviour: decision.and_then(|d| d.behaviour.map(|b| (b, d.probability))),
                success: observation.goal_distance() < crate::env::DISTANCE_THRESHOLD,
            };
            overlay::status_bar(&mut self.canvas(&mut frame), &status);
            self.push(&frame, 1)?;
            if k == steps {
                overlay::verdict(&mut self.canvas(&mut frame), episode.result.success);
                self.push(&frame, VERDICT_FRAMES)?;
            }
            self.frame = frame;
            Ok(())
        })?;
        if success != episode.result.success {
            return Err(RenderError::ReplayDiverged {
                seed: episode.result.seed,
                step: steps,
            });
        }
        Ok(())
    }
}

fn title_lines(i: usize, n: usize, episode: &RecordedEpisode, title: &str) -> Vec<String> {
    let mut lines = vec![format!("EPISODE {} / {n}", i + 1)];
    if !title.is_empty() {
        lines.push(title.to_string());
    }
    lines.push(format!("SEED {}", episode.result.seed));
    lines
}

/// The episodes of an evaluation worth watching: failures first, then successes, at most
/// `n`, each group in evaluation order.
pub fn failures_first(results: &[EpisodeResult], n: usize) -> Vec<u64> {
    let failed = results.iter().filter(|r| !r.success);
    let succeeded = results.iter().filter(|r| r.success);
    failed.chain(succeeded).take(n).map(|r| r.seed).collect()
}

/// Renders up to `n` episodes of an evaluation of `blob` (failures first) to `out`; the
/// trainer's `eval --render` calls this with the evaluation's results.
///
/// # Errors
/// As [`render_episodes`], and [`RenderError::BadBlobBytes`] for an invalid blob.
#[allow(clippy::too_many_arguments)]
pub fn render_evaluation(
    scene: &Scene,
    task: Task,
    blob: &[u8],
    sequencing: Sequencing,
    results: &[EpisodeResult],
    n: usize,
    out: &Path,
    options: &RenderOptions,
) -> Result<RenderReport, RenderError> {
    let policy = Policy::from_blob(blob).map_err(RenderError::BadBlobBytes)?;
    let mut controller = Sequenced::new(policy, sequencing);
    let seeds = failures_first(results, n);
    let report = render_episodes(scene, task, &seeds, &mut controller, out, options)?;
    for (episode, seed) in report.episodes.iter().zip(&seeds) {
        let original = results.iter().find(|r| r.seed == *seed);
        if original != Some(&episode.result) {
            return Err(RenderError::ReplayDiverged {
                seed: *seed,
                step: 0,
            });
        }
    }
    Ok(report)
}

impl RenderReport {
    /// One line for the terminal.
    pub fn summary(&self, out: &Path, options: &RenderOptions) -> String {
        let ok = self.episodes.iter().filter(|e| e.result.success).count();
        let per = |s: f64| 1e3 * s / self.frames.max(1) as f64;
        format!(
            "render: {} episodes ({ok} successes), {} frames {}x{}, {:.1} ms rendering + {:.1} ms \
             overlay and encoding per frame; wrote {}",
            self.episodes.len(),
            self.frames,
            options.width,
            options.height,
            per(self.render_s),
            per(self.encode_s),
            out.display()
        )
    }
}
