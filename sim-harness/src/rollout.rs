//! Closed-loop episodes: any controller mapping the 28-float policy input to the five-float
//! policy action, run in one environment or across threads.
//!
//! Episode `i` of a run always uses seed `episode_seeds[i]`, whichever thread runs it, so
//! results do not depend on the thread count.

use policy_core::arch::{Behaviour, Head};
use policy_core::{Policy, PolicyState};

use crate::conditions::{KNOCK_EPISODE_STEPS, KnockPlan, Knocker, Perturbation, Profile, Sensor};
use crate::env::{
    FetchEnv, InitialConditions, MAX_EPISODE_STEPS, Observation, RewardKind, Step, Task,
};
use crate::error::SimError;
use crate::estimator::{Estimator, for_profile};
use crate::layout::{POLICY_ACTION_LEN, POLICY_INPUT_LEN};
use crate::scene::Scene;

pub use crate::controller::Controller;

/// Which head drives the robot when a [`PolicyController`] steps.
#[derive(Clone, Copy)]
pub enum Sequencing<'a> {
    /// The blob's learnt arbiter (deployed models).
    Arbiter,
    /// One head for the whole episode (end-to-end models).
    Head(Head),
    /// An outside rule picks the head from the true state's policy input (the expert's
    /// phase logic, to judge behaviours before a choreographer exists: an oracle of the
    /// simulation, so under a noisy profile it judges the heads, not its own sequencing).
    /// The heads still act on what the sensors report.
    Selector(&'a (dyn Fn(&[f32; POLICY_INPUT_LEN]) -> Head + Sync)),
}

impl std::fmt::Debug for Sequencing<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Sequencing::Arbiter => f.write_str("Arbiter"),
            Sequencing::Head(head) => f.debug_tuple("Head").field(head).finish(),
            Sequencing::Selector(_) => f.write_str("Selector"),
        }
    }
}

/// What one [`PolicyController::step`] produced.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PolicyStep {
    pub action: [f32; POLICY_ACTION_LEN],
    /// The arbiter's choice, when the arbiter ran and policy-core accepted the input.
    pub behaviour: Option<Behaviour>,
    /// The arbiter's probability of `behaviour`.
    pub probability: Option<f32>,
    /// policy-core refused the input (for example a non-finite observation); `action` is
    /// then the state's safe action.
    pub refused: bool,
}

/// The one [`Controller`] over policy-core: a decoded blob, its recurrent state and a
/// [`Sequencing`]. Evaluation, parity and the in-process link all drive the policy
/// through it, so they measure exactly what ships.
pub struct PolicyController<'a> {
    policy: Policy<'a>,
    state: PolicyState,
    sequencing: Sequencing<'a>,
    /// Steps whose input policy-core refused (the safe action was sent instead).
    pub refused_steps: usize,
}

impl<'a> PolicyController<'a> {
    pub fn new(policy: Policy<'a>, sequencing: Sequencing<'a>) -> Self {
        PolicyController {
            policy,
            state: PolicyState::new(),
            sequencing,
            refused_steps: 0,
        }
    }

    /// One control step, with the behaviour the arbiter chose.
    pub fn step(&mut self, input: &[f32; POLICY_INPUT_LEN]) -> PolicyStep {
        self.step_seeing(input, input)
    }

