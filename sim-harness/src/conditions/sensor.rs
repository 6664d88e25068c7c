//! The sensor model of a profile: noise, calibration bias, finite-difference velocities
//! and latency between the true state and what the policy sees.

use std::collections::VecDeque;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::{Profile, SensorNoise};
use crate::geometry::fold_yaw;
use crate::layout::{
    GOAL_LEN, GRIP_POS, GRIP_VELP, GRIPPER_STATE, GRIPPER_VEL, OBJECT_POS, OBJECT_REL_POS,
    OBJECT_ROT, OBJECT_VELP, OBJECT_VELR, OBJECT_YAW, OBS_LEN, POLICY_INPUT_LEN,
};
use crate::seeds::Stream;

/// What the sensors measured at one step, before velocities are derived.
#[derive(Clone, Copy, Debug)]
struct Measured {
    grip: [f64; 3],
    object: [f64; 3],
    fingers: [f64; 2],
    rot: [f64; 3],
}

/// Turns the true observation into what the policy sees under a profile: noisy, biased and
/// late. One per controller; [`Sensor::begin_episode`] before every episode.
#[derive(Clone, Debug)]
pub struct Sensor {
    noise: SensorNoise,
    delay_steps: usize,
    yaw_period: f64,
    rng: ChaCha8Rng,
    bias: [f64; 3],
    previous: Option<Measured>,
    /// Inputs not yet delivered, oldest first (at most `delay_steps + 1`).
    pending: VecDeque<[f32; POLICY_INPUT_LEN]>,
}

impl Sensor {
    /// A sensor for `profile`; `yaw_period` is the object's rotational symmetry (the
    /// observed relative yaw is folded by it, as the simulator's own observation is).
    pub fn new(profile: &Profile, yaw_period: f64) -> Sensor {
        Sensor {
            noise: profile.sensor,
            delay_steps: profile.delay_steps,
            yaw_period,
            rng: ChaCha8Rng::seed_from_u64(0),
            bias: [0.0; 3],
            previous: None,
            pending: VecDeque::new(),
        }
    }

    /// Starts the episode seeded `episode_seed`: a new calibration bias, no history.
    pub fn begin_episode(&mut self, episode_seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(Stream::Sensor.of(episode_seed));
        let sigma = self.noise.object_bias_m;
        self.bias = std::array::from_fn(|_| gaussian(&mut self.rng, sigma));
        self.previous = None;
        self.pending.clear();
    }

    /// The policy input delivered at this step, given the true observation and goal.
    pub fn observe(
        &mut self,
        truth: &[f64; OBS_LEN],
        goal: &[f64; GOAL_LEN],
    ) -> [f32; POLICY_INPUT_LEN] {
        let measured = if self.noise.is_exact() {
            crate::layout::policy_input(truth, goal)
        } else {
            self.measure(truth, goal)
        };
        self.pending.push_back(measured);
        while self.pending.len() > self.delay_steps + 1 {
            self.pending.pop_front();
        }
        // Until `delay_steps` steps have passed, the oldest measurement (the reset's) is
        // the newest one that has arrived.
        self.pending[0]
    }

    fn measure(&mut self, truth: &[f64; OBS_LEN], goal: &[f64; GOAL_LEN]) -> [f32; 28] {
        let n = self.noise;
        let rng = &mut self.rng;
        let grip: [f64; 3] =
            std::array::from_fn(|k| truth[GRIP_POS.start + k] + gaussian(rng, n.grip_pos_m));
        let object: [f64; 3] = std::array::from_fn(|k| {
            truth[OBJECT_POS.start + k] + self.bias[k] + gaussian(rng, n.object_pos_m)
        });
        let fingers: [f64; 2] =
            std::array::from_fn(|k| truth[GRIPPER_STATE.start + k] + gaussian(rng, n.finger_m));
        let yaw = OBJECT_YAW - OBJECT_ROT.start;
        let mut rot: [f64; 3] = std::array::from_fn(|k| truth[OBJECT_ROT.start + k]);
        rot[yaw] = fold_yaw(rot[yaw] + gaussian(rng, n.object_yaw_rad), self.yaw_period);
        let now = Measured {
            grip,
            object,
            fingers,
            rot,
        };
        let mut o = *truth;
        o[GRIP_POS].copy_from_slice(&grip);
        o[OBJECT_POS].copy_from_slice(&object);
        for k in 0..3 {
            o[OBJECT_REL_POS.start + k] = object[k] - grip[k];
        }
        o[GRIPPER_STATE].copy_from_slice(&fingers);
        o[OBJECT_ROT].copy_from_slice(&rot);
        // Velocities per control step from the last two measurements; zero at the reset,
        // where the true velocities are zero too.
        let before = self.previous.unwrap_or(now);
        for k in 0..3 {
            let rel_now = now.object[k] - now.grip[k];
            let rel_before = before.object[k] - before.grip[k];
            o[OBJECT_VELP.start + k] = rel_now - rel_before;
            o[GRIP_VELP.start + k] = now.grip[k] - before.grip[k];
            let period = if k == yaw {
                self.yaw_period
            } else {
                std::f64::consts::TAU
            };
            o[OBJECT_VELR.start + k] = fold_yaw(now.rot[k] - before.rot[k], period);
        }
        for k in 0..2 {
            o[GRIPPER_VEL.start + k] = now.fingers[k] - before.fingers[k];
        }
        self.previous = Some(now);
        crate::layout::policy_input(&o, goal)
    }
}

/// One draw of N(0, σ²); exactly 0 (and no draw) when σ is 0.
fn gaussian(rng: &mut ChaCha8Rng, sigma: f64) -> f64 {
    match Normal::new(0.0, sigma) {
        Ok(normal) if sigma > 0.0 => normal.sample(rng),
        _ => 0.0,
    }
}
