//! What a run leaves besides checkpoints: metrics.csv, plots/success.svg, summary.json.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::a3c::ChoreoResult;
use crate::bc::{BcTrainer, StageResult};
use crate::error::{Result, TrainError};
use crate::evaluate::EvalReport;
use crate::plot::{Series, line_plot};
use crate::stopping::Verdict;

use super::RunConfig;
use super::record::Checkpointer;
use super::stages::Shipped;

/// Whether a run met every target it verifies (summary.json `status`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RunStatus {
    Ok,
    Failed,
}

/// The stage whose verification a failed run did not pass, and what it reached.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StageFailure {
    /// `behaviours`, `choreographer` or `final-evaluation`.
    pub stage: String,
    /// What the stage reached against its target, for a person.
    pub reached: String,
}

/// What a run shipped and how it did on the final evaluation (absent from a run that
/// failed before it shipped).
#[derive(Clone, Debug, Serialize)]
pub struct ShippedFigures {
    /// The final evaluation of the f32 blob: episodes, success, Wilson interval.
    pub eval_episodes: usize,
    pub eval_success_rate: f64,
    pub eval_ci95: [f64; 2],
    pub eval_success_rate_int8: f64,
    /// The int8 blob on the final episodes knocked after the lift (runs whose
    /// choreographer trained on knocks): success and Wilson interval.
    pub eval_knocked_success_rate_int8: Option<f64>,
    pub eval_knocked_ci95_int8: Option<[f64; 2]>,
    /// The final f32 success lies in the choreographer evidence's 95 % interval.
    pub final_inside_evidence: Option<bool>,
    pub sim_faults: usize,
    pub blob_bytes_f32: usize,
    pub blob_bytes_int8: usize,
}

/// summary.json (field names fixed by the trainer issue).
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// `ok`, or `failed` with the stage in `failure`.
    pub status: RunStatus,
    pub failure: Option<StageFailure>,
    pub task: String,
    pub object: String,
    pub strategy: String,
    pub reward: String,
    pub seed: u64,
    pub threads: usize,
    /// The conditions the run trained and was evaluated under (its `train_profile`).
    pub profile: sim_harness::conditions::Profile,
    /// What happened to its training episodes on top of the profile (`--train-perturb`).
    pub train_perturbation: sim_harness::conditions::Perturbation,
    /// The share of training episodes under the profile's ideal counterpart
    /// (`--ideal-share`).
    pub ideal_share: f64,
    /// The share of the choreographer's training episodes that were knocked
    /// (`--choreographer-knocks`).
    pub choreographer_knocks: f64,
    /// Every training episode, warm-up included (the sum of `train_episodes_by_stage`).
    pub train_episodes_total: usize,
    pub train_episodes_by_stage: StageEpisodes,
    #[serde(flatten)]
    pub shipped: Option<ShippedFigures>,
    /// The learnt behaviours sequenced by the expert's phase logic, before the choreographer,
    /// on the final evaluation's episodes (what the choreographer can at best ship).
    pub behaviours_expert_sequenced_success: Option<f64>,
    pub behaviours_expert_sequenced_episodes: Option<usize>,
    pub behaviours_expert_sequenced_ci95: Option<[f64; 2]>,
    /// What the pipeline stage stopped on (or its last refusal): a deterministic
    /// expert-sequenced evaluation on episodes independent of the final ones.
    pub heads_evidence: Option<Verdict>,
    /// The expert-sequenced success above lies in the heads evidence's 95 % interval.
    pub heads_inside_evidence: Option<bool>,
    /// The evaluation the shipped arbiter was chosen on (its stop, or the best lower bound
    /// when the budget ran out), on episodes independent of the final ones.
    pub choreographer_evidence: Option<Verdict>,
    pub wall_clock_s: f64,
    /// Wall-clock before the final evaluation: training with its stopping evidence.
    pub train_wall_clock_s: f64,
    /// Simulator time of every episode this run simulated (training and evaluation),
    /// summed over threads; `env_time_s / wall_clock_s` is the environment's share.
    pub env_time_s: f64,
    /// The training episodes' part of `env_time_s`.
    pub train_env_time_s: f64,
    /// Wall-clock spent in periodic and final evaluations (included in wall_clock_s).
    pub eval_wall_s: f64,
}

