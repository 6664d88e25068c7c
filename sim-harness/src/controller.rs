//! What drives the robot: the one trait every rollout, estimator and link controller
//! implements. Its own module so that `rollout` (which runs controllers) and `estimator`
//! (which wraps one) both depend on it and not on each other.

use crate::layout::{POLICY_ACTION_LEN, POLICY_INPUT_LEN};

/// Something that drives the robot from observations.
pub trait Controller {
    /// Called at the start of every episode (clears recurrent state).
    fn reset(&mut self) {}
    /// The action for this policy input.
    fn act(&mut self, input: &[f32; POLICY_INPUT_LEN]) -> [f32; POLICY_ACTION_LEN];
    /// The action given what the sensors report and the true state's policy input (see
    /// [`crate::rollout::Agent::act_seeing`]); a deployable controller acts on `input` alone (the default).
    fn act_seeing(
        &mut self,
        input: &[f32; POLICY_INPUT_LEN],
        _truth: &[f32; POLICY_INPUT_LEN],
    ) -> [f32; POLICY_ACTION_LEN] {
        self.act(input)
    }
}

impl<F: FnMut(&[f32; POLICY_INPUT_LEN]) -> [f32; POLICY_ACTION_LEN]> Controller for F {
    fn act(&mut self, input: &[f32; POLICY_INPUT_LEN]) -> [f32; POLICY_ACTION_LEN] {
        self(input)
    }
}
