//! One A3C worker: episodes against the shared parameters, each followed by its segment
//! updates (and a self-imitation replay), the shared progress, the stop decision, periodic
//! evaluation and checkpoints.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use candle_core::backprop::GradStore;
use policy_core::arch::Part;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use sim_harness::seeds::train_episode_seed;
use sim_harness::{FetchEnv, RewardKind};

use super::checkpoint::{ChoreoLog, State, Success};
use super::config::A3cConfig;
use super::loss::{self, Targets, discounted_returns};
use super::rollout::{Trajectory, rollout};
use super::{A3cHooks, A3cSetup};
use crate::error::Result;
use crate::model::Model;
use crate::optim::ResumableAdamW;
use crate::stopping::Judged;
use crate::training_conditions::TrainingConditions;

/// What every worker of one A3C run shares.
pub(super) struct Shared<'a> {
    pub model: &'a Model,
    pub optimiser: Mutex<ResumableAdamW>,
    pub next_episode: AtomicUsize,
    pub stop: AtomicBool,
    /// Everything workers record after an episode, behind one lock: a checkpoint clones it.
    pub progress: Mutex<State>,
    pub bar: indicatif::ProgressBar,
    pub hooks: &'a A3cHooks<'a>,
}

/// Episodes until the budget is spent or a stop is decided.
///
/// # Errors
/// The first tensor, simulator or hook error.
pub(super) fn worker_loop(
    shared: &Shared,
    setup: &A3cSetup,
    worker: usize,
    mut rng: ChaCha8Rng,
) -> Result<()> {
    let config = setup.config;
    let mut env = FetchEnv::new(setup.scene, setup.task, RewardKind::Sparse)?;
    let mut conditions =
        TrainingConditions::new(&setup.profile, setup.ideal_share, setup.scene.object());
    while !shared.stop.load(Ordering::SeqCst) {
        let index = shared.next_episode.fetch_add(1, Ordering::SeqCst);
        if index >= config.budget {
            break;
        }
        let seed = train_episode_seed(setup.seed, setup.first_episode + index);
        let persistence = config.persistence_at(index);
        let (traj, t_env) = rollout(
            shared.model,
            (&mut env, conditions.episode(seed, config.knock_share)),
            setup.expert,
            config,
            persistence,
            seed,
            &mut rng,
        )?;
        shared.progress.lock()?.record.env_time_s += t_env;
        let lr = config.learning_rate_at(index);
        let loss = update(shared, config, &traj, lr)?;
        if config.self_imitation > 0.0 {
            let replay = remember_success(shared, config, &traj, &mut rng)?;
            if let Some(replay) = replay {
                let grads = loss::self_imitation_grads(shared.model, config, &replay)?;
                apply(shared, &grads, lr)?;
            }
        }
        let episode = setup.first_episode + index + 1;
        record(shared, config, worker, &rng, episode, &traj, loss)?;
        periodic(shared, config, setup.first_episode, index, episode)?;
    }
    Ok(())
}

/// Stores a successful trajectory in the self-imitation buffer (dropping the oldest
/// beyond its size) and draws the stored success to replay, if any.
fn remember_success(
    shared: &Shared,
    config: &A3cConfig,
    traj: &Trajectory,
    rng: &mut ChaCha8Rng,
) -> Result<Option<Success>> {
    let mut progress = shared.progress.lock()?;
    let successes = &mut progress.record.successes;
    if traj.success {
        successes.push(Success {
            inputs: traj.inputs.clone(),
            choices: traj.choices.clone(),
            returns: discounted_returns(&traj.rewards, config.gamma),
        });
        while successes.len() > config.self_imitation_buffer {
            successes.remove(0);
        }
    }
    Ok(match successes.len() {
        0 => None,
        n => successes.get(rng.random_range(0..n)).cloned(),
    })
}

/// Records a finished episode in the shared progress, and decides the training-success
/// stop when periodic evaluation is off.
fn record(
    shared: &Shared,
    config: &A3cConfig,
    worker: usize,
    rng: &ChaCha8Rng,
    episode: usize,
    traj: &Trajectory,
    loss: f32,
) -> Result<()> {
    let mut progress = shared.progress.lock()?;
    let record = &mut progress.record;
    record.rngs[worker] = rng.clone();
    record.updates_per_worker[worker] += 1;
    record.recent.push(traj.success);
    let window = &record.recent[record.recent.len().saturating_sub(config.window)..];
    let rolling = window.iter().filter(|s| **s).count() as f64 / window.len() as f64;
    if shared.hooks.eval.is_none() && config.stops_on_training(window) {
        shared.stop.store(true, Ordering::SeqCst);
    }
    crate::progress::tick(&shared.bar, rolling);
    record.log.push(ChoreoLog {
        episode,
        worker,
        success: traj.success,
        rolling_success: rolling,
        loss,
        decisions: traj.choices.len(),
        admissible_share: traj.admissible as f64 / traj.choices.len().max(1) as f64,
    });
    Ok(())
}

