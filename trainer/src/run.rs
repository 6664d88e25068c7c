//! `trainer all`: behaviours → choreographer → export → final evaluation, into a run
//! directory (DESIGN.md): config.json, metrics.csv, checkpoints/, plots/, the two blobs and
//! summary.json. Every file is written atomically.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use export::{Checkpoint, Meta, Precision};
use policy_core::arch::{Head, ModelKind};
use serde::Serialize;
use sim_harness::{Object, Scene, Task};

use crate::a3c::{self, A3cConfig, A3cHooks, ChoreoProgress, Reward};
use crate::bc::{
    BcConfig, BcHooks, BcProgress, BcSetup, BcTrainer, StageCursor, StageResult, Strategy,
};
use crate::evaluate::{EvalReport, Sequencing, evaluate_blob};
use crate::expert::{Expert, ExpertConfig};
use crate::model::{Model, OBS_CLIP};
use crate::optim::ResumableAdamW;
use crate::plot::{Series, line_plot};
use crate::resume::{self, Progress, Snapshot, Tensors};

/// Everything a run is configured by (written to config.json).
#[derive(Clone, Debug, Serialize)]
pub struct RunConfig {
    pub task: Task,
    pub object: Object,
    pub strategy: Strategy,
    pub reward: Reward,
    pub seed: u64,
    pub threads: usize,
    pub bc: BcConfig,
    pub a3c: A3cConfig,
    /// Periodic deterministic evaluation every this many training episodes (0: off).
    pub eval_every: usize,
    pub periodic_eval_episodes: usize,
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

/// Prefix of the behaviour-cloning stage optimiser in a resume checkpoint.
const BC_ADAM_PREFIX: &str = "bc.adam";

/// The resume checkpoint of `config.out`, checked against `config`; `None` (with a note on
/// stderr) when there is none yet, so the run starts from the beginning.
fn resume_snapshot(config: &RunConfig) -> Result<Option<Snapshot>, String> {
    let path = config.out.join(resume::FILE);
    if !path.exists() {
        eprintln!(
            "--resume: no checkpoint at {}; starting from the beginning",
            path.display()
        );
        return Ok(None);
    }
    let snapshot = Snapshot::load(&path)?;
    let now = serde_json::to_value(config).map_err(|e| e.to_string())?;
    if snapshot.progress.config != now {
        let (Some(then), Some(now)) = (snapshot.progress.config.as_object(), now.as_object())
        else {
            return Err(format!("{}: unreadable configuration", path.display()));
        };
        let differing: Vec<&str> = now
            .iter()
            .filter(|(k, v)| then.get(*k) != Some(v))
            .map(|(k, _)| k.as_str())
            .collect();
        return Err(format!(
            "{}: the checkpoint was written with other settings ({}); resume with the same \
             options or start a new run directory",
            path.display(),
            differing.join(", ")
        ));
    }
    Ok(Some(snapshot))
}

/// The behaviours checkpoint and per-stage episode counts of an earlier run directory.
fn earlier_behaviours(dir: &Path) -> Result<(Checkpoint, Vec<StageResult>), String> {
    let checkpoint = Checkpoint::load(
        &dir.join("checkpoints/behaviours.safetensors"),
        &dir.join("checkpoints/behaviours.json"),
    )
    .map_err(|e| format!("{}: no behaviours checkpoint: {e}", dir.display()))?;
    let summary_path = dir.join("summary.json");
    let text = std::fs::read_to_string(&summary_path)
        .map_err(|e| format!("{}: {e}", summary_path.display()))?;
    let summary: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", summary_path.display()))?;
    let mut stages = Vec::new();
    for head in ["approach", "grasp", "retract"] {
        let episodes = summary["train_episodes_by_stage"][head]
            .as_u64()
            .ok_or_else(|| {
                format!(
                    "{}: train_episodes_by_stage.{head} missing",
                    summary_path.display()
                )
            })?;
        stages.push(StageResult {
            head: head.into(),
            episodes: episodes as usize,
            rolling_success: 0.0,
            saturated: true,
        });
    }
    Ok((checkpoint, stages))
}

/// summary.json (field names fixed by the trainer issue).
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub task: String,
    pub object: String,
    pub strategy: String,
    pub reward: String,
    pub seed: u64,
    pub threads: usize,
    pub train_episodes_total: usize,
    pub train_episodes_by_stage: StageEpisodes,
    pub eval_episodes: usize,
    pub eval_success_rate: f64,
    pub eval_ci95: [f64; 2],
    pub eval_success_rate_int8: f64,
    /// The learnt behaviours sequenced by the expert's phase logic, before the choreographer.
    pub behaviours_expert_sequenced_success: Option<f64>,
    pub sim_faults: usize,
    pub blob_bytes_f32: usize,
    pub blob_bytes_int8: usize,
    pub wall_clock_s: f64,
    /// Simulator time of every episode this run simulated (training and evaluation),
    /// summed over threads; `env_time_s / wall_clock_s` is the environment's share.
    pub env_time_s: f64,
    /// The training episodes' part of `env_time_s`.
    pub train_env_time_s: f64,
    /// Wall-clock spent in periodic and final evaluations (included in wall_clock_s).
    pub eval_wall_s: f64,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct StageEpisodes {
    pub approach: usize,
    pub grasp: usize,
    pub retract: usize,
    pub end_to_end: usize,
    pub choreographer: usize,
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), String> {
    let text = serde_json::to_string_pretty(value).map_err(|e| e.to_string())?;
    atomic_file::write(path, format!("{text}\n").as_bytes()).map_err(|e| e.to_string())
}

fn meta(config: &RunConfig, kind: ModelKind) -> Meta {
    let mut meta = Meta::untrained(config.task.name(), config.object.name(), OBS_CLIP);
    meta.model_kind = Some(kind.name().to_string());
    meta.training = serde_json::to_value(config).unwrap_or(serde_json::Value::Null);
    meta.seeds = serde_json::json!({ "run": config.seed });
    meta
}

fn blob_of(
    model: &Model,
    kind: ModelKind,
    config: &RunConfig,
    precision: Precision,
) -> Result<(Checkpoint, Vec<u8>), String> {
    let checkpoint = model.checkpoint(kind, meta(config, kind))?;
    let blob = export::encode(&checkpoint, precision).map_err(|e| e.to_string())?;
    Ok((checkpoint, blob))
}

/// The metrics.csv cell of the periodic evaluation made after `episode` (empty if none).
fn eval_cell(evaluations: &[(usize, f64)], episode: usize) -> String {
    evaluations
        .iter()
        .find(|e| e.0 == episode)
        .map(|e| e.1.to_string())
        .unwrap_or_default()
}

/// Runs the whole pipeline and returns the summary.
pub fn run_all(config: &RunConfig) -> Result<Summary, String> {
    let wall = Instant::now();
    let out = &config.out;
    for dir in [out.clone(), out.join("checkpoints"), out.join("plots")] {
        std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    let snapshot = if config.resume {
        resume_snapshot(config)?
    } else {
        None
    };
    write_json(&out.join("config.json"), config)?;
    let earlier_wall_s = snapshot.as_ref().map_or(0.0, |s| s.progress.wall_clock_s);
    let scene = Scene::load(config.object).map_err(|e| e.to_string())?;
    let expert = Expert::new(
        config.object,
        scene.initial().height_offset,
        ExpertConfig::default(),
    );
    // (wall seconds, simulator thread-seconds) spent in evaluations.
    let eval_time = std::sync::Mutex::new(snapshot.as_ref().map_or((0.0, 0.0), |s| {
        (s.progress.eval_wall_s, s.progress.eval_env_time_s)
    }));
    // Writes a resume checkpoint; the test seam `halt_after` stops the run right after it.
    let save_checkpoint =
        |bc: BcProgress, choreo: Option<ChoreoProgress>, tensors: Tensors| -> Result<(), String> {
            let episodes = bc.episodes_used + choreo.as_ref().map_or(0, |c| c.episodes);
            let (eval_wall_s, eval_env_time_s) = eval_time.lock().map(|t| *t).unwrap_or((0.0, 0.0));
            let snapshot = Snapshot {
                progress: Progress {
                    version: resume::VERSION,
                    config: serde_json::to_value(config).map_err(|e| e.to_string())?,
                    wall_clock_s: earlier_wall_s + wall.elapsed().as_secs_f64(),
                    eval_wall_s,
                    eval_env_time_s,
                    bc,
                    choreo,
                },
                tensors,
            };
            snapshot.save(&out.join(resume::FILE))?;
            match config.halt_after {
                Some(n) if episodes >= n => Err(format!(
                    "halted after the checkpoint at {episodes} training episodes"
                )),
                _ => Ok(()),
            }
        };
    let timed_eval = |blob: &[u8],
                      sequencing: Sequencing,
                      episodes: usize,
                      threads: usize|
     -> Result<EvalReport, String> {
        let t = Instant::now();
        let r = evaluate_blob(
            &scene,
            config.task,
            blob,
            sequencing,
            config.seed,
            episodes,
            0,
            threads,
        );
        if let (Ok(mut total), Ok(report)) = (eval_time.lock(), &r) {
            total.0 += t.elapsed().as_secs_f64();
            total.1 += report.env_time_s;
        }
        r
    };

    let earlier = match &config.behaviours_from {
        Some(dir) => Some(earlier_behaviours(dir)?),
        None => None,
    };
    let setup = BcSetup {
        scene: &scene,
        task: config.task,
        strategy: config.strategy,
        config: config.bc.clone(),
        expert,
        seed: config.seed,
    };
    let mut bc = match (&snapshot, &earlier) {
        (Some(snapshot), _) => {
            let stage_adam = match snapshot.progress.bc.stage {
                Some(_) => Some(resume::take_adam(snapshot, BC_ADAM_PREFIX)?),
                None => None,
            };
            BcTrainer::restore(
                setup,
                Model::from_named(&snapshot.tensors)?,
                &snapshot.progress.bc,
                &snapshot.tensors,
                stage_adam,
            )?
        }
        (None, Some((checkpoint, stages))) => {
            BcTrainer::from_checkpoint(setup, checkpoint, stages.clone())?
        }
        (None, None) => BcTrainer::new(setup)?,
    };
    let bc_eval = |model: &Model, head: Head| -> Result<f64, String> {
        let (kind, sequencing) = match head {
            Head::EndToEnd => (ModelKind::EndToEnd, Sequencing::Head(Head::EndToEnd)),
            _ => (ModelKind::Behaviours, Sequencing::Expert(expert)),
        };
        let (_, blob) = blob_of(model, kind, config, Precision::F32)?;
        Ok(timed_eval(
            &blob,
            sequencing,
            config.periodic_eval_episodes,
            config.threads,
        )?
        .success_rate)
    };
    let bc_checkpoint = |trainer: &BcTrainer,
                         stage: Option<(&StageCursor, &ResumableAdamW)>|
     -> Result<(), String> {
        let mut tensors: Tensors = trainer
            .model
            .named_tensors()
            .map_err(|e| e.to_string())?
            .into_iter()
            .collect();
        tensors.extend(trainer.dataset_tensors().map_err(|e| e.to_string())?);
        if let Some((_, opt)) = stage {
            let state = opt.state().map_err(|e| e.to_string())?;
            resume::put_adam(&mut tensors, BC_ADAM_PREFIX, &state)?;
        }
        save_checkpoint(trainer.progress(stage.map(|s| s.0)), None, tensors)
    };
    if earlier.is_none() {
        bc.train(&BcHooks {
            eval_every: config.eval_every,
            eval: Some(&bc_eval),
            checkpoint_every: config.checkpoint_every,
            checkpoint: Some(&bc_checkpoint),
        })?;
    }

    let mut stages = StageEpisodes::default();
    for s in &bc.stages {
        match s.head.as_str() {
            "approach" => stages.approach = s.episodes,
            "grasp" => stages.grasp = s.episodes,
            "retract" => stages.retract = s.episodes,
            _ => stages.end_to_end = s.episodes,
        }
    }
    let mut env_time_s = bc.env_time_s;
    let mut metrics = String::from(
        "stage,episode,train_success,rolling_success,loss,eval_success,admissible_share\n",
    );
    let bc_evaluations: Vec<(usize, f64)> = bc.evaluations.iter().map(|e| (e.0, e.2)).collect();
    for l in &bc.log {
        let eval = eval_cell(&bc_evaluations, l.episode);
        let _ = writeln!(
            metrics,
            "{},{},{},{:.4},{:.6},{eval},",
            l.stage,
            l.episode,
            u8::from(l.stage_success),
            l.rolling_success,
            l.loss
        );
    }
    let mut plot_series: Vec<Series> = Vec::new();
    for &head in config.strategy.stages() {
        let points: Vec<(f64, f64)> = bc
            .log
            .iter()
            .filter(|l| l.stage == head.name())
            .map(|l| (l.episode as f64, l.rolling_success))
            .collect();
        plot_series.push(Series {
            name: format!("{} (rolling)", head.name()),
            points,
        });
    }

    let (kind, sequencing, behaviours_success) = if config.strategy == Strategy::EndToEnd {
        (ModelKind::EndToEnd, Sequencing::Head(Head::EndToEnd), None)
    } else {
        let (checkpoint, blob) = blob_of(&bc.model, ModelKind::Behaviours, config, Precision::F32)?;
        checkpoint
            .save(
                &out.join("checkpoints/behaviours.safetensors"),
                &out.join("checkpoints/behaviours.json"),
            )
            .map_err(|e| e.to_string())?;
        let composed = timed_eval(
            &blob,
            Sequencing::Expert(expert),
            config.periodic_eval_episodes.max(100),
            config.threads,
        )?;
        if !config.choreographer {
            (
                ModelKind::Behaviours,
                Sequencing::Expert(expert),
                Some(composed.success_rate),
            )
        } else {
            let choreo_eval = |model: &Model| -> Result<f64, String> {
                let (_, blob) = blob_of(model, ModelKind::Deployed, config, Precision::F32)?;
                Ok(timed_eval(
                    &blob,
                    Sequencing::Arbiter,
                    config.periodic_eval_episodes,
                    config.threads,
                )?
                .success_rate)
            };
            let mut a3c_config = config.a3c.clone();
            a3c_config.reward = config.reward;
            let bc_progress = bc.progress(None);
            let bc_tensors = bc.dataset_tensors().map_err(|e| e.to_string())?;
            let choreo_checkpoint =
                |progress: &ChoreoProgress, mut tensors: Tensors| -> Result<(), String> {
                    tensors.extend(bc.model.named_tensors().map_err(|e| e.to_string())?);
                    tensors.extend(bc_tensors.iter().cloned());
                    save_checkpoint(bc_progress.clone(), Some(progress.clone()), tensors)
                };
            let choreo = a3c::train(
                &scene,
                config.task,
                &expert,
                &bc.model,
                &a3c_config,
                config.seed,
                bc.episodes_used,
                config.threads,
                &A3cHooks {
                    eval_every: config.eval_every,
                    eval: Some(&choreo_eval),
                    checkpoint_every: config.checkpoint_every,
                    checkpoint: Some(&choreo_checkpoint),
                },
                snapshot.as_ref(),
            )?;
            stages.choreographer = choreo.episodes;
            env_time_s += choreo.env_time_s;
            for l in &choreo.log {
                let eval = eval_cell(&choreo.evaluations, l.episode);
                let _ = writeln!(
                    metrics,
                    "choreographer,{},{},{:.4},{:.6},{eval},{:.3}",
                    l.episode,
                    u8::from(l.success),
                    l.rolling_success,
                    l.loss,
                    l.admissible_share
                );
            }
            plot_series.push(Series {
                name: "choreographer (rolling)".into(),
                points: choreo
                    .log
                    .iter()
                    .map(|l| (l.episode as f64, l.rolling_success))
                    .collect(),
            });
            (
                ModelKind::Deployed,
                Sequencing::Arbiter,
                Some(composed.success_rate),
            )
        }
    };
    let mut eval_points: Vec<(f64, f64)> =
        bc.evaluations.iter().map(|e| (e.0 as f64, e.2)).collect();
    if !eval_points.is_empty() {
        eval_points.sort_by(|a, b| a.0.total_cmp(&b.0));
        plot_series.push(Series {
            name: "periodic eval".into(),
            points: eval_points,
        });
    }

    let checkpoint = bc.model.checkpoint(kind, meta(config, kind))?;
    checkpoint
        .save(
            &out.join("checkpoints/policy.safetensors"),
            &out.join("checkpoints/policy.json"),
        )
        .map_err(|e| e.to_string())?;
    let blob_f32 = export::write_blob(&checkpoint, Precision::F32, &out.join("policy-f32.blob"))
        .map_err(|e| e.to_string())?;
    let blob_int8 = export::write_blob(&checkpoint, Precision::Int8, &out.join("policy-int8.blob"))
        .map_err(|e| e.to_string())?;
    let final_eval = timed_eval(
        &blob_f32,
        sequencing,
        config.final_eval_episodes,
        config.threads,
    )?;
    let int8_eval = timed_eval(
        &blob_int8,
        sequencing,
        config.final_eval_episodes,
        config.threads,
    )?;

    atomic_file::write(&out.join("metrics.csv"), metrics.as_bytes()).map_err(|e| e.to_string())?;
    let title = format!(
        "{} / {} / {}: success vs training episodes",
        config.task.name(),
        config.object.name(),
        config.strategy.name()
    );
    let svg = line_plot(&title, "training episodes", "success rate", &plot_series);
    atomic_file::write(&out.join("plots/success.svg"), svg.as_bytes())
        .map_err(|e| e.to_string())?;

    let total: usize =
        stages.approach + stages.grasp + stages.retract + stages.end_to_end + stages.choreographer;
    let (eval_wall_s, eval_env_time_s) = eval_time.lock().map(|t| *t).unwrap_or((0.0, 0.0));
    let summary = Summary {
        task: config.task.name().into(),
        object: config.object.name().into(),
        strategy: config.strategy.name().into(),
        reward: format!("{:?}", config.reward).to_lowercase(),
        seed: config.seed,
        threads: config.threads,
        train_episodes_total: total,
        train_episodes_by_stage: stages,
        eval_episodes: final_eval.episodes,
        eval_success_rate: final_eval.success_rate,
        eval_ci95: final_eval.ci95,
        eval_success_rate_int8: int8_eval.success_rate,
        behaviours_expert_sequenced_success: behaviours_success,
        sim_faults: final_eval.sim_faults,
        blob_bytes_f32: blob_f32.len(),
        blob_bytes_int8: blob_int8.len(),
        wall_clock_s: earlier_wall_s + wall.elapsed().as_secs_f64(),
        env_time_s: env_time_s + eval_env_time_s,
        train_env_time_s: env_time_s,
        eval_wall_s,
    };
    write_json(&out.join("summary.json"), &summary)?;
    Ok(summary)
}
