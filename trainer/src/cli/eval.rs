//! `trainer eval`: a blob (or a float checkpoint) on evaluation episodes, sequenced as
//! asked, with optional renders and step traces.

use std::path::{Path, PathBuf};

use policy_core::arch::{Head, ModelKind};
use sim_harness::conditions::{Perturbation, Profile};

use super::Common;
use crate::error::{Result, TrainError};
use crate::evaluate::{Evaluation, Sequencing};
use crate::expert::{Expert, ExpertConfig};
use crate::expert_eval::{ExpertReport, report};

/// Options of `trainer eval`.
#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    #[command(flatten)]
    pub common: Common,
    /// A policy blob (int8 or f32).
    #[arg(
        long,
        conflicts_with = "checkpoint",
        required_unless_present = "checkpoint"
    )]
    pub blob: Option<PathBuf>,
    /// A float checkpoint (`*.safetensors`, with its `*.json` meta beside it); evaluated
    /// through an f32 blob, which is exactly the checkpoint's weights.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    #[arg(long, default_value_t = 1000)]
    pub episodes: usize,
    /// Who picks the active head: `arbiter` (deployed blobs), `expert` (the expert's
    /// phase logic over the learnt heads), or a head name (`end_to_end`, `approach`, ...).
    #[arg(long, default_value = "auto")]
    pub sequencing: String,
    /// Also render a few of the evaluated episodes, failures first, to this `.gif`,
    /// `.mp4` or new PNG directory.
    #[arg(long)]
    pub render: Option<PathBuf>,
    /// Also write every step of a few evaluated episodes, failures first, to this JSON
    /// lines file: the arbiter's choice beside the expert's phase on the true and the
    /// sensed state, true and sensed block positions.
    #[arg(long)]
    pub trace: Option<PathBuf>,
    /// Episodes `--trace` writes.
    #[arg(long, default_value_t = 10, requires = "trace")]
    pub trace_episodes: usize,
    /// The conditions of the evaluation (ideal, realistic, harsh).
    #[arg(long, default_value = "ideal", value_parser = parse_profile)]
    pub profile: Profile,
    /// none | knock: after the lift the block is knocked to a random spot on the table
    /// (episodes then last 100 steps).
    #[arg(long, default_value = "none")]
    pub perturb: Perturbation,
}

/// A `--profile` / `--train-profile` value.
fn parse_profile(name: &str) -> std::result::Result<Profile, String> {
    Profile::named(name).map_err(|e| e.to_string())
}

/// Prints an evaluation (success, interval, faults, success by misalignment bin) and
/// writes it as JSON to `out` when given.
///
/// # Errors
/// A file that cannot be written.
pub fn print_report(label: &str, report: &ExpertReport, out: Option<&Path>) -> Result<()> {
    println!(
        "{label}: {:.1} % success over {} episodes (95 % CI {:.1}–{:.1} %), {} sim faults",
        100.0 * report.outcome.success_rate,
        report.outcome.episodes,
        100.0 * report.outcome.ci95[0],
        100.0 * report.outcome.ci95[1],
        report.outcome.sim_faults
    );
    for bin in &report.by_yaw_bin {
        println!(
            "  misalignment {:>4.1}–{:>4.1}°: {:>5.1} % of {}",
            bin.misalignment_deg[0],
            bin.misalignment_deg[1],
            100.0 * bin.success_rate,
            bin.episodes
        );
    }
    if let Some(path) = out {
        crate::run::output::write_json(path, report)?;
    }
    Ok(())
}

/// The bytes of the blob to evaluate (a checkpoint is encoded as f32) and its name.
fn blob_bytes(args: &EvalArgs) -> Result<(Vec<u8>, PathBuf)> {
    match (&args.blob, &args.checkpoint) {
        (Some(blob), _) => Ok((
            std::fs::read(blob).map_err(TrainError::io(blob))?,
            blob.clone(),
        )),
        (None, Some(weights)) => {
            let meta = weights.with_extension("json");
            let checkpoint = export::Checkpoint::load(weights, &meta)?;
            Ok((
                export::encode(&checkpoint, export::Precision::F32)?,
                weights.clone(),
            ))
        }
        (None, None) => Err(TrainError::Usage("give --blob or --checkpoint".into())),
    }
}

