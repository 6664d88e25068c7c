//! Behaviour cloning of the reactive behaviours, DAgger-style (paper section III-B, Table I).
//!
//! While behaviour `b` is trained, the expert's phase logic sequences the episode; in `b`'s
//! phase the learner acts (tanh of its mean, as deployed; sampling is an option), in the other phases the expert
//! acts (or, for the sequential strategies, the already-learnt networks of earlier phases).
//! The expert labels every visited state with the action of the behaviour whose phase it
//! is, so each behaviour's dataset grows with the learner's own state distribution. After
//! every episode the current behaviour takes a few Adam steps on ‖π(s) − a*‖².

use candle_core::{Device, Tensor};
use candle_nn::ParamsAdamW;
use policy_core::arch::{ACTION_DIM, Behaviour, Head, OBS_DIM, Part};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use sim_harness::{FetchEnv, Scene, Task};

use crate::expert::{Action, Expert, Input};
use crate::model::{self, Model};
use crate::optim::{AdamState, ResumableAdamW};
use sim_harness::seeds::train_episode_seed;

/// The five strategies of the paper's Table I.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Strategy {
    Sequential,
    SequentialFreeze,
    Separate,
    SeparateFreeze,
    EndToEnd,
}

impl Strategy {
    pub const ALL: [Strategy; 5] = [
        Strategy::Sequential,
        Strategy::SequentialFreeze,
        Strategy::Separate,
        Strategy::SeparateFreeze,
        Strategy::EndToEnd,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Strategy::Sequential => "sequential",
            Strategy::SequentialFreeze => "sequential-freeze",
            Strategy::Separate => "separate",
            Strategy::SeparateFreeze => "separate-freeze",
            Strategy::EndToEnd => "end-to-end",
        }
    }

    fn freezes(self) -> bool {
        matches!(self, Strategy::SequentialFreeze | Strategy::SeparateFreeze)
    }

    fn sequential(self) -> bool {
        matches!(self, Strategy::Sequential | Strategy::SequentialFreeze)
    }

    /// The heads trained, in order.
    pub fn stages(self) -> &'static [Head] {
        match self {
            Strategy::EndToEnd => &[Head::EndToEnd],
            _ => &[Head::Approach, Head::Grasp, Head::Retract],
        }
    }
}

/// Behaviour-cloning hyperparameters, in one place.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct BcConfig {
    pub learning_rate: f64,
    pub batch_size: usize,
    /// Adam steps after each episode.
    pub updates_per_episode: usize,
    /// Pure-expert episodes that fix the observation normaliser and seed the datasets
    /// (counted in the first stage's budget).
    pub warmup_episodes: usize,
    /// A stage stops when its success over the last `window` episodes reaches `threshold`.
    pub window: usize,
    pub threshold: f64,
    /// Or when it has used this many episodes.
    pub stage_budget: usize,
    /// Sample the learner's actions in training rollouts (else tanh(mean), as deployed, so
    /// a stage's success is the deployed behaviour's success).
    pub explore: bool,
}

impl Default for BcConfig {
    fn default() -> Self {
        BcConfig {
            learning_rate: 1e-3,
            batch_size: 256,
            updates_per_episode: 40,
            warmup_episodes: 10,
            window: 30,
            threshold: 0.97,
            stage_budget: 400,
            explore: false,
        }
    }
}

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

/// Aggregated (input, expert label) pairs per head.
#[derive(Default)]
struct Datasets {
    per_head: [Vec<(Input, Action)>; Head::COUNT],
}

/// Where a stage in progress stands at a checkpoint (its optimiser state travels with it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StageCursor {
    pub head: String,
    /// `episodes_used` when the stage began.
    pub start: usize,
    /// Success of every stage episode so far (the rolling window is taken from it).
    pub recent: Vec<bool>,
}

/// Everything of a [`BcTrainer`] that is not a tensor, as a resume checkpoint stores it.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct BcProgress {
    pub episodes_used: usize,
    pub env_time_s: f64,
    pub log: Vec<EpisodeLog>,
    pub stages: Vec<StageResult>,
    pub learnt: Vec<String>,
    pub evaluations: Vec<(usize, String, f64)>,
    pub rng: ChaCha8Rng,
    /// The stage that was running, if the checkpoint was taken inside one.
    pub stage: Option<StageCursor>,
}

/// A stage to continue instead of starting: its cursor and optimiser state.
struct PendingStage {
    cursor: StageCursor,
    adam: AdamState,
}

