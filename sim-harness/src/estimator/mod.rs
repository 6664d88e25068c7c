//! The runtime's state estimator ([`policy_core::estimator`]) as the simulator uses it:
//! configured for a condition profile's sensor and loop ([`for_profile`]), and in front of
//! any [`Controller`] ([`Estimated`]). A profile named `<name>+estimator` puts it between
//! the sensor and the policy in every rollout ([`crate::rollout::Conditions`]).

pub use policy_core::estimator::{Estimator, EstimatorConfig, MAX_DELAY, STATE_BYTES, fold};

use crate::conditions::Profile;
use crate::controller::Controller;
use crate::layout::{POLICY_ACTION_LEN, POLICY_INPUT_LEN};

/// The estimator for a controller behind `profile`'s sensor, on a task that turns the
/// gripper (`gripper_yaw`) or not, for a block of symmetry `yaw_period`.
pub fn for_profile(profile: &Profile, yaw_period: f64, gripper_yaw: bool) -> EstimatorConfig {
    let s = profile.sensor;
    EstimatorConfig {
        delay_steps: profile.delay_steps,
        object_pos_m: s.object_pos_m as f32,
        object_yaw_rad: s.object_yaw_rad as f32,
        grip_pos_m: s.grip_pos_m as f32,
        yaw_period: yaw_period as f32,
        gripper_yaw,
        pos_gain: 0.63,
        pos_step: crate::env::MAX_POS_STEP as f32,
        yaw_step: crate::env::MAX_YAW_STEP as f32,
        yaw_limit: crate::env::YAW_LIMIT as f32,
        yaw_lag: 0.5,
        still_pos_m: 0.0005,
        still_yaw_rad: 0.3f32.to_radians(),
        held_pos_m: 0.001,
        held_yaw_rad: 1.5f32.to_radians(),
        reckon_pos_m: 0.003,
        gate_sigmas: 5.0,
        held_width: 0.058,
        held_xy_m: 0.02,
        held_z_m: 0.03,
    }
}

/// A [`Controller`] acting on the [`Estimator`]'s output instead of the raw input: what a
/// controller with the estimator in front of it does. The inner controller sees only
/// estimates (and, through [`Controller::act_seeing`], the truth it is entitled to).
pub struct Estimated<C> {
    pub estimator: Estimator,
    pub inner: C,
}

impl<C> Estimated<C> {
    pub fn new(config: EstimatorConfig, inner: C) -> Estimated<C> {
        Estimated {
            estimator: Estimator::new(config),
            inner,
        }
    }
}

impl<C: Controller> Controller for Estimated<C> {
    fn reset(&mut self) {
        self.estimator.reset();
        self.inner.reset();
    }

    fn act(&mut self, input: &[f32; POLICY_INPUT_LEN]) -> [f32; POLICY_ACTION_LEN] {
        let estimate = self.estimator.estimate(input);
        let action = self.inner.act(&estimate);
        self.estimator.commanded(&action);
        action
    }

    fn act_seeing(
        &mut self,
        input: &[f32; POLICY_INPUT_LEN],
        truth: &[f32; POLICY_INPUT_LEN],
    ) -> [f32; POLICY_ACTION_LEN] {
        let estimate = self.estimator.estimate(input);
        let action = self.inner.act_seeing(&estimate, truth);
        self.estimator.commanded(&action);
        action
    }
}

#[cfg(test)]
mod tests;
