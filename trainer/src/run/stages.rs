//! The stages of a run, each with its checkpoint and restore: behaviour cloning, the
//! behaviours' export and expert-sequenced evaluation, the choreographer, and the export
//! and final evaluation of what ships.

use std::path::Path;

use export::{Checkpoint, Precision};
use policy_core::arch::ModelKind;

use super::eval::Evaluator;
use super::record::{self, RunSnapshot};
use crate::a3c::{self, A3cHooks, A3cSetup, ChoreoProgress, ChoreoResult, StopRule};
use crate::bc::{BcHooks, BcSetup, BcTrainer, PIPELINE, StageResult};
use crate::error::{Result, TrainError};
use crate::evaluate::{EvalReport, Sequencing};
use crate::model::Model;
use crate::resume::Tensors;
use crate::stopping::Verdict;

/// The behaviours checkpoint and per-stage episode counts of an earlier run directory.
fn earlier_behaviours(dir: &Path) -> Result<(Checkpoint, Vec<StageResult>)> {
    let (weights, meta) = record::behaviours_files(dir);
    let checkpoint = Checkpoint::load(&weights, &meta)?;
    let summary_path = dir.join("summary.json");
    let text = std::fs::read_to_string(&summary_path).map_err(TrainError::io(&summary_path))?;
    let summary: serde_json::Value =
        serde_json::from_str(&text).map_err(TrainError::json(&summary_path))?;
    let mut stages = Vec::new();
    for head in ["approach", "grasp", "retract"] {
        let episodes = summary["train_episodes_by_stage"][head]
            .as_u64()
            .ok_or_else(|| {
                TrainError::file(
                    &summary_path,
                    format!("train_episodes_by_stage.{head} missing"),
                )
            })?;
        stages.push(StageResult {
            head: head.into(),
            episodes: episodes as usize,
            rolling_success: 0.0,
            saturated: true,
        });
    }
    // Runs from before the pipeline stage have no such entry.
    if let Some(episodes) = summary["train_episodes_by_stage"][PIPELINE].as_u64() {
        stages.push(StageResult {
            head: PIPELINE.into(),
            episodes: episodes as usize,
            rolling_success: 0.0,
            saturated: true,
        });
    }
    Ok((checkpoint, stages))
}

/// Behaviour cloning: restored from `snapshot`, taken from an earlier run
/// (`behaviours_from`), or trained from scratch with periodic evaluations and checkpoints.
///
/// # Errors
/// A tensor, simulator, evaluation or checkpoint error.
pub fn behaviours(
    setup: BcSetup,
    snapshot: Option<&RunSnapshot>,
    eval: &Evaluator,
) -> Result<BcTrainer> {
    let (config, clock) = (eval.config, eval.clock);
    let earlier = match &config.behaviours_from {
        Some(dir) => Some(earlier_behaviours(dir)?),
        None => None,
    };
    let learnt_earlier = earlier.is_some();
    let mut bc = match (snapshot, earlier) {
        (Some(s), _) => BcTrainer::restore(setup, &s.progress.bc, &s.tensors)?,
        (None, Some((checkpoint, stages))) => {
            BcTrainer::from_checkpoint(setup, &checkpoint, stages)?
        }
        (None, None) => BcTrainer::new(setup)?,
    };
    if learnt_earlier {
        return Ok(bc);
    }
    let periodic = |model: &_, head| eval.behaviours(model, head);
    let checkpoint = |progress, tensors| clock.save(progress, None, tensors);
    let rule = config.bc.heads_rule()?;
    let check = |model: &Model| -> Result<Verdict> {
        let (_, blob) = eval.blob(model, ModelKind::Behaviours, Precision::F32)?;
        let sequencing = Sequencing::Expert(eval.expert);
        eval.evidence(&blob, sequencing, &rule)
    };
    bc.train(
        &BcHooks {
            eval_every: config.eval_every,
            eval: Some(&periodic),
            checkpoint_every: config.checkpoint_every,
            checkpoint: Some(&checkpoint),
        },
        Some(&check),
    )?;
    Ok(bc)
}

/// Saves the learnt behaviours (checkpoints/behaviours.*) and returns their f32 blob.
///
/// # Errors
/// A tensor, export or write error.
pub fn export_behaviours(bc: &BcTrainer, eval: &Evaluator, out: &Path) -> Result<Vec<u8>> {
    let (checkpoint, blob) = eval.blob(&bc.model, ModelKind::Behaviours, Precision::F32)?;
    let (weights, meta) = record::behaviours_files(out);
    checkpoint.save(&weights, &meta)?;
    Ok(blob)
}