    /// [`PolicyController::step`] with the true state's input for a
    /// [`Sequencing::Selector`] (the policy itself sees only `input`).
    pub fn step_seeing(
        &mut self,
        input: &[f32; POLICY_INPUT_LEN],
        truth: &[f32; POLICY_INPUT_LEN],
    ) -> PolicyStep {
        let out = match self.sequencing {
            Sequencing::Arbiter => self.policy.step(&mut self.state, input).map(|o| {
                let chosen = o.behaviour.map(|b| o.probabilities[b.index()]);
                (o.action, o.behaviour, chosen)
            }),
            Sequencing::Head(head) => self
                .policy
                .head_action(head, input, None)
                .map(|o| (o.action, None, None)),
            Sequencing::Selector(select) => self
                .policy
                .head_action(select(truth), input, None)
                .map(|o| (o.action, None, None)),
        };
        match out {
            Ok((action, behaviour, probability)) => PolicyStep {
                action,
                behaviour,
                probability,
                refused: false,
            },
            Err(_) => {
                self.refused_steps += 1;
                PolicyStep {
                    action: self.state.safe_action(),
                    behaviour: None,
                    probability: None,
                    refused: true,
                }
            }
        }
    }
}

impl Controller for PolicyController<'_> {
    fn reset(&mut self) {
        self.state.reset();
    }

    fn act(&mut self, input: &[f32; POLICY_INPUT_LEN]) -> [f32; POLICY_ACTION_LEN] {
        self.step(input).action
    }

    fn act_seeing(
        &mut self,
        input: &[f32; POLICY_INPUT_LEN],
        truth: &[f32; POLICY_INPUT_LEN],
    ) -> [f32; POLICY_ACTION_LEN] {
        self.step_seeing(input, truth).action
    }
}

/// What one episode did. Equality compares outcomes only, not `env_time_s` (a timing).
#[derive(Clone, Debug)]
pub struct EpisodeResult {
    pub seed: u64,
    pub initial: InitialConditions,
    /// Success at the final step (gymnasium's convention for success rate).
    pub success: bool,
    /// First step at which the block was within the threshold of the goal.
    pub first_success_step: Option<usize>,
    pub steps: usize,
    pub sim_fault: bool,
    /// Seconds spent inside the simulator (reset and steps), excluding the controller.
    pub env_time_s: f64,
}

impl PartialEq for EpisodeResult {
    fn eq(&self, other: &Self) -> bool {
        self.seed == other.seed
            && self.initial == other.initial
            && self.success == other.success
            && self.first_success_step == other.first_success_step
            && self.steps == other.steps
            && self.sim_fault == other.sim_fault
    }
}

/// The conditions an episode runs under: a profile (what the policy sees, how the world
/// behaves; [`crate::conditions`]) and a perturbation. One per controller, like the
/// controller's own state; every draw is seeded by the episode seed.
#[derive(Clone, Debug)]
pub struct Conditions {
    pub profile: Profile,
    pub perturbation: Perturbation,
    sensor: Sensor,
    /// The controller's estimator, when the profile puts one in front of it (built for
    /// the episode's task in [`Conditions::begin`]).
    estimator: Option<Estimator>,
}

impl Conditions {
    pub fn new(profile: Profile, perturbation: Perturbation, object: crate::Object) -> Self {
        let sensor = Sensor::new(&profile, object.yaw_period());
        Conditions {
            profile,
            perturbation,
            sensor,
            estimator: None,
        }
    }

    /// The simulator as it is: the true state, at once, nominal dynamics, no perturbation.
    pub fn ideal(object: crate::Object) -> Self {
        Conditions::new(Profile::ideal(), Perturbation::None, object)
    }

    /// Prepares `env` for the episode seeded `seed`: its dynamics, its length, the
    /// sensor's calibration, and the knock (if any) to come.
    pub(crate) fn begin(
        &mut self,
        env: &mut FetchEnv,
        seed: u64,
    ) -> Result<Option<Knocker>, SimError> {
        env.set_dynamics(&self.profile.draw_dynamics(seed))?;
        let knocker =
            (self.perturbation == Perturbation::Knock).then(|| Knocker::new(KnockPlan::draw(seed)));
        env.set_episode_steps(if knocker.is_some() {
            KNOCK_EPISODE_STEPS
        } else {
            MAX_EPISODE_STEPS
        });
        self.sensor.begin_episode(seed);
        self.estimator = self.profile.estimator.then(|| {
            let gripper_yaw = env.task() == Task::Rotated;
            let yaw_period = env.object().yaw_period();
            Estimator::new(for_profile(&self.profile, yaw_period, gripper_yaw))
        });
        Ok(knocker)
    }

