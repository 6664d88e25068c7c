//! The conditions of a control loop, as named profiles: what the policy sees (sensor noise,
//! calibration bias, latency) and what the world does (object mass and table friction drawn
//! per episode). One home for training, evaluation, parity and fault sweeps, so "realistic"
//! means the same thing everywhere.
//!
//! The simulator's true state stays available to whoever needs it (the expert labels from
//! it); [`Sensor`] turns it into what a camera-and-encoder pipeline would report.
//!
//! Noise sizes are physical, per quantity: positions in metres, angles in radians. The
//! velocity entries of a noisy profile are what a real estimator without a filter reports:
//! finite differences of the measured positions and angles over one control step (the
//! observation's velocities are already "per control step"), so they carry the position
//! noise, not a σ of their own.

use std::collections::VecDeque;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::Serialize;

use crate::geometry::fold_yaw;
use crate::layout::{
    GOAL_LEN, GRIP_POS, GRIP_VELP, GRIPPER_STATE, GRIPPER_VEL, OBJECT_POS, OBJECT_REL_POS,
    OBJECT_ROT, OBJECT_VELP, OBJECT_VELR, OBJECT_YAW, OBS_LEN, POLICY_INPUT_LEN,
};
use crate::seeds::Stream;

/// Sensor noise of a profile (standard deviations; 0 = exact).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SensorNoise {
    /// Object position, drawn every step, metres.
    pub object_pos_m: f64,
    /// Object position bias, drawn once per episode (camera calibration), metres.
    pub object_bias_m: f64,
    /// Object yaw (about the vertical), radians. Roll and pitch of a block on a table or in
    /// a gripper are not estimated by the camera pipeline this models; they stay exact.
    pub object_yaw_rad: f64,
    /// Gripper position (arm kinematics), metres.
    pub grip_pos_m: f64,
    /// Finger joint positions, metres.
    pub finger_m: f64,
}

impl SensorNoise {
    pub const EXACT: SensorNoise = SensorNoise {
        object_pos_m: 0.0,
        object_bias_m: 0.0,
        object_yaw_rad: 0.0,
        grip_pos_m: 0.0,
        finger_m: 0.0,
    };

    /// Every σ multiplied by `k`.
    pub fn scaled(self, k: f64) -> SensorNoise {
        SensorNoise {
            object_pos_m: self.object_pos_m * k,
            object_bias_m: self.object_bias_m * k,
            object_yaw_rad: self.object_yaw_rad * k,
            grip_pos_m: self.grip_pos_m * k,
            finger_m: self.finger_m * k,
        }
    }

    pub fn is_exact(&self) -> bool {
        *self == SensorNoise::EXACT
    }
}

/// Per-episode dynamics randomisation: each factor is drawn uniformly in `[1 − r, 1 + r]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct DynamicsRange {
    /// Object mass (and inertia, as for a change of density).
    pub object_mass: f64,
    /// Sliding friction of the block on the table.
    pub table_friction: f64,
}

impl DynamicsRange {
    pub const NOMINAL: DynamicsRange = DynamicsRange {
        object_mass: 0.0,
        table_friction: 0.0,
    };
}

/// A named set of conditions. `ideal` is the simulator as it is; the others are what a
/// real arm with a camera sees.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Profile {
    pub name: String,
    pub sensor: SensorNoise,
    /// The policy acts on the observation this many control steps old (40 ms each).
    pub delay_steps: usize,
    pub dynamics: DynamicsRange,
}

/// The profile names `--profile` / `--train-profile` accept.
pub const PROFILE_NAMES: [&str; 3] = ["ideal", "realistic", "harsh"];

/// A profile name that is not one of [`PROFILE_NAMES`].
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("unknown profile `{0}` (expected one of: ideal, realistic, harsh)")]
pub struct UnknownProfile(pub String);

impl Profile {
    /// Today's environment: exact state, no delay, nominal dynamics.
    pub fn ideal() -> Profile {
        Profile {
            name: "ideal".into(),
            sensor: SensorNoise::EXACT,
            delay_steps: 0,
            dynamics: DynamicsRange::NOMINAL,
        }
    }

    /// A calibrated camera and a 25 Hz loop: object position σ 5 mm per step plus a 3 mm
    /// per-episode bias, yaw σ 3°, gripper σ 1 mm, fingers σ 0.5 mm, one step (40 ms) of
    /// latency, object mass and table friction within ±30 %.
    pub fn realistic() -> Profile {
        Profile {
            name: "realistic".into(),
            sensor: SensorNoise {
                object_pos_m: 0.005,
                object_bias_m: 0.003,
                object_yaw_rad: 3f64.to_radians(),
                grip_pos_m: 0.001,
                finger_m: 0.0005,
            },
            delay_steps: 1,
            dynamics: DynamicsRange {
                object_mass: 0.3,
                table_friction: 0.3,
            },
        }
    }

