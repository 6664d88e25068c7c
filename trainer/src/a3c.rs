//! The choreographer (paper section III-C): an LSTM(32) actor-critic over the frozen
//! features that picks which behaviour drives the robot, trained with A3C and GAE.
//!
//! One worker thread per core runs episodes against the shared parameters and applies its
//! gradients (clipped by global norm) through one shared Adam optimiser. The behaviour heads
//! and the feature extractor are frozen: only `arbiter.*` is optimised.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use candle_core::{D, Device, Tensor};
use candle_nn::ParamsAdamW;
use policy_core::arch::{Behaviour, N_BEHAVIOURS, Part};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sim_harness::{FetchEnv, RewardKind, Scene, Task};

use crate::expert::{Expert, Input};
use crate::model::{self, Model};
use crate::optim::ResumableAdamW;
use crate::resume::{Snapshot, Tensors};
use sim_harness::seeds::{Stream, episode_seed, train_episode_seed};

/// The paper's two reward conditions (section IV).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Reward {
    /// 1 when the block is at the goal at the end of the episode, else 0.
    Sparse,
    /// +1 when the chosen behaviour completes, a penalty for choosing a behaviour whose
    /// precondition does not hold, plus the sparse success reward.
    Dense,
}

/// When the arbiter decides.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Schedule {
    /// Every control step (the default; the deployed policy needs no phase logic).
    EveryStep,
    /// Only when the active behaviour's completion predicate fires (the paper's schedule).
    OnCompletion,
}

/// A3C hyperparameters, in one place.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct A3cConfig {
    pub gamma: f64,
    pub gae_lambda: f64,
    pub learning_rate: f64,
    pub entropy_coef: f64,
    pub value_coef: f64,
    pub grad_clip: f64,
    /// Episode budget of the choreographer stage.
    pub budget: usize,
    /// Stop when the last `stop_evaluations` periodic deterministic evaluations all reach
    /// `threshold` (or, when periodic evaluation is off, when the training success over the
    /// last `window` episodes does).
    pub window: usize,
    pub threshold: f64,
    pub stop_evaluations: usize,
    pub reward: Reward,
    pub schedule: Schedule,
    /// Reward for success at the end of the episode (both conditions).
    pub success_reward: f64,
    /// Dense condition: penalty for choosing a behaviour whose precondition does not hold.
    pub wrong_choice_penalty: f64,
    /// Decisions per optimiser step (n-step updates, truncated backpropagation in time).
    pub segment: usize,
    /// Normalise each episode's advantages to zero mean and unit deviation. Right for the
    /// dense reward, whose rewards come throughout the episode; wrong for the sparse one,
    /// where it would turn a failed episode's uniformly bad outcome into noise of both
    /// signs and make the early choices of a successful episode look bad.
    pub normalize_advantages: bool,
    /// Exploration with persistence: in training, the arbiter keeps its previous choice
    /// with this probability and samples a new one otherwise, so early exploration tries
    /// whole stretches of a behaviour rather than a new one every step. It falls linearly
    /// to 0 at half the budget, so the second half trains the per-step policy that is
    /// deployed (which always takes the most likely behaviour). The policy gradient is
    /// taken through the mixture actually sampled (0: off).
    pub persistence: f64,
    /// Self-imitation (Oh et al., 2018): weight of the extra loss that replays the
    /// arbiter's own successful episodes, pushing it toward choices whose return beat the
    /// critic's estimate (0: off).
    pub self_imitation: f64,
    /// Successful episodes kept for self-imitation (the most recent ones).
    pub self_imitation_buffer: usize,
}

impl Default for A3cConfig {
    fn default() -> Self {
        A3cConfig {
            gamma: 0.5,
            gae_lambda: 0.95,
            learning_rate: 3e-3,
            entropy_coef: 0.01,
            value_coef: 0.25,
            grad_clip: 1.0,
            budget: 1500,
            window: 100,
            threshold: 0.99,
            stop_evaluations: 2,
            reward: Reward::Dense,
            schedule: Schedule::EveryStep,
            success_reward: 2.0,
            wrong_choice_penalty: 0.5,
            segment: 10,
            normalize_advantages: true,
            persistence: 0.0,
            self_imitation: 0.0,
            self_imitation_buffer: 64,
        }
    }
}

impl A3cConfig {
    /// The persistence of choreographer episode `index`: `persistence` at the start,
    /// falling linearly to 0 at half the budget.
    pub fn persistence_at(&self, index: usize) -> f64 {
        let half = (self.budget / 2).max(1) as f64;
        self.persistence * (1.0 - index as f64 / half).max(0.0)
    }

    /// The defaults for `reward`, in one place. Dense (the `Default`): short horizon
    /// (γ = 0.5, its rewards are immediate), per-episode advantage normalisation. Sparse:
    /// γ = 0.99 (the reward must reach back across the episode), no normalisation, a lower
    /// learning rate, a smaller entropy bonus (the deployed arbiter takes the most likely
    /// behaviour, so the sampled one must not stay undecided), persistent exploration early
    /// on, self-imitation of the arbiter's own successes, and a budget that keeps the run
    /// within 3,000 episodes.
    pub fn for_reward(reward: Reward) -> A3cConfig {
        match reward {
            Reward::Dense => A3cConfig::default(),
            Reward::Sparse => A3cConfig {
                reward,
                gamma: 0.99,
                learning_rate: 1e-3,
                normalize_advantages: false,
                entropy_coef: 0.001,
                persistence: 0.75,
                self_imitation: 1.0,
                budget: 2800,
                ..A3cConfig::default()
            },
        }
    }
}

