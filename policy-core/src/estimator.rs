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
//! bytes. Beyond arithmetic it needs only `floor` (its own, by truncation: the bits of
//! libm's) and `abs` (libm's), both exact, so it computes the same bits on every target.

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
    /// Before the first measurement (a constant, so that [`Estimator::new`] is a fill).
    const UNKNOWN: Scalar = Scalar {
        value: 0.0,
        variance: 0.0,
        known: false,
    };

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
        let (value, variance) = if !self.known || outlier || s <= 0.0 || !s.is_finite() {
            (z, r)
        } else {
            let k = self.variance / s;
            (
                fold(self.value + k * innovation, wrap),
                self.variance * (1.0 - k),
            )
        };
        *self = Scalar {
            value,
            variance,
            known: true,
        };
        value
    }
}

/// `x` reduced into (−period/2, period/2] (unchanged for `period` ≤ 0 or non-finite `x`).
pub fn fold(x: f32, period: f32) -> f32 {
    if period <= 0.0 || !x.is_finite() {
        return x;
    }
    let r = x - period * floor(x / period);
    if r > period / 2.0 { r - period } else { r }
}

/// `libm::floorf`, bit for bit, in fewer instructions: ±0, non-finite values and
/// magnitudes from 2^23 up (already integers) are their own floor; below, truncation
/// towards zero (exact) is one too large exactly for the negative non-integers.
fn floor(q: f32) -> f32 {
    if q != 0.0 && libm::fabsf(q) < 8_388_608.0 {
        let t = q as i32 as f32;
        if t > q { t - 1.0 } else { t }
    } else {
        q
    }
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
            grip: [Scalar::UNKNOWN; 3],
            object: [Scalar::UNKNOWN; 3],
            object_yaw: Scalar::UNKNOWN,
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
    #[inline(never)]
    pub fn estimate(&mut self, input: &[f32; POLICY_INPUT_LEN]) -> [f32; POLICY_INPUT_LEN] {
        let mut out = *input;
        self.estimate_into(&mut out);
        out
    }

    /// [`Estimator::estimate`] in place: `out` holds the input, and each entry is read
    /// before it is overwritten. Each coordinate is computed as by the written-out passes it replaced
    /// (the same f32 operations in the same order; `tests/estimator_reference.rs`).
    #[inline(always)]
    fn estimate_into(&mut self, out: &mut [f32; POLICY_INPUT_LEN]) {
        let c = &self.config;
        let (gate, p, gripper_yaw) = (c.gate_sigmas, c.yaw_period, c.gripper_yaw);
        let var = |s: f32| s * s;
        let (r_grip, r_object, r_yaw) = (
            var(c.grip_pos_m),
            var(c.object_pos_m),
            var(c.object_yaw_rad),
        );
        let r_held = r_object + r_grip;
        let (held_width, held_xy, held_z) = (c.held_width, c.held_xy_m, c.held_z_m);
        let age = self.age();
        let held = self.held;
        let (now, then) = (&self.reckoned[0], &self.reckoned[age.min(MAX_DELAY)]);
        let (yaw_now, yaw_then) = (self.reckoned_yaw[0], self.reckoned_yaw[age.min(MAX_DELAY)]);
        // The velocities' previous estimate: the current one on the episode's first step.
        let fresh = self.last.is_none();
        let last = self.last.get_or_insert(Derived {
            rel: [0.0; 3],
            grip: [0.0; 3],
            rel_yaw: 0.0,
            fingers: [0.0; 2],
        });
        for k in 0..3 {
            // Gripper: measured then, plus the dead-reckoned motion since. A held block
            // keeps its place relative to the gripper through the gripper's correction.
            let grip_seen = out[GRIP_POS.start + k];
            let z = grip_seen + (now[k] - then[k]);
            let gs = &mut self.grip[k];
            let before = *gs;
            let g = gs.update(z, r_grip, gate, 0.0);
            let os = &mut self.object[k];
            if held && before.known && os.known {
                os.value += g - before.value;
            }
            // Block: where it was seen (still), or where it was seen relative to the
            // gripper, put at the gripper's estimate (held; that relative position does
            // not age).
            let seen = out[OBJECT_POS.start + k];
            let (z, r) = if held {
                (g + (seen - grip_seen), r_held)
            } else {
                (seen, r_object)
            };
            let o = os.update(z, r, gate, 0.0);
            let rel = o - g;
            out[GRIP_POS.start + k] = g;
            out[OBJECT_POS.start + k] = o;
            out[OBJECT_REL_POS.start + k] = rel;
            let (rel_before, grip_before) = if fresh {
                (rel, g)
            } else {
                (last.rel[k], last.grip[k])
            };
            out[OBJECT_VELP.start + k] = rel - rel_before;
            out[GRIP_VELP.start + k] = g - grip_before;
            last.rel[k] = rel;
            last.grip[k] = g;
        }
        // Block yaw in the model frame: seen relative to the gripper's yaw of then.
        let seen = out[OBJECT_YAW];
        let z = if gripper_yaw {
            fold(
                seen + yaw_then + if held { yaw_now - yaw_then } else { 0.0 },
                p,
            )
        } else {
            seen
        };
        let w = self.object_yaw.update(z, r_yaw, gate, p);
        let rel_yaw = if gripper_yaw { fold(w - yaw_now, p) } else { w };
        out[OBJECT_YAW] = rel_yaw;
        let yaw_before = if fresh { rel_yaw } else { last.rel_yaw };
        out[OBJECT_VELR.start + (OBJECT_YAW - OBJECT_ROT.start)] = fold(rel_yaw - yaw_before, p);
        last.rel_yaw = rel_yaw;
        let fingers = [out[GRIPPER_STATE.start], out[GRIPPER_STATE.start + 1]];
        let before = if fresh { fingers } else { last.fingers };
        out[GRIPPER_VEL.start] = fingers[0] - before[0];
        out[GRIPPER_VEL.start + 1] = fingers[1] - before[1];
        last.fingers = fingers;
        let (rel, fingers) = (last.rel, last.fingers);
        let width = fingers[0] + fingers[1];
        self.held = width < held_width
            && (rel[0] * rel[0] + rel[1] * rel[1]) < held_xy * held_xy
            && libm::fabsf(rel[2]) < held_z;
    }

    /// Records the action sent this step: the dead reckoning and the filters' prediction
    /// advance one control step.
    #[inline(never)]
    pub fn commanded(&mut self, action: &[f32; POLICY_ACTION_LEN]) {
        let c = &self.config;
        let gain = c.pos_gain * c.pos_step;
        let var = |s: f32| s * s;
        let q_reckon = var(c.reckon_pos_m);
        let held = self.held;
        let (q_pos, q_yaw) = if held {
            (var(c.held_pos_m), var(c.held_yaw_rad))
        } else {
            (var(c.still_pos_m), var(c.still_yaw_rad))
        };
        let (gripper_yaw, period) = (c.gripper_yaw, c.yaw_period);
        let yaw_then = self.reckoned_yaw[0];
        let mut yaw_now = yaw_then;
        if gripper_yaw {
            // max / min rather than clamp: no panic on a misconfigured limit.
            let limit = libm::fabsf(c.yaw_limit);
            self.yaw_command = (self.yaw_command + c.yaw_step * unit(action[ACTION_YAW]))
                .max(-limit)
                .min(limit);
            yaw_now += c.yaw_lag * (self.yaw_command - yaw_now);
        }
        let turned = yaw_now - yaw_then;
        // The delay line moves one step back (element by element: `copy_within` links a
        // general `memmove`, 0.8 KiB on Cortex-M).
        for i in (0..MAX_DELAY).rev() {
            self.reckoned[i + 1] = self.reckoned[i];
            self.reckoned_yaw[i + 1] = self.reckoned_yaw[i];
        }
        self.reckoned_yaw[0] = yaw_now;
        // min(steps + 1, MAX_DELAY), without an overflow path.
        self.steps = self.steps.min(MAX_DELAY as u8 - 1) + 1;
        for k in 0..3 {
            let d = gain * unit(action[ACTION_POS.start + k]);
            self.reckoned[0][k] += d;
            self.grip[k].predict(d, q_reckon);
            self.object[k].predict(if held { d } else { 0.0 }, q_pos);
        }
        let carried = if held && gripper_yaw { turned } else { 0.0 };
        self.object_yaw.predict(carried, q_yaw);
        self.object_yaw.value = fold(self.object_yaw.value, period);
    }
}

/// An action entry clamped to [−1, 1]; non-finite entries count as 0.
#[inline(never)]
fn unit(v: f32) -> f32 {
    if v.is_finite() {
        v.clamp(-1.0, 1.0)
    } else {
        0.0
    }
}