/// The behaviours' blob sequenced by the expert's phase logic on the final evaluation's
/// episodes (what the choreographer can at best ship). A report, not evidence any stage
/// acts on, so it runs with the final evaluation, after training.
///
/// # Errors
/// An evaluation error.
pub fn evaluate_behaviours(blob: &[u8], eval: &Evaluator) -> Result<EvalReport> {
    let episodes = eval.config.final_eval_episodes;
    eval.run(blob, Sequencing::Expert(eval.expert), episodes)
}

/// The choreographer over `bc`'s behaviours (continuing `snapshot`'s, if it has one), with
/// periodic evaluations and checkpoints (which also carry the behaviour-cloning record).
///
/// # Errors
/// A tensor, simulator, evaluation or checkpoint error.
pub fn choreographer(
    bc: &BcTrainer,
    snapshot: Option<&RunSnapshot>,
    eval: &Evaluator,
) -> Result<ChoreoResult> {
    let (config, clock) = (eval.config, eval.clock);
    let mut a3c_config = config.a3c.within_run_budget(bc.episodes_used);
    a3c_config.reward = config.reward;
    let bc_progress = bc.progress(None);
    let bc_tensors = bc.dataset_tensors()?;
    let periodic = |model: &_, confirmations| eval.deployed(model, confirmations);
    let model = &bc.model;
    let checkpoint = |progress: &ChoreoProgress, mut tensors: Tensors| {
        tensors.extend(model.named_tensors()?);
        tensors.extend(bc_tensors.iter().map(|(k, v)| (k.clone(), v.clone())));
        clock.save(bc_progress.clone(), Some(progress.clone()), tensors)
    };
    let setup = A3cSetup {
        scene: eval.scene,
        task: config.task,
        expert: &eval.expert,
        config: &a3c_config,
        seed: config.seed,
        first_episode: bc.episodes_used,
        threads: config.threads,
        profile: config.train_profile.clone(),
        ideal_share: config.ideal_share,
    };
    let resume = snapshot.and_then(|s| s.progress.choreo.as_ref().map(|c| (c, &s.tensors)));
    let mut result = a3c::train(
        &setup,
        model,
        &A3cHooks {
            eval_every: config.eval_every,
            eval: Some(&periodic),
            checkpoint_every: config.checkpoint_every,
            checkpoint: Some(&checkpoint),
        },
        resume,
    )?;
    // Without a confirmed stop, the arbiter shipped was chosen among evaluations of the
    // same stopping episodes: its evidence is a fresh measurement instead.
    let unconfirmed = result.evidence.filter(|v| !v.stops);
    if a3c_config.stop_rule == StopRule::Confirmed && unconfirmed.is_some() {
        let (_, blob) = eval.blob(model, ModelKind::Deployed, Precision::F32)?;
        let rule = a3c_config.stopping_rule()?;
        let k = result.confirmations;
        let sequencing = Sequencing::Arbiter;
        result.evidence = Some(eval.confirmation(&blob, sequencing, &rule, k, false)?);
    }
    Ok(result)
}

/// What ships and how it did: the final checkpoint, both blobs, and their evaluations.
pub struct Shipped {
    pub f32_bytes: usize,
    pub int8_bytes: usize,
    pub f32_eval: EvalReport,
    pub int8_eval: EvalReport,
    /// The int8 blob on the final episodes, each knocked after the lift: measured for a
    /// deployed policy whose choreographer trained on knocks.
    pub int8_knocked_eval: Option<EvalReport>,
}

/// Saves `bc.model` as `kind` (checkpoints/policy.*, policy-f32.blob, policy-int8.blob)
/// and evaluates both blobs on the final evaluation episodes.
///
/// # Errors
/// A tensor, export, write or evaluation error.
pub fn ship(
    bc: &BcTrainer,
    kind: ModelKind,
    sequencing: Sequencing,
    eval: &Evaluator,
    out: &Path,
) -> Result<Shipped> {
    let config = eval.config;
    let checkpoint = bc.model.checkpoint(kind, super::eval::meta(config, kind))?;
    checkpoint.save(
        &out.join("checkpoints/policy.safetensors"),
        &out.join("checkpoints/policy.json"),
    )?;
    let blob_f32 = export::write_blob(&checkpoint, Precision::F32, &out.join("policy-f32.blob"))?;
    let blob_int8 =
        export::write_blob(&checkpoint, Precision::Int8, &out.join("policy-int8.blob"))?;
    let episodes = config.final_eval_episodes;
    let knocked = kind == ModelKind::Deployed && config.a3c.knock_share > 0.0;
    Ok(Shipped {
        f32_bytes: blob_f32.len(),
        int8_bytes: blob_int8.len(),
        f32_eval: eval.run(&blob_f32, sequencing, episodes)?,
        int8_eval: eval.run(&blob_int8, sequencing, episodes)?,
        int8_knocked_eval: match knocked {
            true => Some(eval.run_knocked(&blob_int8, sequencing, episodes)?),
            false => None,
        },
    })
}
