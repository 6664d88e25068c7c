//! What an agent is shown under a profile: the sensor's input to act on and, beside it,
//! the true state (for privileged teachers and oracles only).

mod common;

use common::env;
use sim_harness::Step;
use sim_harness::conditions::{Perturbation, Profile};
use sim_harness::rollout::{Agent, Conditions, drive_episode_in};
use sim_harness::{Object, SimError, Task};

/// Records what it is shown and what the simulator then reports; always opens the
/// gripper and moves up a little.
#[derive(Default)]
struct Recorder {
    inputs: Vec<[f32; 28]>,
    truths: Vec<[f32; 28]>,
    after: Vec<[f32; 28]>,
}

impl Agent for Recorder {
    type Error = SimError;
    fn act(&mut self, _input: &[f32; 28]) -> Result<[f32; 5], SimError> {
        unreachable!("drive_episode_in shows agents the truth beside the input")
    }
    fn act_seeing(&mut self, input: &[f32; 28], truth: &[f32; 28]) -> Result<[f32; 5], SimError> {
        self.inputs.push(*input);
        self.truths.push(*truth);
        Ok([0.1, 0.0, 0.2, 0.0, 1.0])
    }
    fn observe(&mut self, _input: &[f32; 28], step: &Step) -> Result<(), SimError> {
        self.after.push(step.observation.policy_input());
        Ok(())
    }
}

fn record(profile: Profile) -> Recorder {
    let mut e = env(Task::Rotated, Object::Cube);
    let mut conditions = Conditions::new(profile, Perturbation::None, Object::Cube);
    let mut agent = Recorder::default();
    drive_episode_in(&mut e, &mut agent, 17, &mut conditions).expect("episode");
    agent
}

#[test]
fn the_truth_is_the_simulators_state_and_the_input_is_the_sensors() {
    for profile in [Profile::ideal(), Profile::realistic()] {
        let seen = record(profile.clone());
        // Each step's truth is the state the previous step left: the simulator's own.
        assert_eq!(seen.truths[1..], seen.after[..seen.after.len() - 1]);
        let differing = seen
            .inputs
            .iter()
            .zip(&seen.truths)
            .filter(|(i, t)| i != t)
            .count();
        if profile.is_ideal() {
            assert_eq!(differing, 0, "ideal: the input is the truth");
        } else {
            assert_eq!(
                differing,
                seen.inputs.len(),
                "realistic: every input is corrupted"
            );
        }
    }
}
