//! Synchronous actor-critic rounds: [`A3cConfig::envs`] episodes are rolled out against
//! the same weights (in parallel, on as many threads as the run has), then their updates
//! are applied one after another in episode order. Each episode draws from its own
//! generator, derived from the run's seed and the episode's index, so the number of
//! threads changes how fast a round runs, never what it learns.

use candle_core::backprop::GradStore;
use policy_core::arch::Part;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim_harness::seeds::{Stream, episode_seed, train_episode_seed};
use sim_harness::{FetchEnv, RewardKind};

use super::checkpoint::{ChoreoLog, State, Success};
use super::loss::{self, Targets, discounted_returns};
use super::rollout::{Trajectory, rollout};
use super::{A3cHooks, A3cSetup};
use crate::error::{Result, TrainError};
use crate::model::Model;
use crate::optim::ResumableAdamW;
use crate::stopping::Judged;
use crate::training_conditions::TrainingConditions;

/// The generator of choreographer episode `index` (sampling its choices, then drawing
/// its self-imitation replay).
fn episode_rng(seed: u64, index: usize) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(episode_seed(Stream::A3cWorker.of(seed), index as u64))
}

/// One environment slot of a round: its simulator and training conditions.
struct Slot {
    env: FetchEnv,
    conditions: TrainingConditions,
}

/// A finished rollout of a round, with the generator it leaves for its updates.
struct Rolled {
    index: usize,
    traj: Trajectory,
    env_time_s: f64,
    rng: ChaCha8Rng,
}

/// Everything the rounds of one stage work on.
pub(super) struct Rounds<'a> {
    pub setup: &'a A3cSetup<'a>,
    pub model: &'a Model,
    pub optimiser: ResumableAdamW,
    pub state: State,
    pub hooks: &'a A3cHooks<'a>,
    pub bar: indicatif::ProgressBar,
}