    /// What the policy is given of `observation` at this step: the sensor's report, or
    /// the estimator's estimate from it.
    pub(crate) fn sense(&mut self, observation: &Observation) -> [f32; POLICY_INPUT_LEN] {
        let report = self
            .sensor
            .observe(&observation.observation, &observation.desired_goal);
        match &mut self.estimator {
            Some(estimator) => estimator.estimate(&report),
            None => report,
        }
    }

    /// Tells the estimator (if any) the policy action sent this step.
    pub(crate) fn commanded(&mut self, action: &[f32; POLICY_ACTION_LEN]) {
        if let Some(estimator) = &mut self.estimator {
            estimator.commanded(action);
        }
    }
}

/// Lets a due knock happen after `step` (not on the truncating one) and makes `step`
/// report the state it left.
pub(crate) fn knock_after(env: &mut FetchEnv, knocker: &mut Option<Knocker>, step: &mut Step) {
    let knocked = !step.truncated
        && knocker
            .as_mut()
            .is_some_and(|k| k.after_step(env, &step.observation.achieved_goal));
    if knocked {
        step.observation = env.observe();
        step.is_success = step.observation.goal_distance() < crate::env::DISTANCE_THRESHOLD;
    }
}

/// One side of an episode run by [`drive_episode`]: it picks every action and sees every
/// step. Evaluation ([`Controller`]s), behaviour cloning and the choreographer's training
/// rollouts are all agents, so the episode loop (reset, act, step, time, stop) is written
/// once.
pub trait Agent {
    /// What acting can fail with; simulator errors convert into it.
    type Error: From<SimError>;
    /// The policy action for this policy input.
    ///
    /// # Errors
    /// Whatever the agent's own computation fails with; the episode stops there.
    fn act(
        &mut self,
        input: &[f32; POLICY_INPUT_LEN],
    ) -> Result<[f32; POLICY_ACTION_LEN], Self::Error>;
    /// The policy action given what the sensors report (`input`) and the true state's
    /// policy input (`truth`; the same under ideal conditions). Only a privileged teacher
    /// or a training signal may look at `truth` (behaviour cloning's expert labels from
    /// it); the default acts on `input` alone, as a deployed policy must.
    ///
    /// # Errors
    /// As [`Agent::act`].
    fn act_seeing(
        &mut self,
        input: &[f32; POLICY_INPUT_LEN],
        _truth: &[f32; POLICY_INPUT_LEN],
    ) -> Result<[f32; POLICY_ACTION_LEN], Self::Error> {
        self.act(input)
    }
    /// Called after every step with the input that was acted on and the step it led to
    /// (the last call is the truncating step).
    ///
    /// # Errors
    /// Whatever the agent's bookkeeping fails with; the episode stops there.
    fn observe(
        &mut self,
        _input: &[f32; POLICY_INPUT_LEN],
        _step: &Step,
    ) -> Result<(), Self::Error> {
        Ok(())
    }
}

/// A [`Controller`] as an [`Agent`] that cannot fail.
struct ControllerAgent<'c>(&'c mut dyn Controller);

impl Agent for ControllerAgent<'_> {
    type Error = SimError;
    fn act(
        &mut self,
        input: &[f32; POLICY_INPUT_LEN],
    ) -> Result<[f32; POLICY_ACTION_LEN], SimError> {
        Ok(self.0.act(input))
    }

    fn act_seeing(
        &mut self,
        input: &[f32; POLICY_INPUT_LEN],
        truth: &[f32; POLICY_INPUT_LEN],
    ) -> Result<[f32; POLICY_ACTION_LEN], SimError> {
        Ok(self.0.act_seeing(input, truth))
    }
}

