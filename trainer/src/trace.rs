//! Step-by-step traces of evaluated episodes (`trainer eval --trace`): what the policy was
//! given, which behaviour it chose, and what the expert's phase logic calls for on the true
//! state and on the sensed one. This is how a failure is diagnosed: a knocked episode in
//! which the arbiter keeps approach while the gripper hovers over the block, as sensed,
//! shows up as a run of `"behaviour": "approach"` beside `"phase_sensed": "grasp"`.

use policy_core::Policy;
use policy_core::layout::{GRIP_POS, GRIPPER_STATE, OBJECT_POS};
use serde::Serialize;
use sim_harness::rollout::{Agent, PolicyController, PolicyStep, drive_episode_in};
use sim_harness::{FetchEnv, RewardKind, SimError, Step};

use crate::error::{Result, TrainError};
use crate::evaluate::Evaluation;
use crate::expert::{Expert, Input};

/// One control step of a traced episode (one JSON line).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TraceStep {
    pub episode_seed: u64,
    /// The control step, from 1.
    pub step: usize,
    /// The arbiter's choice and its probability (absent when the arbiter does not
    /// sequence, or refused the input).
    pub behaviour: Option<&'static str>,
    pub probability: Option<f32>,
    /// policy-core refused the input and the safe action was sent.
    pub refused: bool,
    /// The behaviour the expert's phase logic calls for on the true state, and on the
    /// input the policy was given.
    pub phase_true: &'static str,
    pub phase_sensed: &'static str,
    /// True gripper and block positions (m), and the block as the policy was given it.
    pub gripper: [f32; 3],
    pub block: [f32; 3],
    pub block_sensed: [f32; 3],
    /// Finger opening (sum of both finger joints, m).
    pub finger_width: f32,
    pub action: [f32; 5],
    /// Distance from block to goal after the step (m), and whether it is within the
    /// success threshold.
    pub goal_distance: f64,
    pub success: bool,
}

fn v3(input: &Input, range: std::ops::Range<usize>) -> [f32; 3] {
    [
        input[range.start],
        input[range.start + 1],
        input[range.start + 2],
    ]
}

/// A [`PolicyController`] that records a [`TraceStep`] per step.
struct Tracer<'a> {
    controller: PolicyController<'a>,
    expert: &'a Expert,
    seed: u64,
    /// The step being acted on: its inputs and what the controller did.
    acting: Option<(Input, Input, PolicyStep)>,
    steps: Vec<TraceStep>,
}

impl Agent for Tracer<'_> {
    type Error = SimError;

    fn act(&mut self, input: &Input) -> std::result::Result<[f32; 5], SimError> {
        self.act_seeing(input, input)
    }

    fn act_seeing(
        &mut self,
        input: &Input,
        truth: &Input,
    ) -> std::result::Result<[f32; 5], SimError> {
        let step = self.controller.step_seeing(input, truth);
        self.acting = Some((*input, *truth, step));
        Ok(step.action)
    }

    fn observe(&mut self, _input: &Input, step: &Step) -> std::result::Result<(), SimError> {
        let Some((sensed, truth, acted)) = self.acting.take() else {
            return Ok(());
        };
        self.steps.push(TraceStep {
            episode_seed: self.seed,
            step: self.steps.len() + 1,
            behaviour: acted.behaviour.map(|b| b.head().name()),
            probability: acted.probability,
            refused: acted.refused,
            phase_true: self.expert.phase(&truth).head().name(),
            phase_sensed: self.expert.phase(&sensed).head().name(),
            gripper: v3(&truth, GRIP_POS),
            block: v3(&truth, OBJECT_POS),
            block_sensed: v3(&sensed, OBJECT_POS),
            finger_width: truth[GRIPPER_STATE.start] + truth[GRIPPER_STATE.start + 1],
            action: acted.action,
            goal_distance: step.observation.goal_distance(),
            success: step.is_success,
        });
        Ok(())
    }
}

/// Runs `blob` again on the episodes seeded `seeds` under `evaluation`'s conditions and
/// sequencing (one thread: a trace is for reading), every step recorded.
///
/// # Errors
/// [`TrainError::Blob`] when policy-core refuses the blob, or a simulator error.
pub fn trace(
    evaluation: &Evaluation,
    blob: &[u8],
    seeds: &[u64],
    expert: &Expert,
) -> Result<Vec<TraceStep>> {
    let policy = Policy::from_blob(blob).map_err(|e| TrainError::Blob {
        what: "the traced policy".into(),
        problem: e.to_string(),
    })?;
    let mut env = FetchEnv::new(evaluation.scene, evaluation.task, RewardKind::Sparse)?;
    let mut conditions = evaluation.conditions();
    evaluation.sequencing.in_rollout(|sequencing| {
        let mut steps = Vec::new();
        for &seed in seeds {
            let mut tracer = Tracer {
                controller: PolicyController::new(policy, sequencing),
                expert,
                seed,
                acting: None,
                steps: Vec::new(),
            };
            drive_episode_in(&mut env, &mut tracer, seed, &mut conditions)?;
            steps.append(&mut tracer.steps);
        }
        Ok(steps)
    })
}

/// Writes `steps` to `path` as JSON lines, atomically.
///
/// # Errors
/// [`TrainError::Json`] or a write error naming `path`.
pub fn write_json_lines(path: &std::path::Path, steps: &[TraceStep]) -> Result<()> {
    let mut out = Vec::new();
    for step in steps {
        serde_json::to_writer(&mut out, step).map_err(TrainError::json(path))?;
        out.push(b'\n');
    }
    Ok(atomic_file::write(path, &out)?)
}
