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
    /// Seed of the episodes: the same as `parity`, `faults` and `trainer eval --seed`.
    #[arg(long, default_value_t = 1)]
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

/// Parses and checks every option, and the blob, before the scene is loaded.
fn render(args: &RenderArgs) -> Result<(), RenderError> {
    let task: Task = args.task.parse()?;
    let object: Object = args.object.parse()?;
    let conditions = args.conditions.conditions(object)?;
    if args.check {
        view::probe(&Scene::load(object)?)?;
        eprintln!("render: offscreen rendering works");
        return Ok(());
    }
    let blob_path = args
        .blob
        .as_ref()
        .ok_or(RenderError::MissingOption { option: "--blob" })?;
    let out = args
        .out
        .as_ref()
        .ok_or(RenderError::MissingOption { option: "--out" })?;
    let bytes = std::fs::read(blob_path).map_err(|source| RenderError::Io {
        path: blob_path.clone(),
        source,
    })?;
    let policy = Policy::from_blob(&bytes).map_err(|source| RenderError::BadBlob {
        path: blob_path.clone(),
        source,
    })?;
    let sequencing = match policy.kind() {
        ModelKind::Deployed => Sequencing::Arbiter,
        ModelKind::EndToEnd => Sequencing::Head(Head::EndToEnd),
        ModelKind::Behaviours => {
            return Err(RenderError::BehavioursNeedExpert {
                path: blob_path.clone(),
            });
        }
    };
    let scene = Scene::load(object)?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conditions::{ConditionArgsError, UnknownProfile};

    const BLOBS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../policy-core/tests/data");

    /// Options naming `blob` and `out`, everything else at its default.
    fn args(blob: Option<PathBuf>, out: Option<PathBuf>) -> RenderArgs {
        RenderArgs {
            blob,
            task: "rotated".into(),
            object: "cube".into(),
            seed: 0,
            episodes: 1,
            width: view::MAX_WIDTH,
            height: view::MAX_HEIGHT,
            out,
            check: false,
            conditions: ConditionArgs::default(),
        }
    }

    #[test]
    fn a_missing_blob_or_out_is_named() {
        let dir = tempfile::tempdir().expect("tempdir");
        let out = dir.path().join("a.gif");
        let err = render(&args(None, Some(out))).err();
        assert!(
            matches!(err, Some(RenderError::MissingOption { option: "--blob" })),
            "{err:?}"
        );
        let blob = PathBuf::from(BLOBS).join("deployed-int8.blob");
        let err = render(&args(Some(blob), None)).err();
        assert!(
            matches!(err, Some(RenderError::MissingOption { option: "--out" })),
            "{err:?}"
        );
        let message = err.map(|e| e.to_string()).unwrap_or_default();
        assert!(message.starts_with("--out is missing"), "{message}");
        assert!(!dir.path().join("a.gif").exists());
    }

    #[test]
    fn a_file_that_is_not_a_blob_is_refused_with_its_path() {
        let dir = tempfile::tempdir().expect("tempdir");
        let blob = dir.path().join("noise.blob");
        std::fs::write(&blob, b"not a policy blob").expect("write");
        let err = render(&args(Some(blob.clone()), Some(dir.path().join("a.gif")))).err();
        assert!(
            matches!(
                &err,
                Some(RenderError::BadBlob {
                    path,
                    source: policy_core::BlobError::BadMagic
                }) if *path == blob
            ),
            "{err:?}"
        );
        let message = err.map(|e| e.to_string()).unwrap_or_default();
        assert!(
            message.contains("noise.blob is not a policy blob"),
            "{message}"
        );
    }

    #[test]
    fn behaviours_without_an_arbiter_point_at_the_trainer() {
        let dir = tempfile::tempdir().expect("tempdir");
        let blob = PathBuf::from(BLOBS).join("behaviours-int8.blob");
        let err = render(&args(Some(blob.clone()), Some(dir.path().join("a.gif")))).err();
        assert!(
            matches!(&err, Some(RenderError::BehavioursNeedExpert { path }) if *path == blob),
            "{err:?}"
        );
        let message = err.map(|e| e.to_string()).unwrap_or_default();
        assert!(message.contains("--sequencing expert"), "{message}");
    }

    #[test]
    fn an_unknown_profile_is_refused_before_anything_is_read() {
        let mut bad = args(None, None);
        bad.conditions.profile = "noisy".into();
        let err = render(&bad).err();
        assert!(
            matches!(
                &err,
                Some(RenderError::Conditions(ConditionArgsError::Profile(UnknownProfile(name))))
                    if name == "noisy"
            ),
            "{err:?}"
        );
    }
}
