//! `sim-harness render`: the command-line front end of rendering.

use std::path::PathBuf;
use std::process::ExitCode;

use policy_core::Policy;
use policy_core::arch::{Head, ModelKind};

use super::{RenderError, RenderOptions, Sequenced, render_episodes_in, view};
use crate::conditions::ConditionArgs;
use crate::env::Task;
use crate::rollout::Sequencing;
use crate::scene::{Object, Scene};
use crate::seeds::harness_episode_seeds;

/// Options of `sim-harness render`.
#[derive(clap::Args, Debug)]
pub struct RenderArgs {
    /// Policy blob to run (a deployed or end-to-end model).
    #[arg(long, required_unless_present = "check")]
    pub blob: Option<PathBuf>,
    #[arg(long, default_value = "rotated")]
    pub task: String,
    #[arg(long, default_value = "cube")]
    pub object: String,
    /// Episode seeds are the harness's (the same `--seed` as `parity` and `faults`).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, default_value_t = 3)]
    pub episodes: usize,
    #[arg(long, default_value_t = view::MAX_WIDTH)]
    pub width: usize,
    #[arg(long, default_value_t = view::MAX_HEIGHT)]
    pub height: usize,
    /// `F.gif`, `F.mp4` (needs `ffmpeg` on PATH) or a new directory of PNG frames.
    #[arg(long, required_unless_present = "check")]
    pub out: Option<PathBuf>,
    /// Only check that offscreen rendering works here (exit status 0 when it does).
    #[arg(long)]
    pub check: bool,
    /// The conditions the episodes are recorded under (the policy sees the sensor's report;
    /// the frames show the true state).
    #[command(flatten)]
    pub conditions: ConditionArgs,
}

/// Runs `sim-harness render` and reports errors on stderr.
pub fn run(args: &RenderArgs) -> ExitCode {
    match render(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("sim-harness: render: {e}");
            ExitCode::FAILURE
        }
    }
}

fn render(args: &RenderArgs) -> Result<(), RenderError> {
    let task: Task = args.task.parse()?;
    let object: Object = args.object.parse()?;
    let conditions = args
        .conditions
        .conditions(object)
        .map_err(|e| RenderError::Invalid(e.to_string()))?;
    let scene = Scene::load(object)?;
    if args.check {
        view::probe(&scene)?;
        eprintln!("render: offscreen rendering works");
        return Ok(());
    }
    let (Some(blob_path), Some(out)) = (&args.blob, &args.out) else {
        return Err(RenderError::Invalid("give --blob and --out".into()));
    };
    let bytes = std::fs::read(blob_path).map_err(|source| RenderError::Io {
        path: blob_path.clone(),
        source,
    })?;
    let policy = Policy::from_blob(&bytes).map_err(|e| {
        RenderError::Invalid(format!("{} is not a policy blob: {e}", blob_path.display()))
    })?;
    let sequencing = match policy.kind() {
        ModelKind::Deployed => Sequencing::Arbiter,
        ModelKind::EndToEnd => Sequencing::Head(Head::EndToEnd),
        ModelKind::Behaviours => {
            return Err(RenderError::Invalid(format!(
                "{} holds behaviours without an arbiter; they need the expert's phase logic: \
                 `trainer eval --blob {} --sequencing expert --render F.gif`",
                blob_path.display(),
                blob_path.display()
            )));
        }
    };
    let options = RenderOptions {
        width: args.width,
        height: args.height,
        title: title(blob_path, &conditions),
    };
    let seeds = harness_episode_seeds(args.seed, args.episodes);
    let mut controller = Sequenced::new(policy, sequencing);
    let report = render_episodes_in(
        &scene,
        task,
        &seeds,
        &mut controller,
        out,
        &options,
        &conditions,
    )?;
    eprintln!("{}", report.summary(out, &options));
    Ok(())
}

/// The title card's blob line: the file name, and the conditions unless they are ideal
/// (in characters the overlay's font has).
fn title(blob: &std::path::Path, conditions: &crate::rollout::Conditions) -> String {
    let name = blob
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let perturbation = conditions.perturbation;
    if conditions.profile.is_ideal() && perturbation == crate::conditions::Perturbation::None {
        name
    } else {
        format!(
            "{name} ({} / {})",
            conditions.profile.name,
            perturbation.name()
        )
    }
}
