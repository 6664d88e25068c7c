//! Behaviour cloning of the reactive behaviours, DAgger-style (paper section III-B, Table I).
//!
//! While behaviour `b` is trained, the expert's phase logic sequences the episode; in `b`'s
//! phase the learner acts (tanh of its mean, as deployed; sampling is an option), in the
//! other phases the expert acts (or, for the sequential strategies, the already-learnt
//! networks of earlier phases). The expert labels every visited state with the action of
//! the behaviour whose phase it is, so each behaviour's dataset grows with the learner's
//! own state distribution. After every episode the current behaviour takes a few Adam
//! steps on ‖π(s) − a*‖².
//!
//! Read top to bottom: [`config`] (strategies, hyperparameters, the stopping rule),
//! `episode` (one DAgger episode and its labels), `update` (datasets and gradient steps),
//! [`checkpoint`] (resume state); the trainer below runs the stages.

pub mod checkpoint;
pub mod config;
mod episode;
mod pipeline;
mod update;

use candle_nn::ParamsAdamW;
use policy_core::arch::{Head, OBS_DIM, Part};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sim_harness::conditions::{Perturbation, Profile};
use sim_harness::seeds::train_episode_seed;
use sim_harness::{FetchEnv, Scene, Task};

pub use checkpoint::{BcProgress, StageCursor};
pub use config::{BcConfig, Strategy};
pub use pipeline::{HeadsCheck, PIPELINE};

use crate::error::{Result, TrainError};
use crate::expert::{Expert, Input};
use crate::model::Model;
use crate::optim::ResumableAdamW;
use crate::resume::Tensors;
use crate::stopping::Verdict;
use crate::training_conditions::TrainingConditions;
use checkpoint::PendingStage;
use episode::Dagger;
use update::{Datasets, FeatureCache, Update, normaliser};

/// One logged training episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeLog {
    pub stage: String,
    /// Training episodes used so far, all stages.
    pub episode: usize,
    pub stage_success: bool,
    pub rolling_success: f64,
    pub loss: f32,
}

/// Per-stage outcome.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StageResult {
    pub head: String,
    pub episodes: usize,
    pub rolling_success: f64,
    pub saturated: bool,
}

/// Evaluates the current model deterministically (success rate), given the stage's head.
pub type EvalHook<'a> = &'a (dyn Fn(&Model, Head) -> Result<f64> + Sync);

/// Writes a resume checkpoint from the trainer's record and tensors.
pub type CheckpointHook<'a> = &'a dyn Fn(BcProgress, Tensors) -> Result<()>;

/// Behaviour cloning's periodic evaluation and checkpoint (a checkpoint is also written
/// at the end of every stage when `checkpoint_every` is not 0).
pub type BcHooks<'a> = crate::hooks::Hooks<EvalHook<'a>, CheckpointHook<'a>>;

/// What every behaviour-cloning trainer is built from.
#[derive(Clone)]
pub struct BcSetup<'a> {
    pub scene: &'a Scene,
    pub task: Task,
    pub strategy: Strategy,
    pub config: BcConfig,
    pub expert: Expert,
    pub seed: u64,
    /// The conditions training episodes run under (the learner sees the profile's sensor
    /// output; the expert labels from the true state).
    pub profile: Profile,
    /// What happens to the pipeline stage's episodes on top of the profile (knocks).
    pub perturbation: Perturbation,
    /// The share of training episodes under the profile's ideal counterpart instead.
    pub ideal_share: f64,
}

/// Behaviour cloning state for one run.
pub struct BcTrainer {
    pub task: Task,
    pub strategy: Strategy,
    pub config: BcConfig,
    pub expert: Expert,
    pub model: Model,
    env: FetchEnv,
    conditions: TrainingConditions,
    /// Knocks (or none) in the pipeline stage's episodes; the per-head stages, which
    /// also train the shared features, stay unperturbed.
    perturbation: Perturbation,
    rng: ChaCha8Rng,
    seed: u64,
    data: Datasets,
    /// The frozen extractor's features of `data`'s inputs.
    features: FeatureCache,
    /// Training episodes used so far (every stage, warm-up included).
    pub episodes_used: usize,
    /// Seconds spent inside the simulator.
    pub env_time_s: f64,
    pub log: Vec<EpisodeLog>,
    pub stages: Vec<StageResult>,
    /// Heads whose training has finished (the sequential strategies drive their phases).
    learnt: Vec<Head>,
    /// (training episodes, stage, deterministic success) from the periodic evaluations.
    pub evaluations: Vec<(usize, String, f64)>,
    /// Set when restored from a checkpoint taken inside a stage.
    pending: Option<PendingStage>,
    /// In the pipeline stage: every learnt head drives its own phase.
    composing: bool,
    /// The pipeline stage's last verdict on the expert-sequenced heads (what it stopped
    /// on, or its last refusal).
    pub heads_evidence: Option<Verdict>,
}