/// What the periodic hooks of behaviour cloning are given.
pub struct BcHooks<'a> {
    /// Periodic deterministic evaluation every `eval_every` training episodes (0: off).
    pub eval_every: usize,
    pub eval: Option<EvalHook<'a>>,
    /// A resume checkpoint every `checkpoint_every` training episodes and at the end of
    /// every stage (0: off).
    pub checkpoint_every: usize,
    pub checkpoint: Option<CheckpointHook<'a>>,
}

/// Writes a resume checkpoint of the trainer; inside a stage it also gets the stage's
/// cursor and optimiser.
pub type CheckpointHook<'a> =
    &'a dyn Fn(&BcTrainer, Option<(&StageCursor, &ResumableAdamW)>) -> Result<(), String>;

/// Behaviour cloning state for one run.
pub struct BcTrainer {
    pub task: Task,
    pub strategy: Strategy,
    pub config: BcConfig,
    pub expert: Expert,
    pub model: Model,
    env: FetchEnv,
    rng: ChaCha8Rng,
    seed: u64,
    data: Datasets,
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
}

/// Evaluates the current model deterministically (success rate), given the stage's head.
pub type EvalHook<'a> = &'a (dyn Fn(&Model, Head) -> Result<f64, String> + Sync);

impl<'a> BcHooks<'a> {
    /// No evaluations, no checkpoints.
    pub fn none() -> BcHooks<'a> {
        BcHooks {
            eval_every: 0,
            eval: None,
            checkpoint_every: 0,
            checkpoint: None,
        }
    }

    /// Periodic evaluations only.
    pub fn eval(eval_every: usize, eval: EvalHook<'a>) -> BcHooks<'a> {
        BcHooks {
            eval_every,
            eval: Some(eval),
            ..BcHooks::none()
        }
    }
}

/// Mean and std of each input dimension over `inputs` (std floored to stay invertible).
fn normaliser(inputs: &[Input]) -> (Vec<f32>, Vec<f32>) {
    let n = inputs.len().max(1) as f64;
    let mut mean = vec![0.0f64; 28];
    for x in inputs {
        for (m, v) in mean.iter_mut().zip(x) {
            *m += f64::from(*v) / n;
        }
    }
    let mut var = vec![0.0f64; 28];
    for x in inputs {
        for ((s, v), m) in var.iter_mut().zip(x).zip(&mean) {
            *s += (f64::from(*v) - m).powi(2) / n;
        }
    }
    let std = var.iter().map(|v| (v.sqrt() as f32).max(1e-4)).collect();
    (mean.iter().map(|m| *m as f32).collect(), std)
}

fn candle_err(e: candle_core::Error) -> String {
    e.to_string()
}

/// What every behaviour-cloning trainer is built from.
#[derive(Clone)]
pub struct BcSetup<'a> {
    pub scene: &'a Scene,
    pub task: Task,
    pub strategy: Strategy,
    pub config: BcConfig,
    pub expert: Expert,
    pub seed: u64,
}

impl BcTrainer {
    /// A trainer around `model` with empty datasets and logs.
    fn with_model(setup: BcSetup, model: Model, rng: ChaCha8Rng) -> Result<BcTrainer, String> {
        let BcSetup {
            scene,
            task,
            strategy,
            config,
            expert,
            seed,
        } = setup;
        let env = FetchEnv::new(scene, task, sim_harness::RewardKind::Sparse)
            .map_err(|e| e.to_string())?;
        Ok(BcTrainer {
            task,
            strategy,
            config,
            expert,
            model,
            env,
            rng,
            seed,
            data: Datasets::default(),
            episodes_used: 0,
            env_time_s: 0.0,
            log: Vec::new(),
            stages: Vec::new(),
            learnt: Vec::new(),
            evaluations: Vec::new(),
            pending: None,
        })
    }

    /// Runs the warm-up expert episodes and initialises the model.
    pub fn new(setup: BcSetup) -> Result<BcTrainer, String> {
        let seed = setup.seed;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // The model is re-created after warm-up with the measured normaliser; the draw
        // order stays fixed so the run is reproducible.
        let placeholder = Model::new(&mut ChaCha8Rng::seed_from_u64(seed), &[0.0; 28], &[1.0; 28])
            .map_err(candle_err)?;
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
        trainer.model = Model::new(&mut rng, &mean, &std).map_err(candle_err)?;
        trainer.rng = rng;
        Ok(trainer)
    }