/// Runs one full episode (until truncation) from `seed`, `agent` acting, under ideal
/// conditions.
///
/// # Errors
/// A simulator error, or the first error of `agent`.
pub fn drive_episode<A: Agent + ?Sized>(
    env: &mut FetchEnv,
    agent: &mut A,
    seed: u64,
) -> Result<EpisodeResult, A::Error> {
    let mut ideal = Conditions::ideal(env.object());
    drive_episode_in(env, agent, seed, &mut ideal)
}

/// [`drive_episode`] under `conditions`: the agent acts on what the profile's sensor
/// reports; success, reward and the step it sees are the true state's. Under ideal
/// conditions this is the plain loop, bit for bit.
///
/// # Errors
/// A simulator error, or the first error of `agent`.
pub fn drive_episode_in<A: Agent + ?Sized>(
    env: &mut FetchEnv,
    agent: &mut A,
    seed: u64,
    conditions: &mut Conditions,
) -> Result<EpisodeResult, A::Error> {
    let timer = std::time::Instant::now();
    let mut knocker = conditions.begin(env, seed)?;
    env.reseed(seed);
    let initial = env.sample_initial_conditions();
    let mut observation = env.reset_to(&initial)?;
    let mut env_time_s = timer.elapsed().as_secs_f64();
    let mut first_success_step = None;
    loop {
        let truth = observation.policy_input();
        let input = conditions.sense(&observation);
        let action = agent.act_seeing(&input, &truth)?;
        conditions.commanded(&action);
        let action = env.task().from_policy_action(&action.map(f64::from));
        let timer = std::time::Instant::now();
        let mut step = env.step(&action)?;
        knock_after(env, &mut knocker, &mut step);
        env_time_s += timer.elapsed().as_secs_f64();
        if step.is_success && first_success_step.is_none() {
            first_success_step = Some(env.steps());
        }
        agent.observe(&input, &step)?;
        if step.truncated {
            return Ok(EpisodeResult {
                seed,
                initial,
                success: step.is_success && step.fault.is_none(),
                first_success_step,
                steps: env.steps(),
                sim_fault: step.fault.is_some(),
                env_time_s,
            });
        }
        observation = step.observation;
    }
}

/// Runs one full episode (until truncation) from `seed`.
///
/// # Errors
/// A simulator error (reset or step).
pub fn run_episode(
    env: &mut FetchEnv,
    controller: &mut dyn Controller,
    seed: u64,
) -> Result<EpisodeResult, SimError> {
    controller.reset();
    drive_episode(env, &mut ControllerAgent(controller), seed)
}

/// [`run_episode`] under `conditions`.
///
/// # Errors
/// A simulator error (reset, dynamics or step).
pub fn run_episode_in(
    env: &mut FetchEnv,
    controller: &mut dyn Controller,
    seed: u64,
    conditions: &mut Conditions,
) -> Result<EpisodeResult, SimError> {
    controller.reset();
    drive_episode_in(env, &mut ControllerAgent(controller), seed, conditions)
}

/// Runs one episode per seed on `threads` threads, each with its own environment over the
/// shared scene and its own controller from `make_controller`. Results are in seed order.
///
/// # Errors
/// The first simulator error of any thread, or [`SimError::WorkerPanicked`].
pub fn run_episodes<C, F>(
    scene: &Scene,
    task: Task,
    seeds: &[u64],
    threads: usize,
    make_controller: F,
) -> Result<Vec<EpisodeResult>, SimError>
where
    C: Controller,
    F: Fn() -> C + Sync,
{
    let ideal = Conditions::ideal(scene.object());
    run_episodes_in(scene, task, seeds, threads, make_controller, &ideal)
}