/// Generalised advantage estimation over one finished episode (no bootstrap after the end).
/// Returns (advantages, returns = advantages + values).
pub fn gae(rewards: &[f64], values: &[f64], gamma: f64, lambda: f64) -> (Vec<f64>, Vec<f64>) {
    let n = rewards.len();
    let mut adv = vec![0.0; n];
    let mut running = 0.0;
    for t in (0..n).rev() {
        let next_value = if t + 1 < n { values[t + 1] } else { 0.0 };
        let delta = rewards[t] + gamma * next_value - values[t];
        running = delta + gamma * lambda * running;
        adv[t] = running;
    }
    let returns = adv.iter().zip(values).map(|(a, v)| a + v).collect();
    (adv, returns)
}

/// One logged choreographer episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChoreoLog {
    pub episode: usize,
    pub worker: usize,
    pub success: bool,
    pub rolling_success: f64,
    pub loss: f32,
    pub decisions: usize,
    /// Share of decisions that picked the behaviour whose precondition held.
    pub admissible_share: f64,
}

/// Outcome of the choreographer stage.
pub struct ChoreoResult {
    pub episodes: usize,
    pub env_time_s: f64,
    pub log: Vec<ChoreoLog>,
    /// Number of optimiser steps each worker applied.
    pub updates_per_worker: Vec<usize>,
    /// (training episodes, deterministic success) from the periodic evaluations.
    pub evaluations: Vec<(usize, f64)>,
}

/// Evaluates the current model deterministically (success rate).
pub type EvalHook<'a> = &'a (dyn Fn(&Model) -> Result<f64, String> + Sync);

/// Writes a resume checkpoint from the choreographer's progress and tensors (optimiser
/// moments, best arbiter); the model's weights are read by the hook itself.
pub type CheckpointHook<'a> = &'a (dyn Fn(&ChoreoProgress, Tensors) -> Result<(), String> + Sync);

/// What the periodic hooks of the choreographer are given.
pub struct A3cHooks<'a> {
    /// Periodic deterministic evaluation every `eval_every` training episodes (0: off).
    pub eval_every: usize,
    pub eval: Option<EvalHook<'a>>,
    /// A resume checkpoint every `checkpoint_every` training episodes (0: off).
    pub checkpoint_every: usize,
    pub checkpoint: Option<CheckpointHook<'a>>,
}

impl<'a> A3cHooks<'a> {
    /// No evaluations, no checkpoints.
    pub fn none() -> A3cHooks<'a> {
        A3cHooks {
            eval_every: 0,
            eval: None,
            checkpoint_every: 0,
            checkpoint: None,
        }
    }

    /// Periodic evaluations only.
    pub fn eval(eval_every: usize, eval: EvalHook<'a>) -> A3cHooks<'a> {
        A3cHooks {
            eval_every,
            eval: Some(eval),
            ..A3cHooks::none()
        }
    }
}

/// The choreographer's non-tensor state at a checkpoint (see [`crate::resume`]).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ChoreoProgress {
    /// Choreographer episodes handed out before the checkpoint (the next episode index).
    pub episodes: usize,
    pub log: Vec<ChoreoLog>,
    pub recent: Vec<bool>,
    pub evaluations: Vec<(usize, f64)>,
    pub best_success: Option<f64>,
    /// Each worker's generator after its last finished episode.
    pub rngs: Vec<ChaCha8Rng>,
    pub env_time_s: f64,
    pub updates_per_worker: Vec<usize>,
    /// The self-imitation buffer (inputs travel as the tensor `choreo.successes.inputs`).
    pub successes: Vec<Success>,
}

/// A successful episode kept for self-imitation: what the arbiter saw and chose, and the
/// discounted return from each decision.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Success {
    #[serde(skip)]
    pub inputs: Vec<Input>,
    pub choices: Vec<usize>,
    pub returns: Vec<f64>,
}

/// The inputs of every stored success, one row per decision, in order (`None` if empty).
fn success_inputs(successes: &[Success]) -> candle_core::Result<Option<Tensor>> {
    let inputs: Vec<Input> = successes
        .iter()
        .flat_map(|s| s.inputs.iter().copied())
        .collect();
    if inputs.is_empty() {
        return Ok(None);
    }
    model::batch_tensor(&inputs).map(Some)
}