impl Summary {
    /// The summary of a run that shipped `shipped` (none: it failed before shipping) or
    /// failed with `failure`: its configuration, the training episodes by stage, what
    /// shipped and how it did, the expert-sequenced behaviours' success, and the clocks
    /// (`train_wall_clock_s`: the wall clock when training ended).
    pub fn new(
        config: &RunConfig,
        episodes: StageEpisodes,
        (shipped, failure): (Option<&Shipped>, Option<StageFailure>),
        evidence: &RunEvidence,
        (train_env_time_s, train_wall_clock_s): (f64, f64),
        clock: &Checkpointer,
    ) -> Summary {
        let eval_time = clock.eval_time();
        let behaviours = evidence.behaviours.as_ref();
        let inside = |verdict: Option<Verdict>, rate: Option<f64>| {
            verdict.zip(rate).map(|(v, r)| v.evidence.admits(r))
        };
        let heads_rate = behaviours.map(|b| b.success_rate);
        let shipped = shipped.map(|s| ShippedFigures {
            eval_episodes: s.f32_eval.episodes,
            eval_success_rate: s.f32_eval.success_rate,
            eval_ci95: s.f32_eval.ci95,
            eval_success_rate_int8: s.int8_eval.success_rate,
            eval_knocked_success_rate_int8: s.int8_knocked_eval.as_ref().map(|e| e.success_rate),
            eval_knocked_ci95_int8: s.int8_knocked_eval.as_ref().map(|e| e.ci95),
            final_inside_evidence: inside(evidence.choreographer, Some(s.f32_eval.success_rate)),
            sim_faults: s.f32_eval.sim_faults,
            blob_bytes_f32: s.f32_bytes,
            blob_bytes_int8: s.int8_bytes,
        });
        Summary {
            status: match failure {
                None => RunStatus::Ok,
                Some(_) => RunStatus::Failed,
            },
            failure,
            task: config.task.name().into(),
            object: config.object.name().into(),
            strategy: config.strategy.name().into(),
            reward: format!("{:?}", config.reward).to_lowercase(),
            seed: config.seed,
            threads: config.threads,
            profile: config.train_profile.clone(),
            train_perturbation: config.train_perturbation,
            ideal_share: config.ideal_share,
            choreographer_knocks: config.a3c.knock_share,
            train_episodes_total: episodes.total(),
            train_episodes_by_stage: episodes,
            shipped,
            behaviours_expert_sequenced_success: heads_rate,
            behaviours_expert_sequenced_episodes: behaviours.map(|b| b.episodes),
            behaviours_expert_sequenced_ci95: behaviours.map(|b| b.ci95),
            heads_evidence: evidence.heads,
            heads_inside_evidence: inside(evidence.heads, heads_rate),
            choreographer_evidence: evidence.choreographer,
            wall_clock_s: clock.wall_clock_s(),
            train_wall_clock_s,
            env_time_s: train_env_time_s + eval_time.env_s,
            train_env_time_s,
            eval_wall_s: eval_time.wall_s,
        }
    }
}

/// The evaluations a run's stages were judged on, for the summary.
#[derive(Clone, Debug, Default)]
pub struct RunEvidence {
    /// The final heads sequenced by the expert, on the final evaluation's episodes.
    pub behaviours: Option<EvalReport>,
    pub heads: Option<Verdict>,
    pub choreographer: Option<Verdict>,
}

/// Training episodes by stage (summary.json).
#[derive(Clone, Debug, Default, Serialize)]
pub struct StageEpisodes {
    pub approach: usize,
    pub grasp: usize,
    pub retract: usize,
    /// The pipeline stage after the heads ([`crate::bc::BcConfig::pipeline_budget`]).
    pub pipeline: usize,
    pub end_to_end: usize,
    pub choreographer: usize,
}

impl StageEpisodes {
    /// The behaviour-cloning stages' episodes (no choreographer yet).
    pub fn of_behaviours(stages: &[StageResult]) -> StageEpisodes {
        let mut out = StageEpisodes::default();
        for s in stages {
            match s.head.as_str() {
                "approach" => out.approach = s.episodes,
                "grasp" => out.grasp = s.episodes,
                "retract" => out.retract = s.episodes,
                crate::bc::PIPELINE => out.pipeline = s.episodes,
                _ => out.end_to_end = s.episodes,
            }
        }
        out
    }

    /// Every stage's episodes.
    pub fn total(&self) -> usize {
        self.approach
            + self.grasp
            + self.retract
            + self.pipeline
            + self.end_to_end
            + self.choreographer
    }
}

