//! Scenario files (initial conditions plus an action sequence) and their replay.
//!
//! Format: `{"object_xy":[x,y], "object_yaw":θ, "goal":[x,y,z],
//! "actions":[[...], ...]}`, `object_yaw` only for `rotated`. Replay writes JSON lines: line 0
//! is the reset observation, then one line per step. Numbers are printed as the shortest
//! decimal that reads back to the same f64.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::env::{FetchEnv, InitialConditions, MAX_EPISODE_STEPS, Observation, Task};
use crate::error::SimError;

/// A parsed and validated scenario.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    pub conditions: InitialConditions,
    pub actions: Vec<Vec<f64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScenario {
    object_xy: Vec<f64>,
    #[serde(default)]
    object_yaw: Option<f64>,
    goal: Vec<f64>,
    actions: Vec<Vec<f64>>,
}

impl Scenario {
    /// Parses scenario JSON for `task`, checking every shape and number.
    ///
    /// # Errors
    /// [`SimError::Scenario`] naming the problem: malformed JSON, a wrong length, a
    /// non-finite number, `object_yaw` on `gym-v4`, or too many actions. (Whether the object
    /// is on the table is checked by [`FetchEnv::reset_to`].)
    pub fn parse(json: &str, task: Task) -> Result<Scenario, SimError> {
        let raw: RawScenario = serde_json::from_str(json)
            .map_err(|e| SimError::Scenario(format!("malformed scenario JSON: {e}")))?;
        let object_xy: [f64; 2] = raw.object_xy.as_slice().try_into().map_err(|_| {
            SimError::Scenario(format!(
                "object_xy has {} numbers, expected 2",
                raw.object_xy.len()
            ))
        })?;
        let goal: [f64; 3] = raw.goal.as_slice().try_into().map_err(|_| {
            SimError::Scenario(format!("goal has {} numbers, expected 3", raw.goal.len()))
        })?;
        if task == Task::GymV4 && raw.object_yaw.is_some() {
            return Err(SimError::Scenario(
                "object_yaw is only valid for task `rotated`".into(),
            ));
        }
        if raw.actions.len() > MAX_EPISODE_STEPS {
            return Err(SimError::Scenario(format!(
                "{} actions, but episodes are truncated after {MAX_EPISODE_STEPS} steps",
                raw.actions.len()
            )));
        }
        let expected = task.action_len();
        for (i, action) in raw.actions.iter().enumerate() {
            if action.len() != expected {
                return Err(SimError::Scenario(format!(
                    "action {i} has {} components, task `{}` takes {expected}",
                    action.len(),
                    task.name()
                )));
            }
            if let Some(v) = action.iter().find(|v| !v.is_finite()) {
                return Err(SimError::Scenario(format!(
                    "action {i} has a non-finite number {v}"
                )));
            }
        }
        let object_yaw = raw.object_yaw.unwrap_or(0.0);
        let finite = object_xy
            .iter()
            .chain(&goal)
            .chain([&object_yaw])
            .all(|v| v.is_finite());
        if !finite {
            return Err(SimError::Scenario(
                "non-finite number in object_xy, object_yaw or goal".into(),
            ));
        }
        Ok(Scenario {
            conditions: InitialConditions {
                object_xy,
                object_yaw,
                goal,
            },
            actions: raw.actions,
        })
    }

    /// Reads and parses a scenario file.
    pub fn load(path: &Path, task: Task) -> Result<Scenario, SimError> {
        let text = std::fs::read_to_string(path).map_err(|source| SimError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Scenario::parse(&text, task)
    }
}

/// One replay output line.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReplayLine {
    pub t: usize,
    pub observation: Vec<f64>,
    pub achieved_goal: Vec<f64>,
    pub desired_goal: Vec<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reward: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub is_success: Option<bool>,
    /// Present when the simulator faulted on this step (the replay stops there).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sim_fault: Option<String>,
}

impl ReplayLine {
    fn new(t: usize, o: &Observation) -> ReplayLine {
        ReplayLine {
            t,
            observation: o.observation.to_vec(),
            achieved_goal: o.achieved_goal.to_vec(),
            desired_goal: o.desired_goal.to_vec(),
            reward: None,
            is_success: None,
            sim_fault: None,
        }
    }
}

/// Replays `scenario` in `env` and returns the trajectory.
pub fn replay(env: &mut FetchEnv, scenario: &Scenario) -> Result<Vec<ReplayLine>, SimError> {
    let reset = env.reset_to(&scenario.conditions)?;
    let mut lines = vec![ReplayLine::new(0, &reset)];
    for (i, action) in scenario.actions.iter().enumerate() {
        let step = env.step(action)?;
        let mut line = ReplayLine::new(i + 1, &step.observation);
        line.reward = Some(step.reward);
        line.is_success = Some(step.is_success);
        line.sim_fault = step.fault.as_ref().map(|f| format!("{f:?}"));
        let stop = step.fault.is_some();
        lines.push(line);
        if stop {
            break;
        }
    }
    Ok(lines)
}

/// Writes `lines` as JSON lines to `path` atomically (temp file, then rename).
pub fn write_jsonl(path: &Path, lines: &[ReplayLine]) -> Result<(), SimError> {
    let mut text = Vec::new();
    for line in lines {
        serde_json::to_writer(&mut text, line).map_err(|e| SimError::Io {
            path: path.to_path_buf(),
            source: std::io::Error::other(e),
        })?;
        text.push(b'\n');
    }
    Ok(atomic_file::write(path, &text)?)
}
