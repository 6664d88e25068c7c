//! A small state estimator between the sensor and a controller: it turns the noisy, late
//! policy input a sensor reports (in the simulator, a condition profile's sensor) into a better one, using
//! only what a controller has — the inputs it received and the actions it commanded.
//!
//! What it does, per quantity (the block's position and yaw are the ones that matter: the
//! expert's grasp trigger and yaw alignment read them):
//!
//! - **Delay compensation.** The observation is `delay_steps` control steps old. The
//!   estimator dead-reckons the gripper from its own commands — each step the grip site
//!   moves [`EstimatorConfig::pos_gain`] × the commanded displacement (the environment resets
//!   the mocap target to the gripper and displaces it by `action × MAX_POS_STEP`; the weld
//!   closes about 63 % of that in one control step), and the gripper's yaw follows the
//!   integrated yaw command with a first-order lag of [`EstimatorConfig::yaw_lag`] per step
//!   (the quaternion sum of `apply_action`) — and adds what the model says happened since
//!   the observation was taken. The block moves with the gripper only while held.
//! - **Filtering.** A scalar Kalman filter per coordinate of the gripper position, of the
//!   block's world position and of the block's world yaw (folded by its symmetry), with the
//!   sensor's per-step σ as measurement noise. A block at rest is still (small process
//!   noise); a held block (closed fingers, block between them, by the expert's `holding`
//!   test on the estimate) moves with the gripper and is measured by its observed position
//!   relative to the gripper, which does not age while it is held. An innovation beyond
//!   [`EstimatorConfig::gate_sigmas`] standard deviations (a knock, a push) restarts that
//!   coordinate from the measurement. The per-episode calibration bias is, by construction,
//!   invisible to it.
//! - **Derived entries.** Relative position and relative yaw from the estimates; velocities
//!   as finite differences of consecutive estimates (what the sensor's noisy finite
//!   differences become). Finger widths, roll, pitch and the goal pass through.
//!
//! Its output has the same form whatever the sensor: under an exact, immediate one
//! (`ideal`) the positions and yaw come out as they went in (to f32 rounding) and the
//! velocities are still finite differences of consecutive estimates. A policy trained
//! behind the estimator thus never sees the simulator's own velocities, which differ from
//! finite differences (passing them through under `ideal` had cost a trained policy 8.5 pp).
//!
//! Part of the runtime: `f32`, fixed-size arrays, no allocation, no panics (non-finite
//! inputs are not folded into the state), and [`Estimator`]'s state is [`STATE_BYTES`]
//! bytes. Beyond arithmetic it needs only `floor` and `abs`, both exact (libm's), so it
//! computes the same bits on every target.

use crate::layout::{
    ACTION_POS, ACTION_YAW, GRIP_POS, GRIP_VELP, GRIPPER_STATE, GRIPPER_VEL, OBJECT_POS,
    OBJECT_REL_POS, OBJECT_ROT, OBJECT_VELP, OBJECT_VELR, OBJECT_YAW, POLICY_ACTION_LEN,
    POLICY_INPUT_LEN,
};

/// The longest delay the estimator compensates (longer delays are treated as this long).
pub const MAX_DELAY: usize = 4;