    /// Twice `realistic`'s noise, two steps of latency, ±50 % dynamics.
    pub fn harsh() -> Profile {
        Profile {
            name: "harsh".into(),
            sensor: Profile::realistic().sensor.scaled(2.0),
            delay_steps: 2,
            dynamics: DynamicsRange {
                object_mass: 0.5,
                table_friction: 0.5,
            },
        }
    }

    /// The profile called `name`.
    ///
    /// # Errors
    /// [`UnknownProfile`] for any other name.
    pub fn named(name: &str) -> Result<Profile, UnknownProfile> {
        match name {
            "ideal" => Ok(Profile::ideal()),
            "realistic" => Ok(Profile::realistic()),
            "harsh" => Ok(Profile::harsh()),
            other => Err(UnknownProfile(other.to_string())),
        }
    }

    /// True when the policy sees the true state at once and the dynamics are nominal.
    pub fn is_ideal(&self) -> bool {
        self.sensor.is_exact() && self.delay_steps == 0 && self.dynamics == DynamicsRange::NOMINAL
    }

    /// The dynamics of the episode seeded `episode_seed`.
    pub fn draw_dynamics(&self, episode_seed: u64) -> Dynamics {
        let mut rng = ChaCha8Rng::seed_from_u64(Stream::Dynamics.of(episode_seed));
        let mut factor = |r: f64| {
            if r > 0.0 {
                rng.random_range(1.0 - r..=1.0 + r)
            } else {
                1.0
            }
        };
        Dynamics {
            object_mass: factor(self.dynamics.object_mass),
            table_friction: factor(self.dynamics.table_friction),
        }
    }
}

/// The dynamics factors of one episode (1.0 = the model as loaded).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Dynamics {
    pub object_mass: f64,
    pub table_friction: f64,
}

impl Dynamics {
    pub const NOMINAL: Dynamics = Dynamics {
        object_mass: 1.0,
        table_friction: 1.0,
    };
}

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

/// Something done to the world during an episode (`--perturb`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Perturbation {
    None,
    /// After the block is lifted, it is knocked out of the gripper to a random spot on the
    /// table; success means it still ends at the goal.
    Knock,
}

/// A perturbation name that is not `none` or `knock`.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("unknown perturbation `{0}` (expected `none` or `knock`)")]
pub struct UnknownPerturbation(pub String);

impl std::str::FromStr for Perturbation {
    type Err = UnknownPerturbation;
    fn from_str(s: &str) -> Result<Self, UnknownPerturbation> {
        match s {
            "none" => Ok(Perturbation::None),
            "knock" => Ok(Perturbation::Knock),
            other => Err(UnknownPerturbation(other.to_string())),
        }
    }
}

/// Episode length when knocks happen: a knock comes at most [`KNOCK_LATEST_AFTER_LIFT`]
/// steps after the lift, and a trained policy reaches the goal by step 20 (median) and 32
/// (99th percentile) without knocks (`sim-harness conditions`), so 100 steps leave room for
/// the whole task again after the latest knock.
pub const KNOCK_EPISODE_STEPS: usize = 100;
/// The block counts as lifted when its centre is this far above its resting height.
pub const LIFT_HEIGHT_M: f64 = 0.03;
/// A knock comes 1 to this many control steps after the lift.
pub const KNOCK_LATEST_AFTER_LIFT: usize = 10;
/// The block lands at least this far (horizontally) from the gripper.
const KNOCK_MIN_DISTANCE_M: f64 = 0.1;

/// When and where this episode's knock moves the block.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KnockPlan {
    pub steps_after_lift: usize,
    /// Landing spot: offset from the gripper's home position (within the range where
    /// blocks start, so reachable), and yaw.
    pub offset_xy: [f64; 2],
    pub yaw: f64,
}

impl KnockPlan {
    /// The knock of the episode seeded `episode_seed`.
    pub fn draw(episode_seed: u64) -> KnockPlan {
        let mut rng = ChaCha8Rng::seed_from_u64(Stream::Knock.of(episode_seed));
        let range = crate::env::OBJ_RANGE;
        KnockPlan {
            steps_after_lift: rng.random_range(1..=KNOCK_LATEST_AFTER_LIFT),
            offset_xy: [
                rng.random_range(-range..range),
                rng.random_range(-range..range),
            ],
            yaw: rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
        }
    }
}