    /// A trainer whose behaviours were learnt by an earlier run (`trainer choreographer
    /// --from`): the model comes from `checkpoint`, and `stages` records the earlier run's
    /// episodes so budgets keep counting them.
    pub fn from_checkpoint(
        setup: BcSetup,
        checkpoint: &export::Checkpoint,
        stages: Vec<StageResult>,
    ) -> Result<BcTrainer, String> {
        let mut rng = ChaCha8Rng::seed_from_u64(setup.seed);
        let mut model = Model::new(&mut rng, &[0.0; 28], &[1.0; 28]).map_err(candle_err)?;
        model.load_checkpoint(checkpoint).map_err(candle_err)?;
        let strategy = setup.strategy;
        let mut trainer = BcTrainer::with_model(setup, model, rng)?;
        trainer.episodes_used = stages.iter().map(|s| s.episodes).sum();
        trainer.learnt = strategy.stages().to_vec();
        trainer.stages = stages;
        Ok(trainer)
    }

    /// Trains every stage of the strategy that is not learnt yet.
    pub fn train(&mut self, hooks: &BcHooks) -> Result<(), String> {
        for &head in self.strategy.stages() {
            if !self.learnt.contains(&head) {
                self.train_stage(head, hooks)?;
            }
        }
        Ok(())
    }

    /// Trains one head until its rolling success saturates or its budget is spent
    /// (continuing the stage a restored checkpoint was taken in).
    pub fn train_stage(&mut self, head: Head, hooks: &BcHooks) -> Result<(), String> {
        let frozen = self.strategy.freezes() && head != Head::Approach;
        let mut vars = self.model.part_vars(Part::Head(head));
        if !frozen {
            vars.extend(self.model.part_vars(Part::Features));
        }
        let params = ParamsAdamW {
            lr: self.config.learning_rate,
            weight_decay: 0.0,
            ..ParamsAdamW::default()
        };
        let mut opt = ResumableAdamW::new(vars, params).map_err(candle_err)?;
        let (start, mut recent) = match self.pending.take() {
            None => (self.episodes_used, Vec::new()),
            Some(p) if p.cursor.head == head.name() => {
                opt.restore(&p.adam).map_err(candle_err)?;
                (p.cursor.start, p.cursor.recent)
            }
            Some(p) => {
                return Err(format!(
                    "the checkpoint was taken inside stage {}, not {}",
                    p.cursor.head,
                    head.name()
                ));
            }
        };
        let bar = crate::progress::stage_bar(head.name(), self.config.stage_budget);
        bar.set_position(recent.len() as u64);
        let mut saturated = false;
        let warmup_in_stage = if head == self.strategy.stages()[0] {
            self.config.warmup_episodes
        } else {
            0
        };
        let due = |every: usize, episodes: usize| every > 0 && episodes.is_multiple_of(every);
        while self.episodes_used - start + warmup_in_stage < self.config.stage_budget {
            let success = self.episode(Some(head))?;
            let loss = self.update(head, frozen, &mut opt)?;
            recent.push(success);
            let window = &recent[recent.len().saturating_sub(self.config.window)..];
            let rolling = window.iter().filter(|s| **s).count() as f64 / window.len() as f64;
            self.log.push(EpisodeLog {
                stage: head.name().into(),
                episode: self.episodes_used,
                stage_success: success,
                rolling_success: rolling,
                loss,
            });
            crate::progress::tick(&bar, rolling);
            if let Some(eval) = hooks
                .eval
                .filter(|_| due(hooks.eval_every, self.episodes_used))
            {
                let success = eval(&self.model, head)?;
                self.evaluations
                    .push((self.episodes_used, head.name().into(), success));
            }
            if window.len() == self.config.window && rolling >= self.config.threshold {
                saturated = true;
                break;
            }
            if let Some(checkpoint) = hooks
                .checkpoint
                .filter(|_| due(hooks.checkpoint_every, self.episodes_used))
            {
                let cursor = StageCursor {
                    head: head.name().into(),
                    start,
                    recent: recent.clone(),
                };
                checkpoint(self, Some((&cursor, &opt)))?;
            }
        }
        let rolling = self.log.last().map_or(0.0, |l| l.rolling_success);
        bar.abandon();
        self.stages.push(StageResult {
            head: head.name().into(),
            episodes: self.episodes_used - start + warmup_in_stage,
            rolling_success: rolling,
            saturated,
        });
        self.learnt.push(head);
        if let Some(checkpoint) = hooks.checkpoint.filter(|_| hooks.checkpoint_every > 0) {
            checkpoint(self, None)?;
        }
        Ok(())
    }