/// What the estimator knows of the sensor and the arm. Every field is a property a
/// controller would be configured with (its sensor's datasheet, its loop's latency).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EstimatorConfig {
    /// Age of the observation in control steps.
    pub delay_steps: usize,
    /// Per-step σ of the block position, metres (0: exact).
    pub object_pos_m: f32,
    /// Per-step σ of the block yaw, radians.
    pub object_yaw_rad: f32,
    /// Per-step σ of the gripper position, metres.
    pub grip_pos_m: f32,
    /// The block's rotational symmetry (the relative yaw is folded by it).
    pub yaw_period: f32,
    /// Whether the task turns the gripper (`rotated`: the yaw entry is relative to it).
    pub gripper_yaw: bool,
    /// Fraction of a commanded displacement the grip site covers in one control step.
    pub pos_gain: f32,
    /// Metres per unit of a position action (`MAX_POS_STEP`).
    pub pos_step: f32,
    /// Radians per unit of the yaw action (`MAX_YAW_STEP`).
    pub yaw_step: f32,
    /// The commanded yaw's clamp (`YAW_LIMIT`).
    pub yaw_limit: f32,
    /// Fraction of the gap to the commanded yaw the gripper closes per control step.
    pub yaw_lag: f32,
    /// Process noise (σ per step) of a block at rest, metres.
    pub still_pos_m: f32,
    /// Process noise of a block at rest, radians.
    pub still_yaw_rad: f32,
    /// Process noise of a held block relative to the gripper, metres.
    pub held_pos_m: f32,
    /// Process noise of a held block relative to the gripper, radians.
    pub held_yaw_rad: f32,
    /// Process noise of the gripper's dead reckoning per step, metres.
    pub reckon_pos_m: f32,
    /// Innovations beyond this many standard deviations restart a coordinate.
    pub gate_sigmas: f32,
    /// The block counts as held when the finger opening (sum of both joints) is below
    /// this and the block is within `held_xy_m` horizontally and `held_z_m` vertically of
    /// the grip site (the expert's `holding` test).
    pub held_width: f32,
    /// See `held_width`: the horizontal reach of "held", metres.
    pub held_xy_m: f32,
    /// See `held_width`: the vertical reach of "held", metres.
    pub held_z_m: f32,
}

/// The configuration `sim_harness::estimator::for_profile` gives a controller behind the
/// `realistic` profile's sensor on the rotated-cube task (per-step σ 5 mm, 3°, 1 mm; one
/// step late), to f32 rounding (tested there): what the no-panic check and the footprint
/// bench run, so that they measure the estimator as it is used.
pub const REALISTIC_CUBE: EstimatorConfig = EstimatorConfig {
    delay_steps: 1,
    object_pos_m: 0.005,
    object_yaw_rad: 0.052_359_88,
    grip_pos_m: 0.001,
    yaw_period: core::f32::consts::FRAC_PI_2,
    gripper_yaw: true,
    pos_gain: 0.63,
    pos_step: 0.05,
    yaw_step: 0.25,
    yaw_limit: 0.75 * core::f32::consts::PI,
    yaw_lag: 0.5,
    still_pos_m: 0.0005,
    still_yaw_rad: 0.005_235_988,
    held_pos_m: 0.001,
    held_yaw_rad: 0.026_179_94,
    reckon_pos_m: 0.003,
    gate_sigmas: 5.0,
    held_width: 0.058,
    held_xy_m: 0.02,
    held_z_m: 0.03,
};

/// One coordinate's estimate and variance; `None` until the first measurement.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
struct Scalar {
    value: f32,
    variance: f32,
    known: bool,
}

impl Scalar {
    /// Adds `shift` (the model's motion) and `q` (its variance).
    fn predict(&mut self, shift: f32, q: f32) {
        self.value += shift;
        self.variance += q;
    }

    /// Folds in measurement `z` of variance `r`; `wrap` reduces an innovation by the
    /// quantity's period (angles) or leaves it (0). Returns the estimate.
    fn update(&mut self, z: f32, r: f32, gate_sigmas: f32, wrap: f32) -> f32 {
        if !z.is_finite() {
            return self.value;
        }
        let innovation = fold(z - self.value, wrap);
        let s = self.variance + r;
        let outlier = innovation * innovation > gate_sigmas * gate_sigmas * s;
        if !self.known || outlier || s <= 0.0 || !s.is_finite() {
            *self = Scalar {
                value: z,
                variance: r,
                known: true,
            };
        } else {
            let k = self.variance / s;
            self.value = fold(self.value + k * innovation, wrap);
            self.variance *= 1.0 - k;
        }
        self.value
    }
}

/// `x` reduced into (−period/2, period/2] (unchanged for `period` ≤ 0 or non-finite `x`).
pub fn fold(x: f32, period: f32) -> f32 {
    if period <= 0.0 || !x.is_finite() {
        return x;
    }
    let r = x - period * libm::floorf(x / period);
    if r > period / 2.0 { r - period } else { r }
}