/// Puts back the inputs [`success_inputs`] stored: each success takes as many rows as it
/// has choices; any mismatch is an error naming the problem.
fn restore_success_inputs(successes: &mut [Success], rows: Option<&Tensor>) -> Result<(), String> {
    let rows = match rows {
        Some(t) => t.to_vec2::<f32>().map_err(err)?,
        None => Vec::new(),
    };
    let needed: usize = successes.iter().map(|s| s.choices.len()).sum();
    if rows.len() != needed {
        return Err(format!(
            "resume checkpoint: {} self-imitation input rows for {needed} decisions",
            rows.len()
        ));
    }
    let mut rows = rows.into_iter();
    for success in successes {
        success.inputs = rows
            .by_ref()
            .take(success.choices.len())
            .map(|r| Input::try_from(r.as_slice()))
            .collect::<Result<_, _>>()
            .map_err(|_| "resume checkpoint: self-imitation inputs of the wrong width")?;
    }
    Ok(())
}

/// Discounted return from every step of an episode that ends after its last reward.
pub fn discounted_returns(rewards: &[f64], gamma: f64) -> Vec<f64> {
    let mut out = vec![0.0; rewards.len()];
    let mut running = 0.0;
    for (r, o) in rewards.iter().zip(&mut out).rev() {
        running = r + gamma * running;
        *o = running;
    }
    out
}

struct Trajectory {
    /// The persistence this episode was sampled with.
    persistence: f64,
    admissible: usize,
    inputs: Vec<Input>,
    choices: Vec<usize>,
    /// Whether each choice could have come from persistence (it repeats the previous one).
    repeats: Vec<bool>,
    rewards: Vec<f64>,
    success: bool,
}

fn err(e: candle_core::Error) -> String {
    e.to_string()
}

/// Shared state of one A3C run.
struct Shared<'a> {
    model: &'a Model,
    optimiser: Mutex<ResumableAdamW>,
    next_episode: AtomicUsize,
    stop: AtomicBool,
    log: Mutex<Vec<ChoreoLog>>,
    recent: Mutex<Vec<bool>>,
    evaluations: Mutex<Vec<(usize, f64)>>,
    /// The best periodic evaluation so far and a copy of the arbiter it evaluated.
    best: Mutex<Option<(f64, Vec<Tensor>)>>,
    /// Per worker: its generator after its last episode, its optimiser steps.
    rngs: Mutex<Vec<ChaCha8Rng>>,
    updates: Mutex<Vec<usize>>,
    env_time_s: Mutex<f64>,
    /// Recent successful episodes, for self-imitation.
    successes: Mutex<std::collections::VecDeque<Success>>,
    bar: indicatif::ProgressBar,
    hooks: &'a A3cHooks<'a>,
}

fn poisoned<T>(_: T) -> String {
    "A3C lock poisoned".to_string()
}

const BEST_PREFIX: &str = "choreo.best";
const ADAM_PREFIX: &str = "choreo.adam";
const SUCCESS_INPUTS: &str = "choreo.successes.inputs";

impl Shared<'_> {
    /// The progress and tensors of a checkpoint taken after `episodes` episodes; the
    /// caller holds the optimiser (passed in) so no update lands meanwhile.
    fn checkpoint(
        &self,
        optimiser: &ResumableAdamW,
        first_episode: usize,
        episodes: usize,
    ) -> Result<(ChoreoProgress, Tensors), String> {
        let mut tensors = Tensors::new();
        crate::resume::put_adam(&mut tensors, ADAM_PREFIX, &optimiser.state().map_err(err)?)?;
        let best = self.best.lock().map_err(poisoned)?;
        if let Some((_, copies)) = best.as_ref() {
            for (i, t) in copies.iter().enumerate() {
                tensors.insert(format!("{BEST_PREFIX}.{i:03}"), t.clone());
            }
        }
        let successes: Vec<Success> = self
            .successes
            .lock()
            .map_err(poisoned)?
            .iter()
            .cloned()
            .collect();
        if let Some(inputs) = success_inputs(&successes).map_err(err)? {
            tensors.insert(SUCCESS_INPUTS.to_string(), inputs);
        }
        let mut log = self.log.lock().map_err(poisoned)?.clone();
        log.retain(|l| l.episode <= first_episode + episodes);
        log.sort_by_key(|l| l.episode);
        let progress = ChoreoProgress {
            episodes,
            log,
            recent: self.recent.lock().map_err(poisoned)?.clone(),
            evaluations: self.evaluations.lock().map_err(poisoned)?.clone(),
            best_success: best.as_ref().map(|b| b.0),
            rngs: self.rngs.lock().map_err(poisoned)?.clone(),
            env_time_s: *self.env_time_s.lock().map_err(poisoned)?,
            updates_per_worker: self.updates.lock().map_err(poisoned)?.clone(),
            successes,
        };
        Ok((progress, tensors))
    }
}

/// The generator of `worker` in a fresh run.
fn worker_rng(seed: u64, worker: usize) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(episode_seed(Stream::A3cWorker.of(seed), worker as u64))
}

