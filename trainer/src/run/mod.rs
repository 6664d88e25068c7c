//! `trainer all`: behaviours → choreographer → export → final evaluation, into a run
//! directory: config.json and config.toml, metrics.csv, checkpoints/, plots/, the two blobs and
//! summary.json. Every file is written atomically.
//!
//! [`run_all`] is the run as its stages ([`stages`]); the run's record and clocks are in
//! [`record`], its evaluations in [`eval`], its reports in [`output`].

pub mod eval;
pub mod output;
pub mod record;
pub mod stages;

use std::path::PathBuf;

use policy_core::arch::{Head, ModelKind};
use serde::{Deserialize, Serialize};
use sim_harness::conditions::{Perturbation, Profile};
use sim_harness::{Object, Scene, Task};

pub use output::{RunStatus, StageEpisodes, StageFailure, Summary};

use crate::a3c::{A3cConfig, Reward};
use crate::bc::{BcConfig, BcSetup, BcTrainer, Strategy};
use crate::error::{Result, TrainError};
use crate::evaluate::{EvalReport, Sequencing};
use crate::expert::{Expert, ExpertConfig};
use eval::Evaluator;
use output::{Metrics, RunEvidence, write_json};
use record::Checkpointer;
use stages::Shipped;

/// Everything a run is configured by (written to config.json and, as the
/// [`crate::config`] layers resolve it, config.toml).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunConfig {
    pub task: Task,
    pub object: Object,
    pub strategy: Strategy,
    pub reward: Reward,
    pub seed: u64,
    pub threads: usize,
    pub bc: BcConfig,
    pub a3c: A3cConfig,
    /// The conditions every training episode and every evaluation of the run runs under
    /// (`--train-profile`; `ideal` is the simulator as it is).
    pub train_profile: Profile,
    /// What happens on top of the profile in behaviour cloning's pipeline stage
    /// (`--train-perturb`): with `knock`, every episode of that stage (the learnt heads
    /// sequenced by the expert, DAgger on all of them) is knocked, so the heads learn the
    /// states after a knock from an expert that recovers from them
    /// ([`ExpertConfig::teaching`]). The per-head stages (which train the shared
    /// features) and every evaluation stay unperturbed: knocking every behaviour-cloning
    /// episode left the arbiter unable to learn (3.6 % shipped on seed 1), and the stopping
    /// evidence keeps measuring the task itself (`trainer robustness` measures the
    /// recovery). The choreographer's episodes are knocked by [`A3cConfig::knock_share`].
    pub train_perturbation: Perturbation,
    /// The share of training episodes, in every stage, run under the profile's ideal
    /// counterpart (`--ideal-share`; the estimator stays in front when the profile has
    /// one), so a policy trained under noise also meets the exact sensor. Evaluations stay
    /// under the profile.
    pub ideal_share: f64,
    /// Periodic deterministic evaluation every this many training episodes (0: off).
    pub eval_every: usize,
    /// Episodes of each periodic measurement (not the stopping rules' evaluations, whose
    /// looks decide their length).
    pub periodic_eval_episodes: usize,
    /// First evaluation episode of the stopping rules' evaluations (the pipeline stage's
    /// and the choreographer's): beyond `final_eval_episodes`, the stopping evidence and
    /// the final evaluation are independent samples, so the final evaluation can check it.
    pub evidence_offset: usize,
    pub final_eval_episodes: usize,
    /// Train the choreographer after the behaviours (`trainer all`); without it the run
    /// stops after behaviour cloning and exports the behaviours (`trainer behaviours`).
    pub choreographer: bool,
    /// Start from the behaviours of this earlier run directory instead of cloning them
    /// (`trainer choreographer --from DIR`).
    pub behaviours_from: Option<PathBuf>,
    /// A resume checkpoint every this many training episodes, and at the end of every
    /// behaviour-cloning stage (0: none).
    pub checkpoint_every: usize,
    #[serde(skip)]
    pub out: PathBuf,
    /// Continue from the run directory's resume checkpoint (`--resume`).
    #[serde(skip)]
    pub resume: bool,
    /// Test seam: fail right after writing the first checkpoint at or beyond this many
    /// training episodes, as a kill would leave the run directory.
    #[serde(skip)]
    pub halt_after: Option<usize>,
}