/// Tracks one episode's knock: waits for the lift, then moves the block once.
#[derive(Clone, Debug)]
pub struct Knocker {
    plan: KnockPlan,
    lifted_for: Option<usize>,
    /// The control step (1-based) at which the knock happened.
    pub knocked_at: Option<usize>,
}

impl Knocker {
    pub fn new(plan: KnockPlan) -> Knocker {
        Knocker {
            plan,
            lifted_for: None,
            knocked_at: None,
        }
    }

    /// Call after every step with the block's true position; knocks when it is time.
    /// Returns true on the step the knock happened.
    pub fn after_step(&mut self, env: &mut crate::FetchEnv, object_pos: &[f64; 3]) -> bool {
        if self.knocked_at.is_some() {
            return false;
        }
        let lifted = object_pos[2] > env.table_height() + LIFT_HEIGHT_M;
        self.lifted_for = match (self.lifted_for, lifted) {
            (Some(n), _) => Some(n + 1),
            (None, true) => Some(0),
            (None, false) => None,
        };
        if self.lifted_for != Some(self.plan.steps_after_lift) {
            return false;
        }
        let home = env.gripper_home();
        let grip = [object_pos[0], object_pos[1]];
        let mut xy = [
            home[0] + self.plan.offset_xy[0],
            home[1] + self.plan.offset_xy[1],
        ];
        // Out of the gripper's reach for this step: push the spot away if it is too close.
        let (dx, dy) = (xy[0] - grip[0], xy[1] - grip[1]);
        let d = dx.hypot(dy);
        if d < KNOCK_MIN_DISTANCE_M {
            let (ux, uy) = if d > 1e-9 {
                (dx / d, dy / d)
            } else {
                (1.0, 0.0)
            };
            xy = [
                grip[0] + ux * KNOCK_MIN_DISTANCE_M,
                grip[1] + uy * KNOCK_MIN_DISTANCE_M,
            ];
        }
        env.knock_object(xy, self.plan.yaw);
        self.knocked_at = Some(env.steps());
        true
    }
}