/// [`run_episodes`] under `conditions` (each thread gets its own copy). Every draw of the
/// conditions is seeded by the episode seed, so results do not depend on the thread count.
///
/// # Errors
/// The first simulator error of any thread, or [`SimError::WorkerPanicked`].
pub fn run_episodes_in<C, F>(
    scene: &Scene,
    task: Task,
    seeds: &[u64],
    threads: usize,
    make_controller: F,
    conditions: &Conditions,
) -> Result<Vec<EpisodeResult>, SimError>
where
    C: Controller,
    F: Fn() -> C + Sync,
{
    run_episodes_until_failures(
        scene,
        task,
        seeds,
        threads,
        make_controller,
        conditions,
        None,
    )
}

/// [`run_episodes_in`] that gives up once more than `max_failures` episodes have failed
/// (`None`: never): the results of the seeds up to and including the failure that
/// exceeded it (in seed order), or of every seed. Threads take seeds in order and stop
/// taking them past the deciding failure, so the results are those of a serial run
/// stopped there, whatever the thread count; a stopping rule that cannot pass any more
/// spends no further episodes.
///
/// # Errors
/// As [`run_episodes_in`].
pub fn run_episodes_until_failures<C, F>(
    scene: &Scene,
    task: Task,
    seeds: &[u64],
    threads: usize,
    make_controller: F,
    conditions: &Conditions,
    max_failures: Option<usize>,
) -> Result<Vec<EpisodeResult>, SimError>
where
    C: Controller,
    F: Fn() -> C + Sync,
{
    use std::sync::Mutex;
    use std::sync::atomic::{AtomicUsize, Ordering};
    let next = AtomicUsize::new(0);
    // Seeds past `last` are not run; it only ever falls, never below the deciding
    // failure, because seeds are taken in order.
    let last = AtomicUsize::new(seeds.len().saturating_sub(1));
    let give_up = Mutex::new(GiveUp {
        failures: Vec::new(),
        max_failures,
    });
    let threads = threads.clamp(1, seeds.len().max(1));
    let worker = || -> Result<Vec<(usize, EpisodeResult)>, SimError> {
        let mut env = FetchEnv::new(scene, task, RewardKind::Sparse)?;
        let mut controller = make_controller();
        let mut conditions = conditions.clone();
        let mut done = Vec::new();
        loop {
            let i = next.fetch_add(1, Ordering::SeqCst);
            if i >= seeds.len() || i > last.load(Ordering::SeqCst) {
                return Ok(done);
            }
            let result = run_episode_in(&mut env, &mut controller, seeds[i], &mut conditions);
            let result = match result {
                Ok(r) => r,
                Err(e) => {
                    last.store(0, Ordering::SeqCst);
                    return Err(e);
                }
            };
            if !result.success && max_failures.is_some() {
                let mut g = give_up.lock().map_err(|_| SimError::WorkerPanicked)?;
                if let Some(bound) = g.fail(i) {
                    last.fetch_min(bound, Ordering::SeqCst);
                }
            }
            done.push((i, result));
        }
    };
    let parts: Vec<Result<Vec<(usize, EpisodeResult)>, SimError>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads).map(|_| s.spawn(worker)).collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or(Err(SimError::WorkerPanicked)))
            .collect()
    });
    let mut all = Vec::with_capacity(seeds.len());
    for part in parts {
        all.extend(part?);
    }
    all.sort_by_key(|(i, _)| *i);
    let last = last.load(Ordering::SeqCst);
    Ok(all
        .into_iter()
        .take_while(|(i, _)| *i <= last)
        .map(|(_, r)| r)
        .collect())
}

/// Failure indices seen so far (in order), and how many a run may have.
struct GiveUp {
    failures: Vec<usize>,
    max_failures: Option<usize>,
}

impl GiveUp {
    /// Records a failed episode; returns the new last index worth running, if it changed.
    fn fail(&mut self, index: usize) -> Option<usize> {
        let at = self.failures.partition_point(|&f| f < index);
        self.failures.insert(at, index);
        self.max_failures
            .and_then(|m| self.failures.get(m).copied())
    }
}
