//! One DAgger episode of behaviour cloning: the expert's phase logic sequences it, the
//! learner (or the expert, or an already-learnt head) acts, and every visited state is
//! labelled by the expert into the dataset of the head whose phase it is.

use policy_core::arch::{Behaviour, Head};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use sim_harness::rollout::{Agent, Conditions, drive_episode_in};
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
        self.act_seeing(input, input)
    }

    /// The privileged teacher: the expert sequences the episode and labels the state from
    /// the true state (`truth`), while the learner acts on, and its dataset pairs the
    /// label with, what the sensors report (`input`). Under ideal conditions they are the
    /// same.
    fn act_seeing(&mut self, input: &Input, truth: &Input) -> Result<Action> {
        let (label_head, phase, label) = label(self.expert, self.stage, truth);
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
    /// Runs the episode from `seed` under `conditions`. Returns whether the stage's behaviour succeeded
    /// (approach and grasp: completed; otherwise the episode's final success) and the
    /// simulator seconds.
    ///
    /// # Errors
    /// A tensor or simulator error.
    pub fn run(
        mut self,
        env: &mut FetchEnv,
        seed: u64,
        conditions: &mut Conditions,
    ) -> Result<(bool, f64)> {
        let end = drive_episode_in(env, &mut self, seed, conditions)?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use sim_harness::layout::{OBJECT_POS, OBJECT_REL_POS};
    use sim_harness::{Object, RewardKind, Scene, Task};

    use crate::expert::ExpertConfig;

    #[test]
    fn the_teacher_labels_from_the_true_state_while_the_learner_sees_the_sensor() {
        let scene = Scene::load(Object::Cube).expect("provisioned scene");
        let expert = Expert::new(
            Object::Cube,
            scene.initial().height_offset,
            ExpertConfig::default(),
        );
        let mut env = FetchEnv::new(&scene, Task::Rotated, RewardKind::Sparse).expect("env");
        let truth = env.reset_seeded(4).policy_input();
        // What a miscalibrated camera reports: the block 4 cm off in x.
        let mut seen = truth;
        seen[OBJECT_POS.start] += 0.04;
        seen[OBJECT_REL_POS.start] += 0.04;
        let model =
            Model::new(&mut ChaCha8Rng::seed_from_u64(1), &[0.0; 28], &[1.0; 28]).expect("model");
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut data = Datasets::default();
        let learnt = [Head::Approach, Head::Grasp, Head::Retract];
        let mut agent = Dagger::new(
            &model,
            &expert,
            Strategy::SeparateFreeze,
            &learnt,
            Some(Head::Approach),
            (false, false),
            &mut rng,
            &mut data,
        );
        let acted = agent.act_seeing(&seen, &truth).expect("act");
        let (head, _, from_truth) = label(&expert, Some(Head::Approach), &truth);
        let (_, _, from_seen) = label(&expert, Some(Head::Approach), &seen);
        assert_ne!(
            from_truth, from_seen,
            "the offset must change the expert's action"
        );
        let stored = &data.per_head[head.index()];
        assert_eq!(stored.len(), 1);
        assert_eq!(stored[0].0, seen, "the learner's input is the sensor's");
        assert_eq!(stored[0].1, from_truth, "the label is the true state's");
        // The learner acted on what it saw.
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let own = learner_action(&model, &mut rng, Head::Approach, &seen, false).expect("act");
        assert_eq!(acted, own);
    }
}