/// The periodic evaluation (keeping the best arbiter, deciding the evaluation stop) and
/// checkpoint due after training episode `episode` (the choreographer's `index`).
fn periodic(
    shared: &Shared,
    config: &A3cConfig,
    first_episode: usize,
    index: usize,
    episode: usize,
) -> Result<()> {
    let eval = shared.hooks.eval_due(episode);
    let checkpoint = shared.hooks.checkpoint_due(episode);
    if eval.is_none() && checkpoint.is_none() {
        return Ok(());
    }
    // Holding the optimiser keeps other workers from updating the weights while they
    // are evaluated or saved, so a stop leaves exactly the evaluated policy and a
    // checkpoint is one consistent state.
    let optimiser = shared.optimiser.lock()?;
    if let Some(eval) = eval {
        let spent = shared.progress.lock()?.record.confirmations;
        let judged = eval(shared.model, spent)?;
        let (verdict, success) = (judged.verdict(), judged.screen.evidence.rate());
        let mut progress = shared.progress.lock()?;
        progress.record.confirmations += usize::from(judged.confirmation.is_some());
        let best = progress.record.best_rank.or_else(|| {
            let evidence = progress.record.best_evidence?;
            Some(config.rank(&Judged::unconfirmed(evidence)))
        });
        if config.improves(&judged, best) {
            let copies = shared
                .model
                .part_vars(Part::Arbiter)
                .iter()
                .map(|v| v.as_tensor().copy())
                .collect::<candle_core::Result<Vec<_>>>()?;
            progress.record.best_evidence = Some(verdict);
            progress.record.best_rank = Some(config.rank(&judged));
            progress.best = Some(copies);
        }
        progress.record.evaluations.push((episode, success));
        if config.stops_on_evaluations(&verdict, &progress.record.evaluations) {
            shared.stop.store(true, Ordering::SeqCst);
        }
    }
    // A run that has decided to stop needs no checkpoint: resuming from the previous
    // one reaches the same decision.
    if let Some(checkpoint) = checkpoint.filter(|_| !shared.stop.load(Ordering::SeqCst)) {
        let (record, tensors) =
            shared
                .progress
                .lock()?
                .checkpoint(&optimiser, first_episode, index + 1)?;
        checkpoint(&record, tensors)?;
    }
    drop(optimiser);
    Ok(())
}

/// Applies `grads` through the shared optimiser at learning rate `lr`, unless a stop has
/// been decided: then the weights are the evaluated ones and late updates from episodes in
/// flight are dropped. Returns whether the step was applied.
fn apply(shared: &Shared, grads: &GradStore, lr: f64) -> Result<bool> {
    let mut optimiser = shared.optimiser.lock()?;
    if shared.stop.load(Ordering::SeqCst) {
        return Ok(false);
    }
    optimiser.set_learning_rate(lr);
    optimiser.step(grads)?;
    Ok(true)
}

/// Advantages and returns come from one pass without gradients over the whole episode
/// (GAE, normalised advantages); then the episode is replayed in segments of `segment`
/// decisions, each one clipped Adam step (at `lr`) through the LSTM from the previous
/// segment's (detached) state: n-step A3C with truncated backpropagation through time.
/// Returns the summed loss of the applied segments.
fn update(shared: &Shared, config: &A3cConfig, traj: &Trajectory, lr: f64) -> Result<f32> {
    let model = shared.model;
    let n = traj.choices.len();
    let targets = Targets::new(model, config, traj)?;
    let (mut h, mut c) = Model::zero_state()?;
    let mut total = 0.0f32;
    let mut start = 0;
    while start < n {
        let end = (start + config.segment).min(n);
        let step = loss::segment_step(model, config, traj, &targets, (start, end), &h, &c)?;
        if !apply(shared, &step.grads, lr)? {
            return Ok(total);
        }
        total += step.loss;
        h = step.h;
        c = step.c;
        start = end;
    }
    Ok(total)
}