/// Runs the whole pipeline and returns the summary. Each stage verifies what it hands
/// on; a run whose stage misses its target writes summary.json with `status: failed` and
/// the stage, and returns [`TrainError::StageFailed`]. Only a run that succeeds moves
/// `latest` (beside its run directory) to itself.
///
/// # Errors
/// The first error of any stage: simulator, tensor, export, evaluation, checkpoint or
/// write (naming the file), or the stage whose target the run missed.
pub fn run_all(config: &RunConfig) -> Result<Summary> {
    let out = &config.out;
    let snapshot = prepare_run_dir(config)?;
    let clock = Checkpointer::new(config, snapshot.as_ref().map(|s| &s.progress));
    let scene = Scene::load(config.object)?;
    let expert = Expert::new(
        config.object,
        scene.initial().height_offset,
        ExpertConfig::teaching(config.train_perturbation),
    );
    let eval = Evaluator {
        config,
        scene: &scene,
        expert,
        clock: &clock,
    };
    let bc = stages::behaviours(bc_setup(config, &scene, expert), snapshot.as_ref(), &eval)?;
    let mut episodes = StageEpisodes::of_behaviours(&bc.stages);
    let mut train_env_time_s = bc.env_time_s;
    let mut metrics = Metrics::default();
    metrics.behaviours(config, &bc);
    let mut evidence = RunEvidence {
        heads: bc.heads_evidence,
        ..RunEvidence::default()
    };
    let finish = |episodes, shipped: Option<&Shipped>, failure, evidence: &RunEvidence, times| {
        let summary = Summary::new(
            config,
            episodes,
            (shipped, failure),
            evidence,
            times,
            &clock,
        );
        conclude(out, summary)
    };
    let (kind, sequencing, behaviours_blob) = if config.strategy == Strategy::EndToEnd {
        (ModelKind::EndToEnd, Sequencing::Head(Head::EndToEnd), None)
    } else {
        let blob = stages::export_behaviours(&bc, &eval, out)?;
        if let Some(failure) = heads_failure(config, &bc) {
            let times = (train_env_time_s, clock.wall_clock_s());
            let composed = stages::evaluate_behaviours(&blob, &eval)?;
            report_heads(config, &bc, &composed);
            evidence.behaviours = Some(composed);
            metrics.write(config, out)?;
            return finish(episodes, None, Some(failure), &evidence, times);
        }
        if config.choreographer {
            let choreo = stages::choreographer(&bc, snapshot.as_ref(), &eval)?;
            episodes.choreographer = choreo.episodes;
            train_env_time_s += choreo.env_time_s;
            evidence.choreographer = choreo.evidence;
            metrics.choreographer(&choreo);
            (ModelKind::Deployed, Sequencing::Arbiter, Some(blob))
        } else {
            (
                ModelKind::Behaviours,
                Sequencing::Expert(expert),
                Some(blob),
            )
        }
    };
    metrics.periodic_evaluations(&bc);
    let train_wall_clock_s = clock.wall_clock_s();
    if let Some(blob) = behaviours_blob {
        let composed = stages::evaluate_behaviours(&blob, &eval)?;
        report_heads(config, &bc, &composed);
        evidence.behaviours = Some(composed);
    }
    let shipped = stages::ship(&bc, kind, sequencing, &eval, out)?;
    metrics.write(config, out)?;
    let failure =
        choreographer_failure(config, &evidence).or_else(|| final_failure(config, kind, &shipped));
    let times = (train_env_time_s, train_wall_clock_s);
    finish(episodes, Some(&shipped), failure, &evidence, times)
}

/// What behaviour cloning is configured by, from the run's configuration.
fn bc_setup<'a>(config: &RunConfig, scene: &'a Scene, expert: Expert) -> BcSetup<'a> {
    BcSetup {
        scene,
        task: config.task,
        strategy: config.strategy,
        config: config.bc.clone(),
        expert,
        seed: config.seed,
        profile: config.train_profile.clone(),
        perturbation: config.train_perturbation,
        ideal_share: config.ideal_share,
    }
}

