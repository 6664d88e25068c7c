//! One choreographer training episode: the arbiter samples behaviours (with persistent
//! exploration early on), the chosen behaviour's head acts deterministically, and the
//! rewards of the condition are recorded per decision.

use candle_core::{D, Tensor};
use policy_core::arch::Behaviour;
use rand::Rng;
use rand::distr::Distribution;
use rand::distr::weighted::WeightedIndex;
use rand_chacha::ChaCha8Rng;
use sim_harness::rollout::{Agent, Conditions, drive_episode_in};
use sim_harness::{FetchEnv, Step};

use super::config::{A3cConfig, PreconditionFrom, Reward, Schedule};
use crate::error::{Result, TrainError};
use crate::expert::{Expert, Input};
use crate::model::{self, Model};

/// What one training episode of the arbiter saw, chose and earned, one entry per decision.
pub(super) struct Trajectory {
    /// The persistence this episode was sampled with.
    pub persistence: f64,
    /// Decisions that picked a behaviour whose precondition held.
    pub admissible: usize,
    /// Decisions whose sampled behaviour was also the most likely one: what the deployed
    /// (greedy) arbiter would have chosen. A policy that succeeds sampled with a low share
    /// is blending behaviours, and its greedy version is another controller.
    pub greedy: usize,
    pub inputs: Vec<Input>,
    pub choices: Vec<usize>,
    /// The behaviour the expert's phase logic names at each decision, on the state the
    /// precondition judges ([`A3cConfig::precondition_from`]): the guidance's labels.
    pub labels: Vec<usize>,
    /// Whether each choice could have come from persistence (it repeats the previous one).
    pub repeats: Vec<bool>,
    pub rewards: Vec<f64>,
    pub success: bool,
}

/// The arbiter and heads of `model` as an [`Agent`] recording a [`Trajectory`].
struct Choreographer<'a> {
    model: &'a Model,
    expert: &'a Expert,
    config: &'a A3cConfig,
    rng: &'a mut ChaCha8Rng,
    traj: Trajectory,
    h: Tensor,
    c: Tensor,
    active: Option<Behaviour>,
    /// The true state's policy input of the step being acted on: the dense reward is a
    /// training signal of the simulator, computed from the true state (its precondition
    /// penalty optionally from the sensed input: [`PreconditionFrom`]), while the arbiter
    /// and heads see only what the sensors report.
    truth: Input,
}

/// Draws a behaviour index with probabilities `probs` (the arbiter's softmax).
fn sample_categorical(probs: &[f32], rng: &mut ChaCha8Rng) -> Result<usize> {
    let choice = WeightedIndex::new(probs)
        .map_err(|_| TrainError::Invariant("arbiter probabilities are not a distribution"))?;
    Ok(choice.sample(rng))
}

/// The state a decision is judged on: the one [`A3cConfig::precondition_from`] names.
fn judged<'a>(config: &A3cConfig, sensed: &'a Input, truth: &'a Input) -> &'a Input {
    match config.precondition_from {
        PreconditionFrom::TrueState => truth,
        PreconditionFrom::Sensed => sensed,
    }
}

/// Whether choosing `behaviour` was admissible (its precondition holds on the judged
/// state), and the decision's immediate reward: the dense condition's penalty when it
/// was not.
fn choice_penalty(
    config: &A3cConfig,
    expert: &Expert,
    behaviour: Behaviour,
    sensed: &Input,
    truth: &Input,
) -> (bool, f64) {
    let admissible = expert.precondition(behaviour, judged(config, sensed, truth));
    let penalty = match config.reward {
        Reward::Dense if !admissible => -config.wrong_choice_penalty,
        _ => 0.0,
    };
    (admissible, penalty)
}

impl Choreographer<'_> {
    /// One arbiter decision on `input` (features `f`): the LSTM steps, a behaviour is
    /// sampled (or kept), and its immediate reward (a dense-condition penalty) recorded.
    fn decide(&mut self, input: &Input, f: &Tensor) -> Result<()> {
        let (h2, c2) = self.model.lstm_step(f, &self.h, &self.c)?;
        let (logits, _) = self.model.actor_critic(&h2)?;
        let probs = candle_nn::ops::softmax(&logits, D::Minus1)
            .and_then(|p| p.flatten_all()?.to_vec1::<f32>())?;
        let persistence = self.traj.persistence;
        let previous = self.traj.choices.last().copied();
        let keep = match previous {
            Some(_) if persistence > 0.0 => self.rng.random::<f64>() < persistence,
            _ => false,
        };
        let choice = match previous {
            Some(p) if keep => p,
            _ => sample_categorical(&probs, self.rng)?,
        };
        self.traj.repeats.push(previous == Some(choice));
        let most_likely = probs
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, _)| i);
        self.traj.greedy += usize::from(most_likely == Some(choice));
        let behaviour =
            Behaviour::from_index(choice).ok_or(TrainError::Invariant("bad behaviour index"))?;
        let (admissible, penalty) =
            choice_penalty(self.config, self.expert, behaviour, input, &self.truth);
        self.traj.admissible += usize::from(admissible);
        let label = self.expert.phase(judged(self.config, input, &self.truth));
        self.traj.inputs.push(*input);
        self.traj.choices.push(choice);
        self.traj.labels.push(label.index());
        self.traj.rewards.push(penalty);
        self.active = Some(behaviour);
        self.h = h2;
        self.c = c2;
        Ok(())
    }
}