    /// The trainer's non-tensor state (with `stage` when taken inside a stage).
    pub fn progress(&self, stage: Option<&StageCursor>) -> BcProgress {
        BcProgress {
            episodes_used: self.episodes_used,
            env_time_s: self.env_time_s,
            log: self.log.clone(),
            stages: self.stages.clone(),
            learnt: self.learnt.iter().map(|h| h.name().to_string()).collect(),
            evaluations: self.evaluations.clone(),
            rng: self.rng.clone(),
            stage: stage.cloned(),
        }
    }

    /// The datasets as tensors: `data.<head>.inputs` (n, 28) and `data.<head>.labels` (n, 5).
    pub fn dataset_tensors(&self) -> candle_core::Result<Vec<(String, Tensor)>> {
        let mut out = Vec::new();
        for head in Head::ALL {
            let data = &self.data.per_head[head.index()];
            if data.is_empty() {
                continue;
            }
            let inputs: Vec<f32> = data.iter().flat_map(|(x, _)| *x).collect();
            let labels: Vec<f32> = data.iter().flat_map(|(_, a)| *a).collect();
            let n = data.len();
            out.push((
                format!("data.{}.inputs", head.name()),
                Tensor::from_vec(inputs, (n, OBS_DIM), &Device::Cpu)?,
            ));
            out.push((
                format!("data.{}.labels", head.name()),
                Tensor::from_vec(labels, (n, ACTION_DIM), &Device::Cpu)?,
            ));
        }
        Ok(out)
    }

    /// A trainer continuing from a resume checkpoint: `model` and `tensors` hold its
    /// weights and datasets, `stage_adam` the optimiser of the stage it was taken in.
    pub fn restore(
        setup: BcSetup,
        model: Model,
        progress: &BcProgress,
        tensors: &crate::resume::Tensors,
        stage_adam: Option<AdamState>,
    ) -> Result<BcTrainer, String> {
        let mut trainer = BcTrainer::with_model(setup, model, progress.rng.clone())?;
        for head in Head::ALL {
            let (Some(inputs), Some(labels)) = (
                tensors.get(&format!("data.{}.inputs", head.name())),
                tensors.get(&format!("data.{}.labels", head.name())),
            ) else {
                continue;
            };
            let rows = |t: &Tensor| t.to_vec2::<f32>().map_err(candle_err);
            let (inputs, labels) = (rows(inputs)?, rows(labels)?);
            if inputs.len() != labels.len() {
                return Err(format!(
                    "checkpoint dataset of {}: {} inputs but {} labels",
                    head.name(),
                    inputs.len(),
                    labels.len()
                ));
            }
            for (x, a) in inputs.iter().zip(&labels) {
                let x: Input = x.as_slice().try_into().map_err(|_| {
                    format!("checkpoint dataset of {}: bad input width", head.name())
                })?;
                let a: Action = a.as_slice().try_into().map_err(|_| {
                    format!("checkpoint dataset of {}: bad label width", head.name())
                })?;
                trainer.data.per_head[head.index()].push((x, a));
            }
        }
        trainer.episodes_used = progress.episodes_used;
        trainer.env_time_s = progress.env_time_s;
        trainer.log = progress.log.clone();
        trainer.stages = progress.stages.clone();
        trainer.evaluations = progress.evaluations.clone();
        trainer.learnt = progress
            .learnt
            .iter()
            .map(|name| Head::from_name(name).ok_or_else(|| format!("unknown head {name}")))
            .collect::<Result<_, _>>()?;
        trainer.pending = match (&progress.stage, stage_adam) {
            (Some(cursor), Some(adam)) => Some(PendingStage {
                cursor: cursor.clone(),
                adam,
            }),
            (None, None) => None,
            _ => return Err("checkpoint has a stage cursor without its optimiser".into()),
        };
        Ok(trainer)
    }

    /// The learner's action for `head`: sampled when `explore`, else tanh(mean).
    fn learner_action(
        &mut self,
        head: Head,
        input: &Input,
        explore: bool,
    ) -> Result<Action, String> {
        let x = model::input_tensor(input).map_err(candle_err)?;
        let f = self.model.features(&x).map_err(candle_err)?;
        let (mean, log_std) = self.model.head(head, &f).map_err(candle_err)?;
        let mean = mean
            .flatten_all()
            .and_then(|t| t.to_vec1::<f32>())
            .map_err(candle_err)?;
        let log_std = log_std
            .flatten_all()
            .and_then(|t| t.to_vec1::<f32>())
            .map_err(candle_err)?;
        Ok(std::array::from_fn(|k| {
            let noise: f32 = if explore {
                self.rng.sample(StandardNormal)
            } else {
                0.0
            };
            (mean[k] + log_std[k].exp() * noise).tanh()
        }))
    }