/// One row of metrics.csv. Numbers are formatted here (fixed decimals), so the file's
/// bytes do not depend on a float printer.
#[derive(Serialize)]
struct MetricsRow {
    stage: String,
    episode: usize,
    train_success: u8,
    rolling_success: String,
    loss: String,
    /// The periodic evaluation made after this episode (empty if none).
    eval_success: String,
    /// Choreographer only: share of admissible choices.
    admissible_share: String,
    /// Choreographer only: share of sampled choices that were the most likely one.
    greedy_share: String,
}

/// metrics.csv and the success plot, filled stage by stage.
#[derive(Default)]
pub struct Metrics {
    rows: Vec<MetricsRow>,
    series: Vec<Series>,
}

/// The metrics.csv cell of the periodic evaluation made after `episode` (empty if none).
fn eval_cell(evaluations: &[(usize, f64)], episode: usize) -> String {
    evaluations
        .iter()
        .find(|e| e.0 == episode)
        .map(|e| e.1.to_string())
        .unwrap_or_default()
}

impl Metrics {
    /// The behaviour-cloning episodes, one series per stage of `config`'s strategy.
    pub fn behaviours(&mut self, config: &RunConfig, bc: &BcTrainer) {
        let evaluations: Vec<(usize, f64)> = bc.evaluations.iter().map(|e| (e.0, e.2)).collect();
        self.rows.extend(bc.log.iter().map(|l| MetricsRow {
            stage: l.stage.clone(),
            episode: l.episode,
            train_success: u8::from(l.stage_success),
            rolling_success: format!("{:.4}", l.rolling_success),
            loss: format!("{:.6}", l.loss),
            eval_success: eval_cell(&evaluations, l.episode),
            admissible_share: String::new(),
            greedy_share: String::new(),
        }));
        let stages = config.strategy.stages().iter().map(|h| h.name());
        for stage in stages.chain([crate::bc::PIPELINE]) {
            let points: Vec<_> = bc
                .log
                .iter()
                .filter(|l| l.stage == stage)
                .map(|l| (l.episode as f64, l.rolling_success))
                .collect();
            if !points.is_empty() {
                self.series.push(Series {
                    name: format!("{stage} (rolling)"),
                    points,
                });
            }
        }
    }

    /// The choreographer's episodes.
    pub fn choreographer(&mut self, choreo: &ChoreoResult) {
        self.rows.extend(choreo.log.iter().map(|l| MetricsRow {
            stage: "choreographer".into(),
            episode: l.episode,
            train_success: u8::from(l.success),
            rolling_success: format!("{:.4}", l.rolling_success),
            loss: format!("{:.6}", l.loss),
            eval_success: eval_cell(&choreo.evaluations, l.episode),
            admissible_share: format!("{:.3}", l.admissible_share),
            greedy_share: format!("{:.3}", l.greedy_share),
        }));
        self.series.push(Series {
            name: "choreographer (rolling)".into(),
            points: choreo
                .log
                .iter()
                .map(|l| (l.episode as f64, l.rolling_success))
                .collect(),
        });
    }

    /// The behaviour-cloning periodic evaluations as one more plot series.
    pub fn periodic_evaluations(&mut self, bc: &BcTrainer) {
        let mut points: Vec<(f64, f64)> =
            bc.evaluations.iter().map(|e| (e.0 as f64, e.2)).collect();
        if !points.is_empty() {
            points.sort_by(|a, b| a.0.total_cmp(&b.0));
            self.series.push(Series {
                name: "periodic eval".into(),
                points,
            });
        }
    }

    /// Writes metrics.csv and plots/success.svg under `out`.
    ///
    /// # Errors
    /// A write error naming the file.
    pub fn write(&self, config: &RunConfig, out: &Path) -> Result<()> {
        crate::table::write_csv(&out.join("metrics.csv"), &self.rows)?;
        let title = format!(
            "{} / {} / {}: success vs training episodes",
            config.task.name(),
            config.object.name(),
            config.strategy.name()
        );
        let svg = line_plot(&title, "training episodes", "success rate", &self.series)?;
        Ok(atomic_file::write(
            &out.join("plots/success.svg"),
            svg.as_bytes(),
        )?)
    }
}

/// Writes `value` as pretty JSON (with a final newline) to `path`, atomically.
///
/// # Errors
/// An encoding or write error naming `path`.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(TrainError::json(path))?;
    Ok(atomic_file::write(path, format!("{text}\n").as_bytes())?)
}