impl Agent for Choreographer<'_> {
    type Error = TrainError;

    fn act(&mut self, input: &Input) -> Result<[f32; 5]> {
        self.act_seeing(input, input)
    }

    fn act_seeing(&mut self, input: &Input, truth: &Input) -> Result<[f32; 5]> {
        self.truth = *truth;
        let f = self.model.features(&model::input_tensor(input)?)?;
        let decide = match (self.config.schedule, self.active) {
            (Schedule::EveryStep, _) | (_, None) => true,
            (Schedule::OnCompletion, Some(b)) => self.expert.done(b, input),
        };
        if decide {
            self.decide(input, &f)?;
        }
        let behaviour = self
            .active
            .ok_or(TrainError::Invariant("no active behaviour"))?;
        let (mean, _) = self.model.head(behaviour.head(), &f)?;
        let action: Vec<f32> = mean
            .tanh()
            .and_then(|t| t.flatten_all()?.to_vec1::<f32>())?;
        Ok(std::array::from_fn(|k| action[k]))
    }

    /// Dense condition: +1 on the decision whose behaviour completed in this step.
    fn observe(&mut self, _input: &Input, step: &Step) -> Result<()> {
        if let Some(behaviour) = self.active {
            let next = step.observation.policy_input();
            let completed =
                !self.expert.done(behaviour, &self.truth) && self.expert.done(behaviour, &next);
            if let Some(r) = self.traj.rewards.last_mut()
                && self.config.reward == Reward::Dense
                && completed
            {
                *r += 1.0;
            }
        }
        Ok(())
    }
}

/// Runs one episode from `seed` under `conditions` with the arbiter sampling behaviours (persistence
/// `persistence`); returns the trajectory and the simulator seconds.
///
/// # Errors
/// A tensor or simulator error.
pub(super) fn rollout(
    model: &Model,
    (env, conditions): (&mut FetchEnv, &mut Conditions),
    expert: &Expert,
    config: &A3cConfig,
    persistence: f64,
    seed: u64,
    rng: &mut ChaCha8Rng,
) -> Result<(Trajectory, f64)> {
    let (h, c) = Model::zero_state()?;
    let mut agent = Choreographer {
        model,
        expert,
        config,
        rng,
        traj: Trajectory {
            persistence,
            admissible: 0,
            greedy: 0,
            inputs: Vec::new(),
            choices: Vec::new(),
            labels: Vec::new(),
            repeats: Vec::new(),
            rewards: Vec::new(),
            success: false,
        },
        h,
        c,
        active: None,
        truth: [0.0; 28],
    };
    let end = drive_episode_in(env, &mut agent, seed, conditions)?;
    let mut traj = agent.traj;
    traj.success = end.success;
    if let Some(r) = traj.rewards.last_mut()
        && traj.success
    {
        *r += config.success_reward;
    }
    Ok((traj, end.env_time_s))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// A gripper hovering 4 cm over the block, centred on it as sensed and 1.5 cm off it
    /// in truth (a camera bias the estimator cannot see).
    fn hover_off_by_the_bias() -> (Input, Input) {
        use sim_harness::layout::{GRIPPER_STATE, OBJECT_REL_POS};
        let mut sensed = [0.0f32; 28];
        sensed[GRIPPER_STATE].copy_from_slice(&[0.05, 0.05]);
        sensed[OBJECT_REL_POS].copy_from_slice(&[0.002, -0.001, -0.04]);
        let mut truth = sensed;
        truth[OBJECT_REL_POS.start] = 0.015;
        (sensed, truth)
    }

    #[test]
    fn the_precondition_penalty_judges_the_state_the_configuration_names() {
        let expert = Expert::new(
            sim_harness::Object::Cube,
            0.425,
            crate::expert::ExpertConfig::default(),
        );
        let (sensed, truth) = hover_off_by_the_bias();
        assert_eq!(expert.phase(&sensed), Behaviour::Grasp);
        assert_eq!(expert.phase(&truth), Behaviour::Approach);
        let on = |from| A3cConfig {
            precondition_from: from,
            ..A3cConfig::default()
        };
        let penalty = -A3cConfig::default().wrong_choice_penalty;
        let truth_judged = on(PreconditionFrom::TrueState);
        assert_eq!(
            choice_penalty(&truth_judged, &expert, Behaviour::Grasp, &sensed, &truth),
            (false, penalty)
        );
        assert_eq!(
            choice_penalty(&truth_judged, &expert, Behaviour::Approach, &sensed, &truth),
            (true, 0.0)
        );
        let sensed_judged = on(PreconditionFrom::Sensed);
        assert_eq!(
            choice_penalty(&sensed_judged, &expert, Behaviour::Grasp, &sensed, &truth),
            (true, 0.0)
        );
        assert_eq!(
            choice_penalty(
                &sensed_judged,
                &expert,
                Behaviour::Approach,
                &sensed,
                &truth
            ),
            (false, penalty)
        );
        let sparse = A3cConfig {
            reward: Reward::Sparse,
            ..sensed_judged
        };
        assert_eq!(
            choice_penalty(&sparse, &expert, Behaviour::Approach, &sensed, &truth),
            (false, 0.0)
        );
    }

    #[test]
    fn categorical_sampling_follows_the_probabilities() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let probs = [0.2f32, 0.5, 0.3];
        let mut counts = [0usize; 3];
        let n = 20_000;
        for _ in 0..n {
            counts[sample_categorical(&probs, &mut rng).expect("a distribution")] += 1;
        }
        for (c, p) in counts.iter().zip(probs) {
            // Four standard deviations of a frequency over 20,000 draws is under 0.015.
            assert!((*c as f32 / n as f32 - p).abs() < 0.015, "{counts:?}");
        }
        assert_eq!(
            sample_categorical(&[0.0, 1.0, 0.0], &mut rng).expect("one-hot"),
            1
        );
        assert!(sample_categorical(&[0.0, 0.0, 0.0], &mut rng).is_err());
    }
}