/// Creates the run directory and its subdirectories, loads the resume snapshot when the
/// run resumes, and writes the configuration (config.json, config.toml) before any stage.
///
/// # Errors
/// A directory or file that cannot be written, or an unreadable resume checkpoint.
fn prepare_run_dir(config: &RunConfig) -> Result<Option<record::RunSnapshot>> {
    let out = &config.out;
    for dir in [out.clone(), out.join("checkpoints"), out.join("plots")] {
        std::fs::create_dir_all(&dir).map_err(TrainError::io(&dir))?;
    }
    let snapshot = if config.resume {
        record::load(config)?
    } else {
        None
    };
    write_json(&out.join("config.json"), config)?;
    atomic_file::write(&out.join("config.toml"), config.to_toml()?.as_bytes())?;
    Ok(snapshot)
}

/// Writes the run's summary.json; a failed run returns its stage's error, a successful
/// one moves `latest` to itself.
///
/// # Errors
/// The summary cannot be written, `latest` cannot be moved, or the run failed.
fn conclude(out: &std::path::Path, summary: Summary) -> Result<Summary> {
    write_json(&out.join("summary.json"), &summary)?;
    match &summary.failure {
        Some(f) => Err(TrainError::StageFailed {
            stage: f.stage.clone(),
            reached: f.reached.clone(),
            dir: out.to_path_buf(),
        }),
        None => {
            point_latest_at(out)?;
            Ok(summary)
        }
    }
}

/// The heads' verification: the pipeline stage must have stopped on its evidence (heads
/// taken from an earlier run were verified there; without a pipeline stage there is
/// nothing to verify).
fn heads_failure(config: &RunConfig, bc: &BcTrainer) -> Option<StageFailure> {
    let verified_elsewhere = config.behaviours_from.is_some() || config.bc.pipeline_budget == 0;
    if verified_elsewhere || bc.heads_evidence.is_some_and(|v| v.stops) {
        return None;
    }
    Some(StageFailure {
        stage: "behaviours".into(),
        reached: format!(
            "the heads sequenced by the expert were not shown to reach {:.1} % within the \
             pipeline budget of {} episodes (last evidence: {})",
            100.0 * config.bc.heads_threshold,
            config.bc.pipeline_budget,
            evidence_text(bc.heads_evidence)
        ),
    })
}

/// The choreographer's verification: its stopping rule passed (a confirmed stop, or the
/// fresh measurement of the arbiter shipped without one).
fn choreographer_failure(config: &RunConfig, evidence: &RunEvidence) -> Option<StageFailure> {
    let judged = matches!(
        config.a3c.stop_rule,
        crate::a3c::StopRule::Confirmed | crate::a3c::StopRule::LowerBound
    );
    if !config.choreographer || !judged || evidence.choreographer.is_some_and(|v| v.stops) {
        return None;
    }
    Some(StageFailure {
        stage: "choreographer".into(),
        reached: format!(
            "the arbiter was not shown to reach {:.1} % within its budget of {} episodes \
             (evidence: {})",
            100.0 * config.a3c.threshold,
            config.a3c.budget,
            evidence_text(evidence.choreographer)
        ),
    })
}

/// The final evaluation's check: both shipped blobs reach the target the run verified
/// (the choreographer's threshold, or the heads' for `trainer behaviours`) on the final
/// episodes. End-to-end runs have no verified target.
fn final_failure(config: &RunConfig, kind: ModelKind, shipped: &Shipped) -> Option<StageFailure> {
    let threshold = match kind {
        ModelKind::Deployed => config.a3c.threshold,
        ModelKind::Behaviours => config.bc.heads_threshold,
        ModelKind::EndToEnd => return None,
    };
    let short = |name: &str, e: &EvalReport| {
        (e.success_rate < threshold).then(|| {
            format!(
                "the {name} blob succeeded {:.1} % of {} final episodes",
                100.0 * e.success_rate,
                e.episodes
            )
        })
    };
    let shortfalls: Vec<String> = [
        short("f32", &shipped.f32_eval),
        short("int8", &shipped.int8_eval),
    ]
    .into_iter()
    .flatten()
    .collect();
    (!shortfalls.is_empty()).then(|| StageFailure {
        stage: "final-evaluation".into(),
        reached: format!(
            "{}, below {:.1} %",
            shortfalls.join(" and "),
            100.0 * threshold
        ),
    })
}

