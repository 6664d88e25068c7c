//! The choreographer (paper section III-C): an LSTM(32) actor-critic over the frozen
//! features that picks which behaviour drives the robot, trained with A3C and GAE.
//!
//! Training is synchronous (A2C-style, the paper's A3C made deterministic): each round
//! rolls out [`A3cConfig::envs`] episodes against the same weights, in parallel, then
//! applies their gradients (clipped by global norm) through one Adam optimiser in episode
//! order. The round's size is configuration, the threads that run it are not, so the same
//! seed and configuration learn the same arbiter on any machine. The behaviour heads and
//! the feature extractor are frozen: only `arbiter.*` is optimised.
//!
//! Read top to bottom: [`config`] (hyperparameters, stopping rules), `rollout` (one
//! training episode), [`loss`] (GAE, the segment and self-imitation losses), `rounds`
//! (the round loop), [`checkpoint`] (the progress and its resume state); [`train`] below
//! ties them together.

pub mod checkpoint;
pub mod config;
pub mod loss;
mod rollout;
mod rounds;

use candle_nn::ParamsAdamW;
use policy_core::arch::Part;
use sim_harness::conditions::Profile;
use sim_harness::{Scene, Task};

pub use checkpoint::{ChoreoLog, ChoreoProgress, Success};
pub use config::{A3cConfig, PreconditionFrom, Reward, Schedule, StopRule};
pub use loss::{discounted_returns, gae};

use crate::error::Result;
use crate::expert::Expert;
use crate::model::Model;
use crate::optim::ResumableAdamW;
use crate::resume::Tensors;
use crate::stopping::{Judged, Verdict};
use checkpoint::State;
use rounds::Rounds;

/// Outcome of the choreographer stage.
pub struct ChoreoResult {
    pub episodes: usize,
    pub env_time_s: f64,
    pub log: Vec<ChoreoLog>,
    /// Training episodes each environment slot of a round ran.
    pub updates_per_env: Vec<usize>,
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
    /// OS threads that run a round's rollouts (speed only: see [`A3cConfig::envs`]).
    pub threads: usize,
    /// The conditions training episodes run under (the arbiter and heads see the
    /// profile's sensor output; the dense reward comes from the true state).
    pub profile: Profile,
    /// The share of training episodes under the profile's ideal counterpart instead.
    pub ideal_share: f64,
}

/// Trains the arbiter of `model` in place. With `resume` (a checkpoint's choreographer
/// record and tensors), training continues from it (the model's weights must already be
/// restored). The best evaluated arbiter is left in `model`.
///
/// # Errors
/// The first tensor, simulator or hook error, a panicked rollout thread, or a resume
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
    let envs = config.envs.max(1);
    let state = match resume {
        Some((progress, tensors)) => {
            let (state, adam) = State::restore(envs, progress, tensors, model)?;
            optimiser.restore(&adam)?;
            state
        }
        None => State::fresh(envs),
    };
    let bar = crate::progress::stage_bar("choreographer", config.budget);
    bar.set_position(state.record.episodes as u64);
    let mut rounds = Rounds {
        setup,
        model,
        optimiser,
        state,
        hooks,
        bar,
    };
    rounds.run()?;
    rounds.bar.abandon();
    let State { record, best } = rounds.state;
    // Training can lose a good policy late: ship the best evaluated arbiter.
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
        updates_per_env: record.updates_per_env,
        evaluations,
        evidence: record.best_evidence,
        confirmations: record.confirmations,
    })
}
