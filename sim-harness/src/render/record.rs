//! Rendering must not change a rollout, so it never runs inside one: an episode runs as
//! usual through [`rollout::run_episode`] with a recording wrapper around the controller,
//! and is then replayed from the same initial conditions with the recorded actions, one
//! rendered frame per step. The replay checks every step's policy input against the
//! recorded one, so a replay that drifted would be an error, not a wrong video.
//!
//! Under a condition profile the recording runs through [`rollout::run_episode_in`], and
//! the replay repeats what the conditions did: the episode's dynamics and length, the
//! sensor (whose draws are seeded by the episode seed, so it reports the same inputs
//! again) and the knock.

use crate::env::{FetchEnv, Observation};
use crate::layout::{POLICY_ACTION_LEN, POLICY_INPUT_LEN};
use crate::rollout::{self, Conditions, Controller, EpisodeResult, PolicyController};

use super::RenderError;

/// What the overlay says about one decision.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decision {
    /// The active behaviour (the arbiter's choice, or the expert's phase), when known.
    pub behaviour: Option<&'static str>,
    /// The arbiter's probability of that behaviour.
    pub probability: Option<f32>,
}

/// A controller that can say which behaviour produced each action.
pub trait Narrated {
    /// Called at the start of every episode.
    fn reset(&mut self);
    /// The action for this policy input and the decision behind it.
    fn decide(&mut self, input: &[f32; POLICY_INPUT_LEN]) -> ([f32; POLICY_ACTION_LEN], Decision);
}

impl Narrated for PolicyController<'_> {
    fn reset(&mut self) {
        Controller::reset(self);
    }

    fn decide(&mut self, input: &[f32; POLICY_INPUT_LEN]) -> ([f32; POLICY_ACTION_LEN], Decision) {
        let step = self.step(input);
        let behaviour = if step.refused {
            Some("refused")
        } else {
            step.behaviour.map(|b| b.name())
        };
        (
            step.action,
            Decision {
                behaviour,
                probability: step.probability,
            },
        )
    }
}

/// One episode as it ran: its result and, per step, the input seen, the action sent and
/// the decision behind it.
#[derive(Clone, Debug)]
pub struct RecordedEpisode {
    pub result: EpisodeResult,
    pub inputs: Vec<[f32; POLICY_INPUT_LEN]>,
    pub actions: Vec<[f32; POLICY_ACTION_LEN]>,
    pub decisions: Vec<Decision>,
}

/// Wraps a [`Narrated`] controller as a plain [`Controller`] and keeps what it did.
struct Recorder<'c, N: ?Sized> {
    inner: &'c mut N,
    inputs: Vec<[f32; POLICY_INPUT_LEN]>,
    actions: Vec<[f32; POLICY_ACTION_LEN]>,
    decisions: Vec<Decision>,
}

impl<N: Narrated + ?Sized> Controller for Recorder<'_, N> {
    fn reset(&mut self) {
        self.inner.reset();
        self.inputs.clear();
        self.actions.clear();
        self.decisions.clear();
    }

    fn act(&mut self, input: &[f32; POLICY_INPUT_LEN]) -> [f32; POLICY_ACTION_LEN] {
        let (action, decision) = self.inner.decide(input);
        self.inputs.push(*input);
        self.actions.push(action);
        self.decisions.push(decision);
        action
    }
}

/// Runs one episode from `seed` exactly as [`rollout::run_episode`] does, recording it.
///
/// # Errors
/// A simulator error of the episode.
pub fn record_episode<N: Narrated + ?Sized>(
    env: &mut FetchEnv,
    controller: &mut N,
    seed: u64,
) -> Result<RecordedEpisode, RenderError> {
    let mut ideal = Conditions::ideal(env.object());
    record_episode_in(env, controller, seed, &mut ideal)
}

/// [`record_episode`] under `conditions`, exactly as [`rollout::run_episode_in`] runs it.
///
/// # Errors
/// A simulator error of the episode.
pub fn record_episode_in<N: Narrated + ?Sized>(
    env: &mut FetchEnv,
    controller: &mut N,
    seed: u64,
    conditions: &mut Conditions,
) -> Result<RecordedEpisode, RenderError> {
    let mut recorder = Recorder {
        inner: controller,
        inputs: Vec::new(),
        actions: Vec::new(),
        decisions: Vec::new(),
    };
    let result = rollout::run_episode_in(env, &mut recorder, seed, conditions)?;
    Ok(RecordedEpisode {
        result,
        inputs: recorder.inputs,
        actions: recorder.actions,
        decisions: recorder.decisions,
    })
}

/// Replays `episode` in `env` under `conditions` (those it was recorded under), calling
/// `on_state(env, k, observation)` for the reset state (k = 0) and after every step k, with
/// the true observation. Returns whether the replay ended in success.
///
/// # Errors
/// [`RenderError::ReplayDiverged`] when a replayed policy input differs from the recorded
/// one, a simulator error, or whatever `on_state` returns.
pub fn replay_episode(
    env: &mut FetchEnv,
    episode: &RecordedEpisode,
    conditions: &Conditions,
    mut on_state: impl FnMut(&mut FetchEnv, usize, &Observation) -> Result<(), RenderError>,
) -> Result<bool, RenderError> {
    let seed = episode.result.seed;
    let mut conditions = conditions.clone();
    let mut knocker = conditions.begin(env, seed)?;
    let mut observation = env.reset_to(&episode.result.initial)?;
    let mut success = false;
    for (k, action) in episode.actions.iter().enumerate() {
        let seen = conditions.sense(&observation);
        if seen != episode.inputs[k] {
            return Err(RenderError::ReplayDiverged { seed, step: k });
        }
        on_state(env, k, &observation)?;
        conditions.commanded(action);
        let action = env.task().from_policy_action(&action.map(f64::from));
        let mut step = env.step(&action)?;
        crate::rollout::knock_after(env, &mut knocker, &mut step);
        success = step.is_success && step.fault.is_none();
        observation = step.observation;
    }
    on_state(env, episode.actions.len(), &observation)?;
    Ok(success)
}
