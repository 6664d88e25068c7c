//! The observation and action layouts: the one place that says which float means what.
//!
//! The observation is gymnasium-robotics FetchPickAndPlace's 25 values in its order; the
//! policy input is that observation followed by the desired goal (28 floats, as in the paper).
//! The policy always emits five action components; `gym-v4` takes the four it knows.

pub use policy_core::layout::*;

/// Builds the policy input from an observation and a desired goal, in f32.
pub fn policy_input(observation: &[f64; OBS_LEN], desired_goal: &[f64; GOAL_LEN]) -> [f32; 28] {
    let mut input = [0.0f32; POLICY_INPUT_LEN];
    for (dst, src) in input.iter_mut().zip(observation.iter().chain(desired_goal)) {
        *dst = *src as f32;
    }
    input
}