/// A stage being trained: its head, optimiser and progress.
struct Stage {
    head: Head,
    frozen: bool,
    opt: ResumableAdamW,
    /// `episodes_used` when the stage began.
    start: usize,
    recent: Vec<bool>,
}

impl BcTrainer {
    /// A trainer around `model` with empty datasets and logs.
    fn with_model(setup: BcSetup, model: Model, rng: ChaCha8Rng) -> Result<BcTrainer> {
        let BcSetup {
            scene,
            task,
            strategy,
            config,
            expert,
            seed,
            profile,
            perturbation,
            ideal_share,
        } = setup;
        let conditions = TrainingConditions::new(&profile, ideal_share, scene.object());
        let env = FetchEnv::new(scene, task, sim_harness::RewardKind::Sparse)?;
        Ok(BcTrainer {
            task,
            strategy,
            config,
            expert,
            model,
            env,
            conditions,
            perturbation,
            rng,
            seed,
            data: Datasets::default(),
            features: FeatureCache::default(),
            episodes_used: 0,
            env_time_s: 0.0,
            log: Vec::new(),
            stages: Vec::new(),
            learnt: Vec::new(),
            evaluations: Vec::new(),
            pending: None,
            composing: false,
            heads_evidence: None,
        })
    }

    /// Runs the warm-up expert episodes and initialises the model.
    ///
    /// # Errors
    /// A tensor or simulator error.
    pub fn new(setup: BcSetup) -> Result<BcTrainer> {
        let seed = setup.seed;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // The model is re-created after warm-up with the measured normaliser; the draw
        // order stays fixed so the run is reproducible.
        let placeholder = Model::new(
            &mut ChaCha8Rng::seed_from_u64(seed),
            &[0.0; OBS_DIM],
            &[1.0; OBS_DIM],
        )?;
        let mut trainer = BcTrainer::with_model(setup, placeholder, ChaCha8Rng::seed_from_u64(0))?;
        for _ in 0..trainer.config.warmup_episodes {
            trainer.episode(None)?;
        }
        let inputs: Vec<Input> = trainer
            .data
            .per_head
            .iter()
            .flatten()
            .map(|(x, _)| *x)
            .collect();
        let (mean, std) = normaliser(&inputs);
        trainer.model = Model::new(&mut rng, &mean, &std)?;
        trainer.rng = rng;
        Ok(trainer)
    }

    /// A trainer whose behaviours were learnt by an earlier run (`trainer choreographer
    /// --from`): the model comes from `checkpoint`, and `stages` records the earlier run's
    /// episodes so budgets keep counting them.
    ///
    /// # Errors
    /// A tensor or simulator error, or a checkpoint that does not fit the model.
    pub fn from_checkpoint(
        setup: BcSetup,
        checkpoint: &export::Checkpoint,
        stages: Vec<StageResult>,
    ) -> Result<BcTrainer> {
        let mut rng = ChaCha8Rng::seed_from_u64(setup.seed);
        let mut model = Model::new(&mut rng, &[0.0; OBS_DIM], &[1.0; OBS_DIM])?;
        model.load_checkpoint(checkpoint)?;
        let strategy = setup.strategy;
        let mut trainer = BcTrainer::with_model(setup, model, rng)?;
        trainer.episodes_used = stages.iter().map(|s| s.episodes).sum();
        trainer.learnt = strategy.stages().to_vec();
        trainer.stages = stages;
        Ok(trainer)
    }

    /// Trains every stage of the strategy that is not learnt yet, then the pipeline stage
    /// (judged by `check`; without one it stops on its rolling window alone).
    ///
    /// # Errors
    /// A tensor, simulator or hook error.
    pub fn train(&mut self, hooks: &BcHooks, check: Option<HeadsCheck>) -> Result<()> {
        for &head in self.strategy.stages() {
            if !self.learnt.contains(&head) {
                self.train_stage(head, hooks)?;
            }
        }
        if !self.stages.iter().any(|s| s.head == PIPELINE) {
            self.train_pipeline(hooks, check)?;
        }
        Ok(())
    }

    /// Adam as every behaviour-cloning stage uses it.
    fn adam_params(&self) -> ParamsAdamW {
        ParamsAdamW {
            lr: self.config.learning_rate,
            weight_decay: 0.0,
            ..ParamsAdamW::default()
        }
    }

