//! One DAgger episode of behaviour cloning: the expert's phase logic sequences it, the
//! learner (or the expert, or an already-learnt head) acts, and every visited state is
//! labelled by the expert into the dataset of the head whose phase it is.

use policy_core::arch::{Behaviour, Head};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use sim_harness::rollout::{Agent, drive_episode};
use sim_harness::{FetchEnv, Step};

use super::config::Strategy;
use super::update::Datasets;
use crate::error::{Result, TrainError};
use crate::expert::{Action, Expert, Input};
use crate::model::{self, Model};

/// Who acts in a DAgger episode and what it learns from.
pub(super) struct Dagger<'a> {
    pub model: &'a Model,
    pub expert: &'a Expert,
    pub strategy: Strategy,
    /// Heads whose training has finished.
    pub learnt: &'a [Head],
    /// The head being trained; `None` is a pure expert (warm-up) episode.
    pub stage: Option<Head>,
    /// Sample the learner's actions (else tanh of the mean, as deployed).
    pub explore: bool,
    /// Every learnt head drives its own phase (the pipeline stage), whatever the strategy.
    pub composing: bool,
    pub rng: &'a mut ChaCha8Rng,
    pub data: &'a mut Datasets,
    /// The phase of the state last acted on.
    phase: Behaviour,
    /// Whether the stage's behaviour completed (approach and grasp stages).
    completed: bool,
}

/// The label of `input`: the head whose dataset it joins and the expert's action for it.
/// The one place that decides what the learner imitates (the end-to-end stage imitates the
/// composed expert, the others the behaviour of the current phase).
pub(super) fn label(
    expert: &Expert,
    stage: Option<Head>,
    input: &Input,
) -> (Head, Behaviour, Action) {
    let phase = expert.phase(input);
    if stage == Some(Head::EndToEnd) {
        (Head::EndToEnd, phase, expert.act(input))
    } else {
        (phase.head(), phase, expert.behaviour_action(phase, input))
    }
}

/// The learner's action for `head`: sampled when `explore`, else tanh(mean).
fn learner_action(
    model: &Model,
    rng: &mut ChaCha8Rng,
    head: Head,
    input: &Input,
    explore: bool,
) -> Result<Action> {
    let x = model::input_tensor(input)?;
    let f = model.features(&x)?;
    let (mean, log_std) = model.head(head, &f)?;
    let mean = mean.flatten_all().and_then(|t| t.to_vec1::<f32>())?;
    let log_std = log_std.flatten_all().and_then(|t| t.to_vec1::<f32>())?;
    Ok(std::array::from_fn(|k| {
        let noise: f32 = if explore {
            rng.sample(StandardNormal)
        } else {
            0.0
        };
        (mean[k] + log_std[k].exp() * noise).tanh()
    }))
}

impl Agent for Dagger<'_> {
    type Error = TrainError;

    fn act(&mut self, input: &Input) -> Result<Action> {
        let (label_head, phase, label) = label(self.expert, self.stage, input);
        self.phase = phase;
        self.data.per_head[label_head.index()].push((*input, label));
        let learner =
            |head, explore, me: &mut Self| learner_action(me.model, me.rng, head, input, explore);
        match self.stage {
            None => Ok(label),
            Some(Head::EndToEnd) => learner(Head::EndToEnd, self.explore, self),
            Some(h) if h == phase.head() => learner(h, self.explore, self),
            Some(_)
                if (self.composing || self.strategy.sequential())
                    && self.learnt.contains(&phase.head()) =>
            {
                learner(phase.head(), false, self)
            }
            Some(_) => Ok(label),
        }
    }

    fn observe(&mut self, _input: &Input, step: &Step) -> Result<()> {
        let next = step.observation.policy_input();
        let behaviour = match self.stage {
            Some(Head::Approach) => Behaviour::Approach,
            Some(Head::Grasp) => Behaviour::Grasp,
            _ => return Ok(()),
        };
        self.completed |= self.phase == behaviour && self.expert.done(behaviour, &next);
        Ok(())
    }
}

impl<'a> Dagger<'a> {
    /// Runs the episode from `seed`. Returns whether the stage's behaviour succeeded
    /// (approach and grasp: completed; otherwise the episode's final success) and the
    /// simulator seconds.
    ///
    /// # Errors
    /// A tensor or simulator error.
    pub fn run(mut self, env: &mut FetchEnv, seed: u64) -> Result<(bool, f64)> {
        let end = drive_episode(env, &mut self, seed)?;
        let success = match self.stage {
            Some(Head::Approach) | Some(Head::Grasp) => self.completed,
            _ => end.success,
        };
        Ok((success, end.env_time_s))
    }

    /// A new episode's agent (see the fields).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        model: &'a Model,
        expert: &'a Expert,
        strategy: Strategy,
        learnt: &'a [Head],
        stage: Option<Head>,
        (explore, composing): (bool, bool),
        rng: &'a mut ChaCha8Rng,
        data: &'a mut Datasets,
    ) -> Dagger<'a> {
        Dagger {
            model,
            expert,
            strategy,
            learnt,
            stage,
            explore,
            composing,
            rng,
            data,
            phase: Behaviour::Approach,
            completed: false,
        }
    }
}