/// A verdict for a person: successes of episodes and the lower bound.
fn evidence_text(verdict: Option<crate::stopping::Verdict>) -> String {
    verdict.map_or("none".into(), |v| {
        format!(
            "{}/{}, lower bound {:.2} %",
            v.evidence.successes,
            v.evidence.episodes,
            100.0 * v.evidence.lower_bound
        )
    })
}

/// Points `latest` in `out`'s parent directory at `out` (a relative symbolic link,
/// replaced atomically); a run directory itself named `latest` is left as it is.
///
/// # Errors
/// The link could not be made (naming it).
fn point_latest_at(out: &std::path::Path) -> Result<()> {
    let Some(name) = out.file_name() else {
        return Ok(());
    };
    if name == "latest" {
        return Ok(());
    }
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let link = parent.join("latest");
    let is_link = std::fs::symlink_metadata(&link).map(|m| m.file_type().is_symlink());
    if matches!(is_link, Ok(false)) {
        eprintln!(
            "warning: {} is a directory (an earlier layout's run), not a link; left as it is",
            link.display()
        );
        return Ok(());
    }
    let temp = parent.join(format!(".latest.{}", std::process::id()));
    let _ = std::fs::remove_file(&temp);
    std::os::unix::fs::symlink(name, &temp).map_err(TrainError::io(&temp))?;
    std::fs::rename(&temp, &link).map_err(TrainError::io(&link))
}

/// Says on stderr when the heads passed on to the choreographer fall short: the pipeline
/// stage spent its budget without evidence that they clear its threshold, or their
/// expert-sequenced success on the final episodes is below it. The summary records both.
/// Heads taken from an earlier run (`behaviours_from`) had their pipeline stage there, and
/// its evidence is in that run's summary, so only the second applies.
fn report_heads(config: &RunConfig, bc: &BcTrainer, composed: &crate::evaluate::EvalReport) {
    let threshold = config.bc.heads_threshold;
    let proven = bc.heads_evidence.is_some_and(|v| v.stops);
    let trained_here = config.behaviours_from.is_none();
    if trained_here && config.bc.pipeline_budget > 0 && !proven {
        eprintln!(
            "warning: the behaviour heads were not shown to reach {:.1} % sequenced by the \
             expert within the pipeline budget ({} episodes); last evidence: {}",
            100.0 * threshold,
            config.bc.pipeline_budget,
            bc.heads_evidence.map_or("none".into(), |v| format!(
                "{}/{} (lower bound {:.2} %)",
                v.evidence.successes,
                v.evidence.episodes,
                100.0 * v.evidence.lower_bound
            )),
        );
    }
    if composed.success_rate < threshold {
        eprintln!(
            "warning: the behaviour heads sequenced by the expert succeed {:.1} % of {} \
             episodes, below {:.1} %: the choreographer cannot ship more",
            100.0 * composed.success_rate,
            composed.episodes,
            100.0 * threshold
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latest_follows_each_successful_run_and_never_replaces_a_directory() {
        let root = tempfile::tempdir().expect("temp dir");
        let link = root.path().join("latest");
        for name in ["first", "second"] {
            let run = root.path().join(name);
            std::fs::create_dir(&run).expect("run dir");
            point_latest_at(&run).expect("link");
            assert_eq!(
                std::fs::read_link(&link).expect("a link"),
                PathBuf::from(name)
            );
        }
        // A run directory named `latest` is not linked to itself.
        let nested = root.path().join("nested");
        std::fs::create_dir_all(nested.join("latest")).expect("dirs");
        point_latest_at(&nested.join("latest")).expect("nothing to do");
        assert!(nested.join("latest").is_dir());
        // An earlier layout's real `latest` directory is left alone.
        std::fs::create_dir(nested.join("run")).expect("run dir");
        point_latest_at(&nested.join("run")).expect("warns only");
        assert!(
            !std::fs::symlink_metadata(nested.join("latest"))
                .expect("still there")
                .file_type()
                .is_symlink()
        );
    }
}