    /// One training episode; `stage` None is a pure expert (warm-up) episode. Returns
    /// whether the stage's behaviour completed.
    fn episode(&mut self, stage: Option<Head>) -> Result<bool, String> {
        let seed = train_episode_seed(self.seed, self.episodes_used);
        self.episodes_used += 1;
        let timer = std::time::Instant::now();
        self.env.reseed(seed);
        let initial = self.env.sample_initial_conditions();
        let mut obs = self.env.reset_to(&initial).map_err(|e| e.to_string())?;
        self.env_time_s += timer.elapsed().as_secs_f64();
        let mut completed = false;
        loop {
            let input = obs.policy_input();
            let phase = self.expert.phase(&input);
            let label_head = if stage == Some(Head::EndToEnd) {
                Head::EndToEnd
            } else {
                phase.head()
            };
            let label = if label_head == Head::EndToEnd {
                self.expert.act(&input)
            } else {
                self.expert.behaviour_action(phase, &input)
            };
            self.data.per_head[label_head.index()].push((input, label));
            let action = match stage {
                None => label,
                Some(Head::EndToEnd) => {
                    self.learner_action(Head::EndToEnd, &input, self.config.explore)?
                }
                Some(h) if h == phase.head() => {
                    self.learner_action(h, &input, self.config.explore)?
                }
                Some(_) if self.strategy.sequential() && self.learnt.contains(&phase.head()) => {
                    self.learner_action(phase.head(), &input, false)?
                }
                Some(_) => label,
            };
            let timer = std::time::Instant::now();
            let env_action = self.task.from_policy_action(&action.map(f64::from));
            let step = self.env.step(&env_action).map_err(|e| e.to_string())?;
            self.env_time_s += timer.elapsed().as_secs_f64();
            let next = step.observation.policy_input();
            completed |= match stage {
                Some(Head::Approach) => {
                    phase == Behaviour::Approach && self.expert.done(Behaviour::Approach, &next)
                }
                Some(Head::Grasp) => {
                    phase == Behaviour::Grasp && self.expert.done(Behaviour::Grasp, &next)
                }
                _ => false,
            };
            if step.truncated {
                let final_success = step.is_success && step.fault.is_none();
                return Ok(match stage {
                    Some(Head::Approach) | Some(Head::Grasp) => completed,
                    _ => final_success,
                });
            }
            obs = step.observation;
        }
    }

    /// Adam steps on the head's dataset; returns the mean loss.
    fn update(
        &mut self,
        head: Head,
        frozen: bool,
        opt: &mut ResumableAdamW,
    ) -> Result<f32, String> {
        let data = &self.data.per_head[head.index()];
        if data.is_empty() {
            return Ok(0.0);
        }
        let mut total = 0.0f32;
        for _ in 0..self.config.updates_per_episode {
            let n = self.config.batch_size.min(data.len());
            let picks: Vec<usize> = (0..n)
                .map(|_| self.rng.random_range(0..data.len()))
                .collect();
            let inputs: Vec<Input> = picks.iter().map(|&i| data[i].0).collect();
            let labels: Vec<f32> = picks.iter().flat_map(|&i| data[i].1).collect();
            let noise: Vec<f32> = (0..n * 5)
                .map(|_| self.rng.sample::<f32, _>(StandardNormal))
                .collect();
            let loss = (|| -> candle_core::Result<Tensor> {
                let x = model::batch_tensor(&inputs)?;
                let mut f = self.model.features(&x)?;
                if frozen {
                    f = f.detach();
                }
                let (mean, log_std) = self.model.head(head, &f)?;
                let eps = Tensor::from_vec(noise, (n, 5), &Device::Cpu)?;
                let action = mean.add(&log_std.exp()?.mul(&eps)?)?.tanh()?;
                let target = Tensor::from_vec(labels, (n, 5), &Device::Cpu)?;
                action.sub(&target)?.sqr()?.sum(1)?.mean_all()
            })()
            .map_err(candle_err)?;
            opt.backward_step(&loss).map_err(candle_err)?;
            total += loss.to_scalar::<f32>().map_err(candle_err)?;
        }
        Ok(total / self.config.updates_per_episode as f32)
    }
}