    /// The optimiser and progress of `head`'s stage: fresh, or the stage a restored
    /// checkpoint was taken in.
    fn begin_stage(&mut self, head: Head) -> Result<Stage> {
        let frozen = self.strategy.freezes() && head != Head::Approach;
        let mut vars = self.model.part_vars(Part::Head(head));
        if !frozen {
            vars.extend(self.model.part_vars(Part::Features));
        }
        let mut opt = ResumableAdamW::new(vars, self.adam_params())?;
        let (start, recent) = match self.pending.take() {
            None => (self.episodes_used, Vec::new()),
            Some(p) if p.cursor.head == head.name() => {
                opt.restore(&p.adam)?;
                (p.cursor.start, p.cursor.recent)
            }
            Some(p) => {
                return Err(TrainError::Restore(format!(
                    "the checkpoint was taken inside stage {}, not {}",
                    p.cursor.head,
                    head.name()
                )));
            }
        };
        Ok(Stage {
            head,
            frozen,
            opt,
            start,
            recent,
        })
    }

    /// Trains one head until its rolling success saturates or its budget is spent
    /// (continuing the stage a restored checkpoint was taken in).
    ///
    /// # Errors
    /// A tensor, simulator or hook error, or a restored checkpoint taken in another stage.
    pub fn train_stage(&mut self, head: Head, hooks: &BcHooks) -> Result<()> {
        let mut stage = self.begin_stage(head)?;
        let bar = crate::progress::stage_bar(head.name(), self.config.stage_budget);
        bar.set_position(stage.recent.len() as u64);
        let warmup_in_stage = if head == self.strategy.stages()[0] {
            self.config.warmup_episodes
        } else {
            0
        };
        let mut saturated = false;
        while self.episodes_used - stage.start + warmup_in_stage < self.config.stage_budget {
            let rolling = self.stage_episode(&mut stage)?;
            crate::progress::tick(&bar, rolling);
            if let Some(eval) = hooks.eval_due(self.episodes_used) {
                let success = eval(&self.model, head)?;
                self.evaluations
                    .push((self.episodes_used, head.name().into(), success));
            }
            let window = &stage.recent[stage.recent.len().saturating_sub(self.config.window)..];
            if self.config.saturated(window) {
                saturated = true;
                break;
            }
            if let Some(checkpoint) = hooks.checkpoint_due(self.episodes_used) {
                let cursor = StageCursor {
                    head: head.name().into(),
                    start: stage.start,
                    recent: stage.recent.clone(),
                };
                checkpoint(
                    self.progress(Some(&cursor)),
                    self.checkpoint_tensors(Some(&stage.opt))?,
                )?;
            }
        }
        bar.abandon();
        self.stages.push(StageResult {
            head: head.name().into(),
            episodes: self.episodes_used - stage.start + warmup_in_stage,
            rolling_success: self.log.last().map_or(0.0, |l| l.rolling_success),
            saturated,
        });
        self.learnt.push(head);
        if let Some(checkpoint) = hooks.checkpoint.filter(|_| hooks.checkpoint_every > 0) {
            checkpoint(self.progress(None), self.checkpoint_tensors(None)?)?;
        }
        Ok(())
    }

    /// One episode of `stage` and its gradient steps, logged; returns the rolling success.
    fn stage_episode(&mut self, stage: &mut Stage) -> Result<f64> {
        let success = self.episode(Some(stage.head))?;
        let update = Update {
            model: &self.model,
            config: &self.config,
            head: stage.head,
            frozen: stage.frozen,
        };
        let data = &self.data.per_head[stage.head.index()];
        let loss = update.run(data, &mut self.features, &mut self.rng, &mut stage.opt)?;
        stage.recent.push(success);
        let window = &stage.recent[stage.recent.len().saturating_sub(self.config.window)..];
        let rolling = window.iter().filter(|s| **s).count() as f64 / window.len() as f64;
        self.log.push(EpisodeLog {
            stage: stage.head.name().into(),
            episode: self.episodes_used,
            stage_success: success,
            rolling_success: rolling,
            loss,
        });
        Ok(rolling)
    }

    /// One training episode (the run's next training seed); `stage` None is a pure expert
    /// (warm-up) episode. Returns whether the stage's behaviour succeeded.
    fn episode(&mut self, stage: Option<Head>) -> Result<bool> {
        let seed = train_episode_seed(self.seed, self.episodes_used);
        self.episodes_used += 1;
        let agent = Dagger::new(
            &self.model,
            &self.expert,
            self.strategy,
            &self.learnt,
            stage,
            (self.config.explore, self.composing),
            &mut self.rng,
            &mut self.data,
        );
        let knock_share = match (self.composing, self.perturbation) {
            (true, Perturbation::Knock) => 1.0,
            _ => 0.0,
        };
        let conditions = self.conditions.episode(seed, knock_share);
        let (success, env_time_s) = agent.run(&mut self.env, seed, conditions)?;
        self.env_time_s += env_time_s;
        Ok(success)
    }
}