/// Trains the arbiter of `model` in place. Episode seeds continue the run's training
/// sequence from `first_episode`. With `resume`, training continues from the
/// choreographer checkpoint in it (the model's weights must already be restored).
#[allow(clippy::too_many_arguments)]
pub fn train(
    scene: &Scene,
    task: Task,
    expert: &Expert,
    model: &Model,
    config: &A3cConfig,
    seed: u64,
    first_episode: usize,
    threads: usize,
    hooks: &A3cHooks,
    resume: Option<&Snapshot>,
) -> Result<ChoreoResult, String> {
    let params = ParamsAdamW {
        lr: config.learning_rate,
        weight_decay: 0.0,
        ..ParamsAdamW::default()
    };
    let threads = threads.max(1);
    let mut optimiser = ResumableAdamW::new(model.part_vars(Part::Arbiter), params).map_err(err)?;
    let mut rngs: Vec<ChaCha8Rng> = (0..threads).map(|w| worker_rng(seed, w)).collect();
    let mut start = ChoreoProgress {
        episodes: 0,
        log: Vec::new(),
        recent: Vec::new(),
        evaluations: Vec::new(),
        best_success: None,
        rngs: Vec::new(),
        env_time_s: 0.0,
        updates_per_worker: vec![0; threads],
        successes: Vec::new(),
    };
    let mut best = None;
    if let Some(snapshot) = resume
        && let Some(progress) = &snapshot.progress.choreo
    {
        optimiser
            .restore(&crate::resume::take_adam(snapshot, ADAM_PREFIX)?)
            .map_err(err)?;
        for (rng, saved) in rngs.iter_mut().zip(&progress.rngs) {
            *rng = saved.clone();
        }
        if let Some(success) = progress.best_success {
            let copies = (0..model.part_vars(Part::Arbiter).len())
                .map(|i| snapshot.tensor(&format!("{BEST_PREFIX}.{i:03}")).cloned())
                .collect::<Result<Vec<_>, _>>()?;
            best = Some((success, copies));
        }
        start = progress.clone();
        start.updates_per_worker.resize(threads, 0);
        restore_success_inputs(&mut start.successes, snapshot.tensors.get(SUCCESS_INPUTS))?;
    }
    let bar = crate::progress::stage_bar("choreographer", config.budget);
    bar.set_position(start.episodes as u64);
    let shared = Shared {
        model,
        optimiser: Mutex::new(optimiser),
        next_episode: AtomicUsize::new(start.episodes),
        stop: AtomicBool::new(false),
        log: Mutex::new(start.log),
        recent: Mutex::new(start.recent),
        evaluations: Mutex::new(start.evaluations),
        best: Mutex::new(best),
        rngs: Mutex::new(rngs.clone()),
        updates: Mutex::new(start.updates_per_worker),
        env_time_s: Mutex::new(start.env_time_s),
        successes: Mutex::new(start.successes.into()),
        bar,
        hooks,
    };
    let outcomes: Vec<Result<(), String>> = std::thread::scope(|s| {
        let handles: Vec<_> = rngs
            .into_iter()
            .enumerate()
            .map(|(worker, rng)| {
                let shared = &shared;
                s.spawn(move || {
                    worker_loop(
                        shared,
                        scene,
                        task,
                        expert,
                        config,
                        seed,
                        first_episode,
                        worker,
                        rng,
                    )
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err("A3C worker panicked".into()))
            })
            .collect()
    });
    for outcome in outcomes {
        outcome?;
    }
    shared.bar.abandon();
    let updates_per_worker = shared.updates.into_inner().map_err(poisoned)?;
    let env_time_s = shared.env_time_s.into_inner().map_err(poisoned)?;
    // A3C can lose a good policy late in training: ship the best evaluated arbiter.
    if let Some((_, copies)) = shared.best.into_inner().map_err(poisoned)? {
        for (var, copy) in model.part_vars(Part::Arbiter).iter().zip(&copies) {
            var.set(copy).map_err(err)?;
        }
    }
    let mut log = shared.log.into_inner().map_err(poisoned)?;
    log.sort_by_key(|l| l.episode);
    let episodes = log.len();
    let mut evaluations = shared.evaluations.into_inner().map_err(poisoned)?;
    evaluations.sort_by_key(|e| e.0);
    Ok(ChoreoResult {
        episodes,
        env_time_s,
        log,
        updates_per_worker,
        evaluations,
    })
}

#[allow(clippy::too_many_arguments)]
fn worker_loop(
    shared: &Shared,
    scene: &Scene,
    task: Task,
    expert: &Expert,
    config: &A3cConfig,
    seed: u64,
    first_episode: usize,
    worker: usize,
    mut rng: ChaCha8Rng,
) -> Result<(), String> {
    let mut env = FetchEnv::new(scene, task, RewardKind::Sparse).map_err(|e| e.to_string())?;
    let hooks = shared.hooks;
    let due = |every: usize, episode: usize| every > 0 && episode.is_multiple_of(every);
    loop {
        if shared.stop.load(Ordering::SeqCst) {
            break;
        }
        let index = shared.next_episode.fetch_add(1, Ordering::SeqCst);
        if index >= config.budget {
            break;
        }
        let episode_seed = train_episode_seed(seed, first_episode + index);
        let (trajectory, t_env) = rollout(
            shared.model,
            &mut env,
            task,
            expert,
            config,
            config.persistence_at(index),
            episode_seed,
            &mut rng,
        )?;
        *shared.env_time_s.lock().map_err(poisoned)? += t_env;
        let loss = update(shared, config, &trajectory)?;
        if config.self_imitation > 0.0 {
            let replay = {
                let mut successes = shared.successes.lock().map_err(poisoned)?;
                if trajectory.success {
                    successes.push_back(Success {
                        inputs: trajectory.inputs.clone(),
                        choices: trajectory.choices.clone(),
                        returns: discounted_returns(&trajectory.rewards, config.gamma),
                    });
                    while successes.len() > config.self_imitation_buffer {
                        successes.pop_front();
                    }
                }
                match successes.len() {
                    0 => None,
                    n => successes.get(rng.random_range(0..n)).cloned(),
                }
            };
            if let Some(replay) = replay {
                self_imitation_step(shared, config, &replay)?;
            }
        }
        shared.rngs.lock().map_err(poisoned)?[worker] = rng.clone();
        shared.updates.lock().map_err(poisoned)?[worker] += 1;
        let mut recent = shared.recent.lock().map_err(poisoned)?;
        recent.push(trajectory.success);
        let window = &recent[recent.len().saturating_sub(config.window)..];
        let rolling = window.iter().filter(|s| **s).count() as f64 / window.len() as f64;
        // Without periodic evaluations, stop on the (sampled) training success.
        if hooks.eval.is_none() && window.len() == config.window && rolling >= config.threshold {
            shared.stop.store(true, Ordering::SeqCst);
        }
        drop(recent);
        crate::progress::tick(&shared.bar, rolling);
        let episode_number = first_episode + index + 1;
        shared.log.lock().map_err(poisoned)?.push(ChoreoLog {
            episode: episode_number,
            worker,
            success: trajectory.success,
            rolling_success: rolling,
            loss,
            decisions: trajectory.choices.len(),
            admissible_share: trajectory.admissible as f64 / trajectory.choices.len().max(1) as f64,
        });
        let eval = hooks.eval.filter(|_| due(hooks.eval_every, episode_number));
        let checkpoint = hooks
            .checkpoint
            .filter(|_| due(hooks.checkpoint_every, episode_number));
        if eval.is_none() && checkpoint.is_none() {
            continue;
        }
        // Holding the optimiser keeps other workers from updating the weights while they
        // are evaluated or saved, so a stop leaves exactly the evaluated policy and a
        // checkpoint is one consistent state.
        let optimiser = shared.optimiser.lock().map_err(poisoned)?;
        if let Some(eval) = eval {
            let success = eval(shared.model)?;
            let mut best = shared.best.lock().map_err(poisoned)?;
            if best.as_ref().is_none_or(|(b, _)| success > *b) {
                let copies = shared
                    .model
                    .part_vars(Part::Arbiter)
                    .iter()
                    .map(|v| v.as_tensor().copy())
                    .collect::<candle_core::Result<Vec<_>>>()
                    .map_err(err)?;
                *best = Some((success, copies));
            }
            drop(best);
            let mut evaluations = shared.evaluations.lock().map_err(poisoned)?;
            evaluations.push((episode_number, success));
            // With periodic evaluations, stop when the deterministic policy (what ships) has
            // reached the threshold `stop_evaluations` times in a row.
            let last = &evaluations[evaluations.len().saturating_sub(config.stop_evaluations)..];
            if last.len() == config.stop_evaluations && last.iter().all(|e| e.1 >= config.threshold)
            {
                shared.stop.store(true, Ordering::SeqCst);
            }
        }
        // A run that has decided to stop needs no checkpoint: resuming from the previous
        // one reaches the same decision.
        if let Some(checkpoint) = checkpoint.filter(|_| !shared.stop.load(Ordering::SeqCst)) {
            let (progress, tensors) = shared.checkpoint(&optimiser, first_episode, index + 1)?;
            checkpoint(&progress, tensors)?;
        }
        drop(optimiser);
    }
    Ok(())
}

/// Runs one episode with the arbiter sampling behaviours; the heads act deterministically.
#[allow(clippy::too_many_arguments)]
fn rollout(
    model: &Model,
    env: &mut FetchEnv,
    task: Task,
    expert: &Expert,
    config: &A3cConfig,
    persistence: f64,
    seed: u64,
    rng: &mut ChaCha8Rng,
) -> Result<(Trajectory, f64), String> {
    let mut env_time = 0.0;
    let timer = std::time::Instant::now();
    env.reseed(seed);
    let initial = env.sample_initial_conditions();
    let mut obs = env.reset_to(&initial).map_err(|e| e.to_string())?;
    env_time += timer.elapsed().as_secs_f64();
    let (mut h, mut c) = Model::zero_state().map_err(err)?;
    let mut traj = Trajectory {
        persistence,
        admissible: 0,
        inputs: Vec::new(),
        choices: Vec::new(),
        repeats: Vec::new(),
        rewards: Vec::new(),
        success: false,
    };
    let mut active: Option<Behaviour> = None;
    loop {
        let input = obs.policy_input();
        let x = model::input_tensor(&input).map_err(err)?;
        let f = model.features(&x).map_err(err)?;
        let decide = match (config.schedule, active) {
            (Schedule::EveryStep, _) | (_, None) => true,
            (Schedule::OnCompletion, Some(b)) => expert.done(b, &input),
        };
        if decide {
            let (h2, c2) = model.lstm_step(&f, &h, &c).map_err(err)?;
            let (logits, _) = model.actor_critic(&h2).map_err(err)?;
            let probs = candle_nn::ops::softmax(&logits, D::Minus1)
                .and_then(|p| p.flatten_all()?.to_vec1::<f32>())
                .map_err(err)?;
            let previous = traj.choices.last().copied();
            let keep = match previous {
                Some(_) if persistence > 0.0 => rng.random::<f64>() < persistence,
                _ => false,
            };
            let mut choice = N_BEHAVIOURS - 1;
            match previous {
                Some(p) if keep => choice = p,
                _ => {
                    let u: f32 = rng.random();
                    let mut acc = 0.0;
                    for (k, p) in probs.iter().enumerate() {
                        acc += p;
                        if u < acc {
                            choice = k;
                            break;
                        }
                    }
                }
            }
            traj.repeats.push(previous == Some(choice));
            let behaviour = Behaviour::from_index(choice).ok_or("bad behaviour index")?;
            let penalty = match config.reward {
                Reward::Dense if !expert.precondition(behaviour, &input) => {
                    -config.wrong_choice_penalty
                }
                _ => 0.0,
            };
            traj.admissible += usize::from(expert.precondition(behaviour, &input));
            traj.inputs.push(input);
            traj.choices.push(choice);
            traj.rewards.push(penalty);
            active = Some(behaviour);
            h = h2;
            c = c2;
        }
        let behaviour = active.ok_or("no active behaviour")?;
        let (mean, _) = model.head(behaviour.head(), &f).map_err(err)?;
        let action: Vec<f32> = mean
            .tanh()
            .and_then(|t| t.flatten_all()?.to_vec1::<f32>())
            .map_err(err)?;
        let action: [f64; 5] = std::array::from_fn(|k| f64::from(action[k]));
        let timer = std::time::Instant::now();
        let step = env
            .step(&task.from_policy_action(&action))
            .map_err(|e| e.to_string())?;
        env_time += timer.elapsed().as_secs_f64();
        let next = step.observation.policy_input();
        let completed = !expert.done(behaviour, &input) && expert.done(behaviour, &next);
        if let Some(r) = traj.rewards.last_mut()
            && config.reward == Reward::Dense
            && completed
        {
            *r += 1.0;
        }
        if step.truncated {
            traj.success = step.is_success && step.fault.is_none();
            if let Some(r) = traj.rewards.last_mut()
                && traj.success
            {
                *r += config.success_reward;
            }
            return Ok((traj, env_time));
        }
        obs = step.observation;
    }
}

/// The LSTM over `features` (one row per decision) from state (h, c): the outputs, one
/// row per decision, and the final state.
fn lstm_sequence(
    model: &Model,
    features: &Tensor,
    h: &Tensor,
    c: &Tensor,
) -> candle_core::Result<(Tensor, Tensor, Tensor)> {
    let (mut h, mut c) = (h.clone(), c.clone());
    let n = features.dim(0)?;
    let mut hs = Vec::with_capacity(n);
    for t in 0..n {
        let (h2, c2) = model.lstm_step(&features.narrow(0, t, 1)?, &h, &c)?;
        hs.push(h2.clone());
        h = h2;
        c = c2;
    }
    Ok((Tensor::cat(&hs, 0)?, h, c))
}

/// The chosen behaviours' entries of `log_probs` (log-softmax rows, one per decision).
fn chosen_log_probs(log_probs: &Tensor, choices: &[usize]) -> candle_core::Result<Tensor> {
    let choices: Vec<u32> = choices.iter().map(|c| *c as u32).collect();
    let n = choices.len();
    let choices = Tensor::from_vec(choices, (n, 1), &Device::Cpu)?;
    log_probs.gather(&choices, 1)?.flatten_all()
}

/// Log-probabilities of the chosen behaviours under the persistent exploration policy
/// κ·[a = previous] + (1 − κ)·π(a|s), κ = `persistence`.
fn persistent_log_probs(
    log_probs: &Tensor,
    choices: &[usize],
    repeats: &[bool],
    persistence: f64,
) -> candle_core::Result<Tensor> {
    let probs = chosen_log_probs(log_probs, choices)?.exp()?;
    let kept: Vec<f32> = repeats
        .iter()
        .map(|r| if *r { persistence as f32 } else { 0.0 })
        .collect();
    let kept = Tensor::from_vec(kept, repeats.len(), &Device::Cpu)?;
    kept.add(&(probs * (1.0 - persistence))?)?.log()
}

/// Applies `grads` through the shared optimiser, unless a stop has been decided: then the
/// weights are the evaluated ones and late updates from episodes in flight are dropped.
/// Returns whether the step was applied.
fn apply(shared: &Shared, grads: &candle_core::backprop::GradStore) -> Result<bool, String> {
    let mut optimiser = shared.optimiser.lock().map_err(poisoned)?;
    if shared.stop.load(Ordering::SeqCst) {
        return Ok(false);
    }
    optimiser.step(grads).map_err(err)?;
    Ok(true)
}

/// One self-imitation step on a stored success: the LSTM replays the whole episode and the
/// loss is −log π(a|s)·(R − V)₊ + value_coef · ½ (R − V)₊², scaled by `self_imitation`, so
/// only choices that did better than the critic expected are reinforced.
fn self_imitation_step(
    shared: &Shared,
    config: &A3cConfig,
    stored: &Success,
) -> Result<(), String> {
    let model = shared.model;
    let grads = (|| -> candle_core::Result<candle_core::backprop::GradStore> {
        let features = model
            .features(&model::batch_tensor(&stored.inputs)?)?
            .detach();
        let (h0, c0) = Model::zero_state()?;
        let (hs, _, _) = lstm_sequence(model, &features, &h0, &c0)?;
        let (logits, values) = model.actor_critic(&hs)?;
        let returns: Vec<f32> = stored.returns.iter().map(|r| *r as f32).collect();
        let returns = Tensor::from_vec(returns, stored.returns.len(), &Device::Cpu)?;
        let gap = returns.sub(&values.flatten_all()?)?.relu()?;
        let log_probs = candle_nn::ops::log_softmax(&logits, D::Minus1)?;
        let policy_loss = chosen_log_probs(&log_probs, &stored.choices)?
            .mul(&gap.detach())?
            .neg()?
            .mean_all()?;
        let value_loss = (gap.sqr()?.mean_all()? * 0.5)?;
        let loss = (policy_loss.add(&(value_loss * config.value_coef)?)? * config.self_imitation)?;
        arbiter_grads(model, &loss, config.grad_clip)
    })()
    .map_err(err)?;
    apply(shared, &grads)?;
    Ok(())
}

/// Advantages and returns come from one pass without gradients over the whole episode
/// (GAE, normalised advantages); then the episode is replayed in segments of `segment`
/// decisions, each one clipped Adam step through the LSTM from the previous segment's
/// (detached) state: n-step A3C with truncated backpropagation through time.
fn update(shared: &Shared, config: &A3cConfig, traj: &Trajectory) -> Result<f32, String> {
    let model = shared.model;
    let n = traj.choices.len();
    let features = model
        .features(&model::batch_tensor(&traj.inputs).map_err(err)?)
        .map_err(err)?
        .detach();
    let lstm = |from: usize, to: usize, h: &Tensor, c: &Tensor| {
        lstm_sequence(model, &features.narrow(0, from, to - from)?, h, c)
    };
    let (h0, c0) = Model::zero_state().map_err(err)?;
    let targets = || -> candle_core::Result<(Vec<f64>, Vec<f64>)> {
        let (hs, _, _) = lstm(0, n, &h0, &c0)?;
        let (_, values) = model.actor_critic(&hs.detach())?;
        let values: Vec<f64> = values
            .flatten_all()?
            .to_vec1::<f32>()?
            .iter()
            .map(|v| f64::from(*v))
            .collect();
        Ok(gae(&traj.rewards, &values, config.gamma, config.gae_lambda))
    };
    let (mut adv, returns) = targets().map_err(err)?;
    if config.normalize_advantages {
        let mean = adv.iter().sum::<f64>() / n as f64;
        let std = (adv.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / n as f64)
            .sqrt()
            .max(1e-6);
        adv.iter_mut().for_each(|a| *a = (*a - mean) / std);
    }
    let (mut h, mut c) = (h0, c0);
    let mut total = 0.0f32;
    let mut start = 0;
    while start < n {
        let end = (start + config.segment).min(n);
        let step = |h: &Tensor,
                    c: &Tensor|
         -> candle_core::Result<(
            f32,
            candle_core::backprop::GradStore,
            Tensor,
            Tensor,
        )> {
            let (hs, h_end, c_end) = lstm(start, end, h, c)?;
            let (logits, values) = model.actor_critic(&hs)?;
            let values = values.flatten_all()?;
            let m = end - start;
            let to_tensor = |v: &[f64]| {
                Tensor::from_vec(
                    v.iter().map(|x| *x as f32).collect::<Vec<_>>(),
                    m,
                    &Device::Cpu,
                )
            };
            let seg_adv = to_tensor(&adv[start..end])?;
            let seg_ret = to_tensor(&returns[start..end])?;
            let log_probs = candle_nn::ops::log_softmax(&logits, D::Minus1)?;
            let chosen = if traj.persistence > 0.0 {
                persistent_log_probs(
                    &log_probs,
                    &traj.choices[start..end],
                    &traj.repeats[start..end],
                    traj.persistence,
                )?
            } else {
                chosen_log_probs(&log_probs, &traj.choices[start..end])?
            };
            let entropy = log_probs.exp()?.mul(&log_probs)?.sum(1)?.neg()?;
            let policy_loss = chosen.mul(&seg_adv)?.neg()?.mean_all()?;
            let value_loss = values.sub(&seg_ret)?.sqr()?.mean_all()?;
            let loss = policy_loss
                .add(&(value_loss * config.value_coef)?)?
                .sub(&(entropy.mean_all()? * config.entropy_coef)?)?;
            Ok((
                loss.to_scalar::<f32>()?,
                arbiter_grads(model, &loss, config.grad_clip)?,
                h_end.detach(),
                c_end.detach(),
            ))
        };
        let (loss, grads, h_end, c_end) = step(&h, &c).map_err(err)?;
        if !apply(shared, &grads)? {
            return Ok(total);
        }
        total += loss;
        h = h_end;
        c = c_end;
        start = end;
    }
    Ok(total)
}

/// The gradients of `loss`, those of the arbiter clipped to a global norm of `grad_clip`.
fn arbiter_grads(
    model: &Model,
    loss: &Tensor,
    grad_clip: f64,
) -> candle_core::Result<candle_core::backprop::GradStore> {
    let mut grads = loss.backward()?;
    clip_grad_norm(&mut grads, &model.part_vars(Part::Arbiter), grad_clip)?;
    Ok(grads)
}

/// Scales the gradients of `vars` so their global L2 norm is at most `max_norm`.
pub fn clip_grad_norm(
    grads: &mut candle_core::backprop::GradStore,
    vars: &[candle_core::Var],
    max_norm: f64,
) -> candle_core::Result<f64> {
    let mut total = 0.0f64;
    for v in vars {
        if let Some(g) = grads.get(v.as_tensor()) {
            total += f64::from(g.sqr()?.sum_all()?.to_scalar::<f32>()?);
        }
    }
    let norm = total.sqrt();
    if norm > max_norm {
        let scale = max_norm / (norm + 1e-6);
        for v in vars {
            if let Some(g) = grads.remove(v.as_tensor()) {
                grads.insert(v.as_tensor(), (g * scale)?);
            }
        }
    }
    Ok(norm)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn self_imitation_buffer_round_trips_through_its_tensor() {
        let success = |n: usize, base: f32| Success {
            inputs: (0..n)
                .map(|i| std::array::from_fn(|k| base + i as f32 + k as f32 / 100.0))
                .collect(),
            choices: vec![1; n],
            returns: vec![0.5; n],
        };
        let stored = vec![success(3, 0.0), success(2, 10.0)];
        let tensor = success_inputs(&stored).expect("tensor").expect("not empty");
        let mut restored: Vec<Success> = stored
            .iter()
            .map(|s| Success {
                inputs: Vec::new(),
                ..s.clone()
            })
            .collect();
        restore_success_inputs(&mut restored, Some(&tensor)).expect("restore");
        assert_eq!(restored, stored);
        // One row short: refused, not silently misaligned.
        let short = tensor.narrow(0, 0, 4).expect("narrow");
        assert!(restore_success_inputs(&mut restored, Some(&short)).is_err());
        assert!(success_inputs(&[]).expect("empty").is_none());
    }

    #[test]
    fn persistent_log_probs_mix_the_kept_choice_into_the_policy() {
        // π = softmax(0, ln 3, 0) = (0.2, 0.6, 0.2); κ = 0.5.
        let logits = Tensor::new(
            &[[0.0f32, 3f32.ln(), 0.0], [0.0, 3f32.ln(), 0.0]],
            &Device::Cpu,
        )
        .expect("logits");
        let log_probs = candle_nn::ops::log_softmax(&logits, D::Minus1).expect("log-softmax");
        let got = persistent_log_probs(&log_probs, &[1, 2], &[true, false], 0.5)
            .and_then(|t| t.to_vec1::<f32>())
            .expect("log probs");
        // Kept choice: 0.5 + 0.5·0.6 = 0.8; a fresh one: 0.5·0.2 = 0.1.
        assert!((got[0] - 0.8f32.ln()).abs() < 1e-6, "{got:?}");
        assert!((got[1] - 0.1f32.ln()).abs() < 1e-6, "{got:?}");
    }

    #[test]
    fn discounted_returns_match_hand_computed_example() {
        // γ = 0.5: G2 = 2; G1 = 0 + 0.5·2 = 1; G0 = 1 + 0.5·1 = 1.5.
        assert_eq!(
            discounted_returns(&[1.0, 0.0, 2.0], 0.5),
            vec![1.5, 1.0, 2.0]
        );
        assert!(discounted_returns(&[], 0.9).is_empty());
    }

    #[test]
    fn gae_matches_hand_computed_example() {
        // Three steps, γ = 0.9, λ = 0.8.
        let rewards = [1.0, 0.0, 2.0];
        let values = [0.5, 0.4, 0.3];
        let (adv, ret) = gae(&rewards, &values, 0.9, 0.8);
        // δ2 = 2 − 0.3 = 1.7; δ1 = 0 + 0.9·0.3 − 0.4 = −0.13; δ0 = 1 + 0.9·0.4 − 0.5 = 0.86.
        // A2 = 1.7; A1 = −0.13 + 0.72·1.7 = 1.094; A0 = 0.86 + 0.72·1.094 = 1.64768.
        let expected = [1.64768, 1.094, 1.7];
        for (a, e) in adv.iter().zip(expected) {
            assert!((a - e).abs() < 1e-12, "{adv:?}");
        }
        for ((r, a), v) in ret.iter().zip(&adv).zip(values) {
            assert!((r - (a + v)).abs() < 1e-12);
        }
    }
}