impl Rounds<'_> {
    /// Rounds until the budget is spent or a periodic evaluation stops training.
    ///
    /// # Errors
    /// The first tensor, simulator or hook error, or a panicked rollout thread.
    pub fn run(&mut self) -> Result<()> {
        let (setup, config) = (self.setup, self.setup.config);
        let envs = config.envs.max(1);
        let mut slots = (0..envs)
            .map(|_| {
                Ok(Slot {
                    env: FetchEnv::new(setup.scene, setup.task, RewardKind::Sparse)?,
                    conditions: TrainingConditions::new(
                        &setup.profile,
                        setup.ideal_share,
                        setup.scene.object(),
                    ),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let mut next = self.state.record.episodes;
        while next < config.budget {
            let end = (next + envs).min(config.budget);
            let rolled = self.roll_out(&mut slots[..end - next], next)?;
            for r in rolled {
                self.learn(r)?;
            }
            let (before, after) = (setup.first_episode + next, setup.first_episode + end);
            next = end;
            self.state.record.episodes = next;
            if self.periodic(before, after)? {
                break;
            }
        }
        Ok(())
    }

    /// Episodes `first..first + slots.len()` against the current weights, in index order.
    fn roll_out(&self, slots: &mut [Slot], first: usize) -> Result<Vec<Rolled>> {
        let (setup, model) = (self.setup, self.model);
        let threads = setup.threads.clamp(1, slots.len().max(1));
        let one = |slot: &mut Slot, index: usize| -> Result<Rolled> {
            let config = setup.config;
            let seed = train_episode_seed(setup.seed, setup.first_episode + index);
            let mut rng = episode_rng(setup.seed, index);
            let conditions = slot.conditions.episode(seed, config.knock_share);
            let (traj, env_time_s) = rollout(
                model,
                (&mut slot.env, conditions),
                setup.expert,
                config,
                config.persistence_at(index),
                seed,
                &mut rng,
            )?;
            Ok(Rolled {
                index,
                traj,
                env_time_s,
                rng,
            })
        };
        let mut rolled: Vec<Rolled> = std::thread::scope(|s| {
            // Thread t takes slots t, t + threads, ...: which thread runs an episode
            // never changes what the episode is.
            let mut lanes: Vec<Vec<(usize, &mut Slot)>> =
                (0..threads).map(|_| Vec::new()).collect();
            for (k, slot) in slots.iter_mut().enumerate() {
                lanes[k % threads].push((first + k, slot));
            }
            let handles: Vec<_> = lanes
                .into_iter()
                .map(|lane| {
                    s.spawn(move || {
                        lane.into_iter()
                            .map(|(index, slot)| one(slot, index))
                            .collect::<Result<Vec<_>>>()
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().unwrap_or(Err(TrainError::WorkerPanicked)))
                .collect::<Result<Vec<Vec<Rolled>>>>()
        })?
        .into_iter()
        .flatten()
        .collect();
        rolled.sort_by_key(|r| r.index);
        Ok(rolled)
    }

    /// One rolled-out episode's updates (and self-imitation replay), then its log entry.
    fn learn(&mut self, rolled: Rolled) -> Result<()> {
        let config = self.setup.config;
        let Rolled {
            index,
            traj,
            env_time_s,
            mut rng,
        } = rolled;
        self.state.record.env_time_s += env_time_s;
        let lr = config.learning_rate_at(index);
        let loss = self.update(&traj, lr)?;
        if config.self_imitation > 0.0
            && let Some(replay) = self.remember_success(&traj, &mut rng)
        {
            let grads = loss::self_imitation_grads(self.model, config, &replay)?;
            self.apply(&grads, lr)?;
        }
        self.record(index, &traj, loss);
        Ok(())
    }

    /// Stores a successful trajectory in the self-imitation buffer (dropping the oldest
    /// beyond its size) and draws the stored success to replay, if any.
    fn remember_success(&mut self, traj: &Trajectory, rng: &mut ChaCha8Rng) -> Option<Success> {
        let config = self.setup.config;
        let successes = &mut self.state.record.successes;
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
        match successes.len() {
            0 => None,
            n => successes.get(rng.random_range(0..n)).cloned(),
        }
    }

    /// Records a finished episode (choreographer `index`) in the progress.
    fn record(&mut self, index: usize, traj: &Trajectory, loss: f32) {
        let config = self.setup.config;
        let record = &mut self.state.record;
        let slot = index % config.envs.max(1);
        record.updates_per_env[slot] += 1;
        record.recent.push(traj.success);
        let window = &record.recent[record.recent.len().saturating_sub(config.window)..];
        let rolling = window.iter().filter(|s| **s).count() as f64 / window.len() as f64;
        crate::progress::tick(&self.bar, rolling);
        record.log.push(ChoreoLog {
            episode: self.setup.first_episode + index + 1,
            worker: slot,
            success: traj.success,
            rolling_success: rolling,
            loss,
            decisions: traj.choices.len(),
            admissible_share: traj.admissible as f64 / traj.choices.len().max(1) as f64,
            greedy_share: traj.greedy as f64 / traj.choices.len().max(1) as f64,
        });
    }

    /// The periodic evaluation (keeping the best arbiter, deciding the stop) and checkpoint
    /// due in the round that took the run from `before` to `after` training episodes.
    /// Returns whether training stops. Without periodic evaluations, the training success
    /// over the last `window` episodes decides the stop.
    fn periodic(&mut self, before: usize, after: usize) -> Result<bool> {
        let config = self.setup.config;
        let crossed = |every: usize| every > 0 && after / every > before / every;
        if self.hooks.eval.is_none() {
            let recent = &self.state.record.recent;
            let window = &recent[recent.len().saturating_sub(config.window)..];
            if config.stops_on_training(window) {
                return Ok(true);
            }
        }
        let mut stop = false;
        if let Some(eval) = self.hooks.eval.filter(|_| crossed(self.hooks.eval_every)) {
            let record = &mut self.state.record;
            let judged = eval(self.model, record.confirmations)?;
            let (verdict, success) = (judged.verdict(), judged.screen.evidence.rate());
            record.confirmations += usize::from(judged.confirmation.is_some());
            let best = record.best_rank.or_else(|| {
                let evidence = record.best_evidence?;
                Some(config.rank(&Judged::unconfirmed(evidence)))
            });
            if config.improves(&judged, best) {
                let copies = self
                    .model
                    .part_vars(Part::Arbiter)
                    .iter()
                    .map(|v| v.as_tensor().copy())
                    .collect::<candle_core::Result<Vec<_>>>()?;
                record.best_evidence = Some(verdict);
                record.best_rank = Some(config.rank(&judged));
                self.state.best = Some(copies);
            }
            record.evaluations.push((after, success));
            stop = config.stops_on_evaluations(&verdict, &record.evaluations);
        }
        // A run that has decided to stop needs no checkpoint: resuming from the previous
        // one reaches the same decision.
        if let Some(checkpoint) = self
            .hooks
            .checkpoint
            .filter(|_| !stop && crossed(self.hooks.checkpoint_every))
        {
            let episodes = self.state.record.episodes;
            let (record, tensors) =
                self.state
                    .checkpoint(&self.optimiser, self.setup.first_episode, episodes)?;
            checkpoint(&record, tensors)?;
        }
        Ok(stop)
    }

    /// Applies `grads` through the optimiser at learning rate `lr`.
    fn apply(&mut self, grads: &GradStore, lr: f64) -> Result<()> {
        self.optimiser.set_learning_rate(lr);
        self.optimiser.step(grads)?;
        Ok(())
    }

    /// Advantages and returns come from one pass without gradients over the whole episode
    /// (GAE, normalised advantages); then the episode is replayed in segments of `segment`
    /// decisions, each one clipped Adam step (at `lr`) through the LSTM from the previous
    /// segment's (detached) state: n-step actor-critic with truncated backpropagation
    /// through time. Returns the summed loss of the segments.
    fn update(&mut self, traj: &Trajectory, lr: f64) -> Result<f32> {
        let (model, config) = (self.model, self.setup.config);
        let n = traj.choices.len();
        let targets = Targets::new(model, config, traj)?;
        let (mut h, mut c) = Model::zero_state()?;
        let mut total = 0.0f32;
        let mut start = 0;
        while start < n {
            let end = (start + config.segment).min(n);
            let step = loss::segment_step(model, config, traj, &targets, (start, end), &h, &c)?;
            self.apply(&step.grads, lr)?;
            total += step.loss;
            h = step.h;
            c = step.c;
            start = end;
        }
        Ok(total)
    }
}