/// The estimator's state for one episode. [`Estimator::reset`] at every episode start;
/// each step [`Estimator::estimate`] the received input, act on the result, and tell it
/// the action with [`Estimator::commanded`].
#[derive(Clone, Debug, PartialEq)]
pub struct Estimator {
    config: EstimatorConfig,
    /// Steps seen this episode (saturating at `MAX_DELAY`): the observation's age is
    /// `min(steps, delay)`, as the sensor delivers the reset's observation until then.
    steps: u8,
    /// The dead-reckoned grip site (model frame: starts at 0) and gripper yaw, now and the
    /// `MAX_DELAY` steps before (index 0 = now).
    reckoned: [[f32; 3]; MAX_DELAY + 1],
    reckoned_yaw: [f32; MAX_DELAY + 1],
    /// The integrated (clamped) yaw command.
    yaw_command: f32,
    /// Whether the block counted as held at the last estimate.
    held: bool,
    grip: [Scalar; 3],
    object: [Scalar; 3],
    /// The block's yaw in the frame where the gripper's model yaw is 0 at reset.
    object_yaw: Scalar,
    /// The last estimate's relative position, grip position, relative yaw and fingers
    /// (for finite-difference velocities).
    last: Option<Derived>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Derived {
    rel: [f32; 3],
    grip: [f32; 3],
    rel_yaw: f32,
    fingers: [f32; 2],
}

/// Bytes of [`Estimator`]'s state, its configuration included (296 on x86-64, where
/// `usize` is 8 bytes): a small part of policy-core's 2 KiB state + scratch budget.
pub const STATE_BYTES: usize = core::mem::size_of::<Estimator>();
const _: () = assert!(STATE_BYTES <= 320);

impl Estimator {
    /// A fresh estimator (as after [`Estimator::reset`]).
    pub fn new(config: EstimatorConfig) -> Estimator {
        Estimator {
            config,
            steps: 0,
            reckoned: [[0.0; 3]; MAX_DELAY + 1],
            reckoned_yaw: [0.0; MAX_DELAY + 1],
            yaw_command: 0.0,
            held: false,
            grip: [Scalar::default(); 3],
            object: [Scalar::default(); 3],
            object_yaw: Scalar::default(),
            last: None,
        }
    }

    /// What it was configured with.
    pub fn config(&self) -> &EstimatorConfig {
        &self.config
    }

    /// Forgets the episode (the environment's reset zeroes the yaw command too).
    pub fn reset(&mut self) {
        *self = Estimator::new(self.config);
    }

    /// The observation's age in steps now.
    fn age(&self) -> usize {
        self.config
            .delay_steps
            .min(MAX_DELAY)
            .min(self.steps as usize)
    }

    /// The improved policy input for the input received this step.
    pub fn estimate(&mut self, input: &[f32; POLICY_INPUT_LEN]) -> [f32; POLICY_INPUT_LEN] {
        let c = self.config;
        let age = self.age();
        let moved: [f32; 3] = core::array::from_fn(|k| self.reckoned[0][k] - self.reckoned[age][k]);
        let turned = self.reckoned_yaw[0] - self.reckoned_yaw[age];
        let held = self.held;
        let var = |s: f32| s * s;

        // Gripper: measured then, plus the dead-reckoned motion since. A held block keeps
        // its place relative to the gripper through the gripper's correction.
        let mut grip = [0.0f32; 3];
        for (k, g) in grip.iter_mut().enumerate() {
            let z = input[GRIP_POS.start + k] + moved[k];
            let before = self.grip[k];
            *g = self.grip[k].update(z, var(c.grip_pos_m), c.gate_sigmas, 0.0);
            if held && before.known && self.object[k].known {
                self.object[k].value += *g - before.value;
            }
        }
        // Block: where it was seen (still), or where it was seen relative to the gripper,
        // put at the gripper's estimate (held; that relative position does not age).
        let mut object = [0.0f32; 3];
        for (k, o) in object.iter_mut().enumerate() {
            let seen = input[OBJECT_POS.start + k];
            let (z, r) = if held {
                let rel = seen - input[GRIP_POS.start + k];
                (grip[k] + rel, var(c.object_pos_m) + var(c.grip_pos_m))
            } else {
                (seen, var(c.object_pos_m))
            };
            *o = self.object[k].update(z, r, c.gate_sigmas, 0.0);
        }
        // Block yaw in the model frame: seen relative to the gripper's yaw of then.
        let p = c.yaw_period;
        let rel_yaw = if c.gripper_yaw {
            let then = self.reckoned_yaw[age];
            let z = fold(
                input[OBJECT_YAW] + then + if held { turned } else { 0.0 },
                p,
            );
            let w = self
                .object_yaw
                .update(z, var(c.object_yaw_rad), c.gate_sigmas, p);
            fold(w - self.reckoned_yaw[0], p)
        } else {
            self.object_yaw
                .update(input[OBJECT_YAW], var(c.object_yaw_rad), c.gate_sigmas, p)
        };

        let mut out = *input;
        out[GRIP_POS].copy_from_slice(&grip);
        out[OBJECT_POS].copy_from_slice(&object);
        let rel: [f32; 3] = core::array::from_fn(|k| object[k] - grip[k]);
        out[OBJECT_REL_POS].copy_from_slice(&rel);
        out[OBJECT_YAW] = rel_yaw;
        let fingers = [input[GRIPPER_STATE.start], input[GRIPPER_STATE.start + 1]];
        let now = Derived {
            rel,
            grip,
            rel_yaw,
            fingers,
        };
        let before = self.last.unwrap_or(now);
        for k in 0..3 {
            out[OBJECT_VELP.start + k] = now.rel[k] - before.rel[k];
            out[GRIP_VELP.start + k] = now.grip[k] - before.grip[k];
        }
        out[OBJECT_VELR.start + (OBJECT_YAW - OBJECT_ROT.start)] =
            fold(now.rel_yaw - before.rel_yaw, p);
        for k in 0..2 {
            out[GRIPPER_VEL.start + k] = now.fingers[k] - before.fingers[k];
        }
        self.last = Some(now);
        let width = fingers[0] + fingers[1];
        self.held = width < c.held_width
            && (rel[0] * rel[0] + rel[1] * rel[1]) < c.held_xy_m * c.held_xy_m
            && libm::fabsf(rel[2]) < c.held_z_m;
        out
    }