/// One draw of N(0, σ²); exactly 0 (and no draw) when σ is 0.
fn gaussian(rng: &mut ChaCha8Rng, sigma: f64) -> f64 {
    match Normal::new(0.0, sigma) {
        Ok(normal) if sigma > 0.0 => normal.sample(rng),
        _ => 0.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::DESIRED_GOAL;

    fn truth(t: usize) -> [f64; OBS_LEN] {
        std::array::from_fn(|i| 0.01 * i as f64 + 0.001 * t as f64)
    }

    const GOAL: [f64; 3] = [1.3, 0.7, 0.45];

    fn run(profile: &Profile, seed: u64, steps: usize) -> Vec<[f32; 28]> {
        let mut sensor = Sensor::new(profile, std::f64::consts::FRAC_PI_2);
        sensor.begin_episode(seed);
        (0..steps)
            .map(|t| sensor.observe(&truth(t), &GOAL))
            .collect()
    }

    #[test]
    fn ideal_is_the_true_policy_input_bit_for_bit() {
        for (t, seen) in run(&Profile::ideal(), 3, 5).iter().enumerate() {
            assert_eq!(*seen, crate::layout::policy_input(&truth(t), &GOAL));
        }
    }

    #[test]
    fn the_same_seed_gives_the_same_observations_and_another_seed_does_not() {
        let p = Profile::realistic();
        assert_eq!(run(&p, 11, 20), run(&p, 11, 20));
        assert_ne!(run(&p, 11, 20), run(&p, 12, 20));
    }

    #[test]
    fn delay_delivers_the_observation_of_k_steps_before() {
        let mut p = Profile::ideal();
        p.delay_steps = 2;
        let seen = run(&p, 1, 6);
        let exact = |t| crate::layout::policy_input(&truth(t), &GOAL);
        assert_eq!(seen[0], exact(0));
        assert_eq!(seen[1], exact(0), "nothing newer has arrived yet");
        for (t, input) in seen.iter().enumerate().skip(2) {
            assert_eq!(*input, exact(t - 2), "step {t}");
        }
    }

    /// Sample standard deviation of `f(input)` over many episodes of one step each.
    fn spread(profile: &Profile, f: impl Fn(&[f32; 28]) -> f64) -> (f64, f64) {
        let xs: Vec<f64> = (0..4000).map(|s| f(&run(profile, s, 1)[0])).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (xs.len() - 1) as f64;
        (mean, var.sqrt())
    }

    #[test]
    fn noise_has_the_physical_size_of_each_quantity() {
        let p = Profile::realistic();
        let t0 = truth(0);
        // Object position: per-step σ 5 mm and per-episode bias σ 3 mm add up to √34 mm.
        let (mean, sd) = spread(&p, |x| {
            f64::from(x[OBJECT_POS.start]) - t0[OBJECT_POS.start]
        });
        assert!(mean.abs() < 0.0005, "{mean}");
        let expected = (0.005f64.powi(2) + 0.003f64.powi(2)).sqrt();
        assert!((sd - expected).abs() < 0.0003, "object {sd} vs {expected}");
        let (_, sd) = spread(&p, |x| f64::from(x[GRIP_POS.start]) - t0[GRIP_POS.start]);
        assert!((sd - 0.001).abs() < 0.0001, "gripper {sd}");
        let (_, sd) = spread(&p, |x| {
            f64::from(x[GRIPPER_STATE.start]) - t0[GRIPPER_STATE.start]
        });
        assert!((sd - 0.0005).abs() < 0.00005, "fingers {sd}");
        let harsh = Profile::harsh();
        let (_, sd) = spread(&harsh, |x| {
            f64::from(x[GRIP_POS.start]) - t0[GRIP_POS.start]
        });
        assert!((sd - 0.002).abs() < 0.0002, "harsh gripper {sd}");
    }

    #[test]
    fn the_bias_stays_for_the_episode_and_changes_between_episodes() {
        let mut p = Profile::realistic();
        p.sensor = SensorNoise {
            object_bias_m: 0.003,
            ..SensorNoise::EXACT
        };
        p.sensor.grip_pos_m = 1e-12; // noisy path, negligible noise
        p.delay_steps = 0;
        let a = run(&p, 5, 10);
        let offset = |x: &[f32; 28], t: usize| f64::from(x[OBJECT_POS.start]) - truth(t)[3];
        let first = offset(&a[0], 0);
        assert!(first.abs() > 1e-6, "a bias was drawn");
        for (t, x) in a.iter().enumerate() {
            assert!((offset(x, t) - first).abs() < 1e-6, "step {t}");
        }
        assert!((offset(&run(&p, 6, 1)[0], 0) - first).abs() > 1e-6);
    }

    #[test]
    fn velocities_are_finite_differences_of_what_was_measured() {
        let mut p = Profile::realistic();
        p.delay_steps = 0;
        let seen = run(&p, 9, 3);
        for k in 0..3 {
            let d = f64::from(seen[2][GRIP_POS.start + k]) - f64::from(seen[1][GRIP_POS.start + k]);
            let v = f64::from(seen[2][GRIP_VELP.start + k]);
            assert!((d - v).abs() < 1e-6, "axis {k}: {d} vs {v}");
        }
        assert_eq!(seen[0][GRIP_VELP.start], 0.0, "no motion seen at the reset");
    }

    #[test]
    fn the_goal_is_never_corrupted() {
        for x in run(&Profile::harsh(), 2, 5) {
            assert_eq!(x[DESIRED_GOAL], GOAL.map(|g| g as f32));
        }
    }

    #[test]
    fn dynamics_stay_in_their_range_and_are_seeded() {
        let p = Profile::realistic();
        let draws: Vec<Dynamics> = (0..2000).map(|s| p.draw_dynamics(s)).collect();
        for d in &draws {
            assert!((0.7..=1.3).contains(&d.object_mass), "{d:?}");
            assert!((0.7..=1.3).contains(&d.table_friction), "{d:?}");
        }
        let lo = draws.iter().map(|d| d.object_mass).fold(f64::MAX, f64::min);
        let hi = draws.iter().map(|d| d.object_mass).fold(f64::MIN, f64::max);
        assert!(lo < 0.72 && hi > 1.28, "the range is used: {lo}..{hi}");
        assert_eq!(p.draw_dynamics(4), p.draw_dynamics(4));
        assert_eq!(Profile::ideal().draw_dynamics(4), Dynamics::NOMINAL);
    }

    #[test]
    fn names_round_trip_and_unknown_names_are_refused() {
        for name in PROFILE_NAMES {
            assert_eq!(Profile::named(name).map(|p| p.name), Ok(name.to_string()));
        }
        assert_eq!(Profile::named("noisy"), Err(UnknownProfile("noisy".into())));
        assert!(Profile::ideal().is_ideal());
        assert!(!Profile::realistic().is_ideal());
    }
}
