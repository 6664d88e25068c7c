//! The choreographer (paper section III-C): an LSTM(32) actor-critic over the frozen
//! features that picks which behaviour drives the robot, trained with A3C and GAE.
//!
//! One worker thread per core runs episodes against the shared parameters and applies its
//! gradients (clipped by global norm) through one shared Adam optimiser. The behaviour heads
//! and the feature extractor are frozen: only `arbiter.*` is optimised.
//!
//! Read top to bottom: [`config`] (hyperparameters, stopping rules), [`rollout`] (one
//! training episode), [`loss`] (GAE, the segment and self-imitation losses), [`worker`]
//! (the worker loop), [`checkpoint`] (the shared progress and its resume state); [`train`]
//! below ties them together.

pub mod checkpoint;
pub mod config;
pub mod loss;
mod rollout;
mod worker;

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize};

use candle_nn::ParamsAdamW;
use policy_core::arch::Part;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim_harness::conditions::Profile;
use sim_harness::seeds::{Stream, episode_seed};
use sim_harness::{Scene, Task};

pub use checkpoint::{ChoreoLog, ChoreoProgress, Success};
pub use config::{A3cConfig, PreconditionFrom, Reward, Schedule, StopRule};
pub use loss::{discounted_returns, gae};

use crate::error::{Result, TrainError};
use crate::expert::Expert;
use crate::model::Model;
use crate::optim::ResumableAdamW;
use crate::resume::Tensors;
use crate::stopping::{Judged, Verdict};
use checkpoint::State;
use worker::{Shared, worker_loop};

/// Outcome of the choreographer stage.
pub struct ChoreoResult {
    pub episodes: usize,
    pub env_time_s: f64,
    pub log: Vec<ChoreoLog>,
    /// Training episodes each worker finished (each one or more optimiser steps).
    pub updates_per_worker: Vec<usize>,
    /// (training episodes, deterministic success) from the periodic evaluations.
    pub evaluations: Vec<(usize, f64)>,
    /// The evaluation of the arbiter that ships (none without periodic evaluations).
    pub evidence: Option<Verdict>,
    /// Confirmations of passes spent ([`StopRule::Confirmed`]).
    pub confirmations: usize,
}

/// Evaluates the current model deterministically and judges it by
/// [`A3cConfig::stopping_rule`], given the confirmations the run has spent.
pub type EvalHook<'a> = &'a (dyn Fn(&Model, usize) -> Result<Judged> + Sync);

/// Writes a resume checkpoint from the choreographer's progress and tensors (optimiser
/// moments, best arbiter); the model's weights are read by the hook itself.
pub type CheckpointHook<'a> = &'a (dyn Fn(&ChoreoProgress, Tensors) -> Result<()> + Sync);

/// The choreographer's periodic evaluation and checkpoint.
pub type A3cHooks<'a> = crate::hooks::Hooks<EvalHook<'a>, CheckpointHook<'a>>;

/// What one choreographer stage runs on.
pub struct A3cSetup<'a> {
    pub scene: &'a Scene,
    pub task: Task,
    pub expert: &'a Expert,
    pub config: &'a A3cConfig,
    /// The run's seed.
    pub seed: u64,
    /// Where the choreographer's episodes start in the run's training-seed sequence.
    pub first_episode: usize,
    pub threads: usize,
    /// The conditions training episodes run under (the arbiter and heads see the
    /// profile's sensor output; the dense reward comes from the true state).
    pub profile: Profile,
    /// The share of training episodes under the profile's ideal counterpart instead.
    pub ideal_share: f64,
}

/// The generator of `worker` in a fresh run.
fn worker_rng(seed: u64, worker: usize) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(episode_seed(Stream::A3cWorker.of(seed), worker as u64))
}

/// Trains the arbiter of `model` in place. With `resume` (a checkpoint's choreographer
/// record and tensors), training continues from it (the model's weights must already be
/// restored). The best evaluated arbiter is left in `model`.
///
/// # Errors
/// The first tensor, simulator or hook error of any worker, a panicked worker, or a resume
/// checkpoint that does not fit.
pub fn train(
    setup: &A3cSetup,
    model: &Model,
    hooks: &A3cHooks,
    resume: Option<(&ChoreoProgress, &Tensors)>,
) -> Result<ChoreoResult> {
    let config = setup.config;
    let params = ParamsAdamW {
        lr: config.learning_rate,
        weight_decay: 0.0,
        ..ParamsAdamW::default()
    };
    let mut optimiser = ResumableAdamW::new(model.part_vars(Part::Arbiter), params)?;
    let rngs: Vec<ChaCha8Rng> = (0..setup.threads.max(1))
        .map(|w| worker_rng(setup.seed, w))
        .collect();
    let state = match resume {
        Some((progress, tensors)) => {
            let (state, adam) = State::restore(rngs, progress, tensors, model)?;
            optimiser.restore(&adam)?;
            state
        }
        None => State::fresh(rngs),
    };
    let bar = crate::progress::stage_bar("choreographer", config.budget);
    bar.set_position(state.record.episodes as u64);
    let rngs = state.record.rngs.clone();
    let shared = Shared {
        model,
        optimiser: Mutex::new(optimiser),
        next_episode: AtomicUsize::new(state.record.episodes),
        stop: AtomicBool::new(false),
        progress: Mutex::new(state),
        bar,
        hooks,
    };
    std::thread::scope(|s| {
        let handles: Vec<_> = rngs
            .into_iter()
            .enumerate()
            .map(|(worker, rng)| {
                let shared = &shared;
                s.spawn(move || worker_loop(shared, setup, worker, rng))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or(Err(TrainError::WorkerPanicked)))
            .collect::<Result<Vec<()>>>()
    })?;
    shared.bar.abandon();
    let State { record, best } = shared.progress.into_inner()?;
    // A3C can lose a good policy late in training: ship the best evaluated arbiter.
    for (var, copy) in model
        .part_vars(Part::Arbiter)
        .iter()
        .zip(best.iter().flatten())
    {
        var.set(copy)?;
    }
    let mut log = record.log;
    log.sort_by_key(|l| l.episode);
    let mut evaluations = record.evaluations;
    evaluations.sort_by_key(|e| e.0);
    Ok(ChoreoResult {
        episodes: log.len(),
        env_time_s: record.env_time_s,
        log,
        updates_per_worker: record.updates_per_worker,
        evaluations,
        evidence: record.best_evidence,
        confirmations: record.confirmations,
    })
}