/// The sequencing `--sequencing` names (`auto`: the one the blob's kind is deployed with).
fn sequencing(name: &str, kind: ModelKind, expert: Expert) -> Result<Sequencing> {
    Ok(match name {
        "auto" => match kind {
            ModelKind::Deployed => Sequencing::Arbiter,
            ModelKind::EndToEnd => Sequencing::Head(Head::EndToEnd),
            ModelKind::Behaviours => Sequencing::Expert(expert),
        },
        "arbiter" => Sequencing::Arbiter,
        "expert" => Sequencing::Expert(expert),
        name => Sequencing::Head(Head::from_name(name).ok_or_else(|| {
            TrainError::Usage(format!(
                "unknown sequencing `{name}` (auto, arbiter, expert, or a head name)"
            ))
        })?),
    })
}

/// Runs `trainer eval`.
///
/// # Errors
/// A bad option, an unreadable or invalid blob, a simulator error, or a file that cannot
/// be written.
pub fn run(args: &EvalArgs) -> Result<()> {
    let common = &args.common;
    if args.render.is_some() && (!args.profile.is_ideal() || args.perturb != Perturbation::None) {
        return Err(TrainError::Usage(
            "--render replays ideal, unperturbed episodes only; render a profile with \
             `sim-harness render --profile`"
                .into(),
        ));
    }
    let (bytes, blob) = blob_bytes(args)?;
    let policy = policy_core::Policy::from_blob(&bytes).map_err(|e| TrainError::Blob {
        what: blob.display().to_string(),
        problem: e.to_string(),
    })?;
    let scene = sim_harness::Scene::load(common.object)?;
    let expert = Expert::new(
        common.object,
        scene.initial().height_offset,
        ExpertConfig::default(),
    );
    let sequencing = sequencing(&args.sequencing, policy.kind(), expert)?;
    let evaluation = Evaluation {
        scene: &scene,
        task: common.task,
        sequencing,
        seed: common.seed,
        episodes: args.episodes,
        offset: 0,
        threads: super::threads(common.threads),
        profile: args.profile.clone(),
        perturbation: args.perturb,
    };
    let results = evaluation.results(&bytes)?;
    let report = report(common.task, common.object, true, &results);
    print_report(&blob.display().to_string(), &report, common.out.as_deref())?;
    if let Some(path) = &args.trace {
        trace(
            &evaluation,
            &bytes,
            &results,
            (&expert, path, args.trace_episodes),
        )?;
    }
    if let Some(out) = &args.render {
        render(&scene, common.task, &bytes, sequencing, &results, out)?;
    }
    Ok(())
}

/// `--trace`: every step of `n` of the evaluated episodes, failures first.
fn trace(
    evaluation: &Evaluation,
    bytes: &[u8],
    results: &[sim_harness::rollout::EpisodeResult],
    (expert, path, n): (&Expert, &Path, usize),
) -> Result<()> {
    let (failed, succeeded): (Vec<_>, Vec<_>) = results.iter().partition(|r| !r.success);
    let seeds: Vec<u64> = failed
        .iter()
        .chain(&succeeded)
        .take(n)
        .map(|r| r.seed)
        .collect();
    let steps = crate::trace::trace(evaluation, bytes, &seeds, expert)?;
    crate::trace::write_json_lines(path, &steps)?;
    eprintln!(
        "trace: {} steps of {} episodes ({} failed) in {}",
        steps.len(),
        seeds.len(),
        failed.len().min(n),
        path.display()
    );
    Ok(())
}

/// `--render`: a few of the evaluated episodes, failures first, rendered by sim-harness
/// with the same sequencing.
fn render(
    scene: &sim_harness::Scene,
    task: sim_harness::Task,
    bytes: &[u8],
    sequencing: Sequencing,
    results: &[sim_harness::rollout::EpisodeResult],
    out: &Path,
) -> Result<()> {
    let options = sim_harness::render::RenderOptions::default();
    let rendered = sequencing
        .in_rollout(|sequencing| {
            sim_harness::render::render_evaluation(
                scene,
                task,
                bytes,
                sequencing,
                results,
                sim_harness::render::EVAL_RENDER_EPISODES,
                out,
                &options,
            )
        })
        .map_err(|e| TrainError::Render(e.to_string()))?;
    eprintln!("{}", rendered.summary(out, &options));
    Ok(())
}