    /// Records the action sent this step: the dead reckoning and the filters' prediction
    /// advance one control step.
    pub fn commanded(&mut self, action: &[f32; POLICY_ACTION_LEN]) {
        let c = self.config;
        let unit = |v: f32| {
            if v.is_finite() {
                v.clamp(-1.0, 1.0)
            } else {
                0.0
            }
        };
        let shift: [f32; 3] =
            core::array::from_fn(|k| c.pos_gain * c.pos_step * unit(action[ACTION_POS.start + k]));
        let mut yaw_now = self.reckoned_yaw[0];
        if c.gripper_yaw {
            // max / min rather than clamp: no panic on a misconfigured limit.
            let limit = libm::fabsf(c.yaw_limit);
            self.yaw_command = (self.yaw_command + c.yaw_step * unit(action[ACTION_YAW]))
                .max(-limit)
                .min(limit);
            yaw_now += c.yaw_lag * (self.yaw_command - yaw_now);
        }
        let turned = yaw_now - self.reckoned_yaw[0];
        // From copies rather than by `copy_within`, which links a general `memmove` (0.8 KiB
        // on Cortex-M) for 64 bytes; the same values either way.
        let (old, old_yaw) = (self.reckoned, self.reckoned_yaw);
        for (new, old) in self.reckoned[1..].iter_mut().zip(&old) {
            *new = *old;
        }
        for (new, old) in self.reckoned_yaw[1..].iter_mut().zip(&old_yaw) {
            *new = *old;
        }
        for (r, d) in self.reckoned[0].iter_mut().zip(shift) {
            *r += d;
        }
        self.reckoned_yaw[0] = yaw_now;
        self.steps = self.steps.saturating_add(1).min(MAX_DELAY as u8);
        let var = |s: f32| s * s;
        let (q_pos, q_yaw) = if self.held {
            (var(c.held_pos_m), var(c.held_yaw_rad))
        } else {
            (var(c.still_pos_m), var(c.still_yaw_rad))
        };
        for ((g, o), d) in self.grip.iter_mut().zip(&mut self.object).zip(shift) {
            g.predict(d, var(c.reckon_pos_m));
            o.predict(if self.held { d } else { 0.0 }, q_pos);
        }
        let carried = if self.held && c.gripper_yaw {
            turned
        } else {
            0.0
        };
        self.object_yaw.predict(carried, q_yaw);
        self.object_yaw.value = fold(self.object_yaw.value, c.yaw_period);
    }
}
