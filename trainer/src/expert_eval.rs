//! Evaluating the expert: success rate, Wilson interval, and success by block-yaw bin.

use serde::Serialize;
use sim_harness::rollout::{self, EpisodeResult};
use sim_harness::{Object, Scene, SimError, Task};

use crate::evaluate::EvalReport;
use crate::expert::{Expert, ExpertConfig};
use sim_harness::seeds::episode_seed;

/// Number of bins of block misalignment reported.
pub const YAW_BINS: usize = 6;

/// `trainer expert` output (field names fixed by the issue).
#[derive(Clone, Debug, Serialize)]
pub struct ExpertReport {
    pub task: String,
    pub object: String,
    /// Whether the expert turned the gripper to the block's yaw.
    pub yaw_alignment: bool,
    /// Episodes, success at the final step, its Wilson 95 % interval, simulator faults.
    #[serde(flatten)]
    pub outcome: EvalReport,
    /// Mean first step at which a successful episode reached the goal.
    pub mean_steps_to_success: Option<f64>,
    /// Success by the block's initial misalignment with the gripper, folded by the block's
    /// symmetry into [0, period/2] degrees.
    pub by_yaw_bin: Vec<YawBin>,
}

#[derive(Clone, Debug, Serialize)]
pub struct YawBin {
    pub misalignment_deg: [f64; 2],
    pub episodes: usize,
    pub success_rate: f64,
}

/// Runs the composed expert on `episodes` episodes seeded from `seed`.
///
/// # Errors
/// A simulator error (missing assets, a worker panic).
pub fn evaluate_expert(
    task: Task,
    object: Object,
    episodes: usize,
    seed: u64,
    threads: usize,
    align_yaw: bool,
) -> Result<ExpertReport, SimError> {
    let scene = Scene::load(object)?;
    let config = ExpertConfig {
        align_yaw_enabled: align_yaw,
        ..ExpertConfig::default()
    };
    let expert = Expert::new(object, scene.initial().height_offset, config);
    let seeds: Vec<u64> = (0..episodes as u64)
        .map(|i| episode_seed(seed, i))
        .collect();
    let results = rollout::run_episodes(&scene, task, &seeds, threads, || {
        move |input: &[f32; 28]| expert.act(input)
    })?;
    Ok(report(task, object, align_yaw, &results))
}

/// Summarises episode results, with success by block-misalignment bin.
pub fn report(
    task: Task,
    object: Object,
    align_yaw: bool,
    results: &[EpisodeResult],
) -> ExpertReport {
    let steps: Vec<f64> = results
        .iter()
        .filter(|r| r.success)
        .filter_map(|r| r.first_success_step)
        .map(|s| s as f64)
        .collect();
    let period = object.yaw_period();
    let width = period / 2.0 / YAW_BINS as f64;
    let mut bins = [(0usize, 0usize); YAW_BINS];
    for r in results {
        let folded = r.initial.object_yaw.rem_euclid(period);
        let misalignment = folded.min(period - folded);
        let bin = ((misalignment / width) as usize).min(YAW_BINS - 1);
        bins[bin].0 += 1;
        bins[bin].1 += usize::from(r.success);
    }
    ExpertReport {
        task: task.name().into(),
        object: object.name().into(),
        yaw_alignment: align_yaw,
        outcome: EvalReport::from_results(results),
        mean_steps_to_success: (!steps.is_empty())
            .then(|| steps.iter().sum::<f64>() / steps.len() as f64),
        by_yaw_bin: bins
            .iter()
            .enumerate()
            .map(|(i, &(count, ok))| YawBin {
                misalignment_deg: [
                    (i as f64 * width).to_degrees(),
                    ((i + 1) as f64 * width).to_degrees(),
                ],
                episodes: count,
                success_rate: if count == 0 {
                    0.0
                } else {
                    ok as f64 / count as f64
                },
            })
            .collect(),
    }
}

/// The expert as a narrated controller: its action, and its phase as the behaviour.
struct NarratedExpert(Expert);

impl sim_harness::render::record::Narrated for NarratedExpert {
    fn reset(&mut self) {}

    fn decide(&mut self, input: &[f32; 28]) -> ([f32; 5], sim_harness::render::record::Decision) {
        let decision = sim_harness::render::record::Decision {
            behaviour: Some(self.0.phase(input).name()),
            probability: None,
        };
        (self.0.act(input), decision)
    }
}

/// Renders the first `n` episodes of [`evaluate_expert`]'s sequence (same seeds) to `out`
/// (`.gif`, `.mp4` or a PNG directory), the overlay naming the expert's phase.
///
/// # Errors
/// A simulator error, or the renderer's (no offscreen OpenGL, a bad output path).
pub fn render_expert(
    (task, object): (Task, Object),
    seed: u64,
    align_yaw: bool,
    n: usize,
    out: &std::path::Path,
) -> crate::error::Result<()> {
    let scene = Scene::load(object)?;
    let config = ExpertConfig {
        align_yaw_enabled: align_yaw,
        ..ExpertConfig::default()
    };
    let mut expert = NarratedExpert(Expert::new(object, scene.initial().height_offset, config));
    let seeds: Vec<u64> = (0..n as u64).map(|i| episode_seed(seed, i)).collect();
    let options = sim_harness::render::RenderOptions::default();
    let report =
        sim_harness::render::render_episodes(&scene, task, &seeds, &mut expert, out, &options)
            .map_err(|e| crate::error::TrainError::Render(e.to_string()))?;
    eprintln!("{}", report.summary(out, &options));
    Ok(())
}
