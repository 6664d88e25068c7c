//! The estimator computes the same bits as the implementation it replaced: a verbatim copy
//! of `src/estimator.rs` as of commit 3617ab7 (module `reference`: only its module doc
//! dropped, `crate::layout` read as `policy_core::layout`, and the configuration type and
//! `REALISTIC_CUBE` taken from the crate, being data rather than code) runs side by side
//! with `policy_core::estimator` on seeded pseudo-random episodes — plausible trajectories
//! with held and free blocks, knocks beyond the innovation gate, NaN and infinite inputs
//! and actions, every delay up to past `MAX_DELAY`, with and without the gripper's yaw,
//! degenerate configurations — and every output is compared by `f32::to_bits`, the state
//! by its `Debug` form (every field, floats to the shortest round-trip digits).

use policy_core::estimator::{EstimatorConfig, MAX_DELAY, REALISTIC_CUBE};
use policy_core::layout::{
    ACTION_YAW, GRIP_POS, GRIPPER_STATE, OBJECT_POS, OBJECT_REL_POS, OBJECT_YAW, POLICY_ACTION_LEN,
    POLICY_INPUT_LEN,
};
use policy_core::splitmix::SplitMix64;

#[allow(dead_code, clippy::all)]
mod reference {
    use policy_core::layout::{
        ACTION_POS, ACTION_YAW, GRIP_POS, GRIP_VELP, GRIPPER_STATE, GRIPPER_VEL, OBJECT_POS,
        OBJECT_REL_POS, OBJECT_ROT, OBJECT_VELP, OBJECT_VELR, OBJECT_YAW, POLICY_ACTION_LEN,
        POLICY_INPUT_LEN,
    };

    /// The longest delay the estimator compensates (longer delays are treated as this long).
    pub const MAX_DELAY: usize = 4;

    pub use policy_core::estimator::EstimatorConfig;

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
            let moved: [f32; 3] =
                core::array::from_fn(|k| self.reckoned[0][k] - self.reckoned[age][k]);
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
            let shift: [f32; 3] = core::array::from_fn(|k| {
                c.pos_gain * c.pos_step * unit(action[ACTION_POS.start + k])
            });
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
}

/// The episodes' generator: policy-core's SplitMix64 (its f32 draws), and the two draws
/// only this test makes.
struct Rng(SplitMix64);

impl core::ops::Deref for Rng {
    type Target = SplitMix64;
    fn deref(&self) -> &SplitMix64 {
        &self.0
    }
}

impl core::ops::DerefMut for Rng {
    fn deref_mut(&mut self) -> &mut SplitMix64 {
        &mut self.0
    }
}

impl Rng {
    fn new(seed: u64) -> Rng {
        Rng(SplitMix64::new(seed))
    }
    fn chance(&mut self, p: f32) -> bool {
        self.unit() < p
    }
    /// A value no sensor should send.
    fn wild(&mut self) -> f32 {
        match self.below(8) {
            0 => f32::NAN,
            1 => -f32::NAN,
            2 => f32::INFINITY,
            3 => f32::NEG_INFINITY,
            4 => f32::MAX,
            5 => -1e30,
            6 => -0.0,
            _ => f32::from_bits(self.next_u64() as u32),
        }
    }
}

fn config(rng: &mut Rng) -> EstimatorConfig {
    let mut c = REALISTIC_CUBE;
    c.delay_steps = match rng.below(10) {
        d @ 0..=4 => d,
        5 => 5,
        6 => 7,
        7 => usize::MAX,
        _ => rng.below(MAX_DELAY + 1),
    };
    c.gripper_yaw = rng.chance(0.5);
    c.yaw_period = match rng.below(6) {
        0 => 0.0,
        1 => core::f32::consts::PI,
        2 => -1.0,
        _ => core::f32::consts::FRAC_PI_2,
    };
    match rng.below(8) {
        // `ideal`: exact sensor, no process noise.
        0 => {
            c.object_pos_m = 0.0;
            c.object_yaw_rad = 0.0;
            c.grip_pos_m = 0.0;
            c.still_pos_m = 0.0;
            c.still_yaw_rad = 0.0;
            c.held_pos_m = 0.0;
            c.held_yaw_rad = 0.0;
            c.reckon_pos_m = 0.0;
        }
        // Noisier sensor, tighter gate.
        1 => {
            c.object_pos_m = rng.uniform(0.0, 0.02);
            c.object_yaw_rad = rng.uniform(0.0, 0.2);
            c.grip_pos_m = rng.uniform(0.0, 0.005);
            c.gate_sigmas = rng.uniform(0.5, 3.0);
        }
        // Misconfigured: negative limit, wide "held", odd gains.
        2 => {
            c.yaw_limit = -c.yaw_limit;
            c.held_width = 0.2;
            c.held_xy_m = 0.1;
            c.held_z_m = 0.1;
            c.pos_gain = rng.uniform(-1.0, 2.0);
            c.yaw_lag = rng.uniform(0.0, 1.5);
        }
        3 => c.gate_sigmas = 0.0,
        4 => c.gate_sigmas = f32::INFINITY,
        _ => {}
    }
    c
}

/// The world one episode runs in: a gripper, a block, fingers.
struct World {
    grip: [f32; 3],
    block: [f32; 3],
    yaw: f32,
    width: f32,
    held: bool,
    noise: f32,
}

impl World {
    fn new(rng: &mut Rng) -> World {
        let grip = [
            rng.uniform(1.0, 1.5),
            rng.uniform(0.4, 1.1),
            rng.uniform(0.42, 0.6),
        ];
        let held = rng.chance(0.5);
        let block = if held {
            core::array::from_fn(|k| grip[k] + rng.uniform(-0.012, 0.012))
        } else {
            [rng.uniform(1.0, 1.5), rng.uniform(0.4, 1.1), 0.425]
        };
        World {
            grip,
            block,
            yaw: rng.uniform(-3.0, 3.0),
            width: if held {
                rng.uniform(0.0, 0.055)
            } else {
                rng.uniform(0.0, 0.1)
            },
            held,
            noise: [0.0, 0.001, 0.005, 0.02][rng.below(4)],
        }
    }

    fn input(&self, rng: &mut Rng) -> [f32; POLICY_INPUT_LEN] {
        let mut x: [f32; POLICY_INPUT_LEN] = core::array::from_fn(|_| rng.uniform(-1.0, 1.0));
        let n = self.noise;
        for k in 0..3 {
            x[GRIP_POS.start + k] = self.grip[k] + rng.uniform(-n, n);
            x[OBJECT_POS.start + k] = self.block[k] + rng.uniform(-n, n);
            x[OBJECT_REL_POS.start + k] = self.block[k] - self.grip[k];
        }
        let half = self.width / 2.0;
        x[GRIPPER_STATE.start] = half + rng.uniform(-0.001, 0.001);
        x[GRIPPER_STATE.start + 1] = half + rng.uniform(-0.001, 0.001);
        x[OBJECT_YAW] = self.yaw + rng.uniform(-10.0 * n, 10.0 * n);
        // Knocks: a jump far beyond the gate.
        if rng.chance(0.05) {
            let k = rng.below(POLICY_INPUT_LEN);
            x[k] += rng.uniform(-2.0, 2.0);
        }
        // Garbage entries.
        if rng.chance(0.05) {
            for _ in 0..=rng.below(3) {
                let k = match rng.below(3) {
                    0 => rng.below(POLICY_INPUT_LEN),
                    1 => GRIP_POS.start + rng.below(3),
                    _ => OBJECT_POS.start + rng.below(3),
                };
                x[k] = rng.wild();
            }
            if rng.chance(0.3) {
                x[OBJECT_YAW] = rng.wild();
            }
        }
        if rng.chance(0.005) {
            x = core::array::from_fn(|_| rng.wild());
        }
        x
    }

    fn action(&self, rng: &mut Rng) -> [f32; POLICY_ACTION_LEN] {
        let mut a: [f32; POLICY_ACTION_LEN] = core::array::from_fn(|_| rng.uniform(-1.5, 1.5));
        if rng.chance(0.05) {
            let k = rng.below(POLICY_ACTION_LEN);
            a[k] = rng.wild();
        }
        if rng.chance(0.02) {
            a[ACTION_YAW] = rng.uniform(-1e6, 1e6);
        }
        a
    }

    fn step(&mut self, rng: &mut Rng, a: &[f32; POLICY_ACTION_LEN]) {
        for (k, &v) in a[..3].iter().enumerate() {
            let d = 0.63
                * 0.05
                * if v.is_finite() {
                    v.clamp(-1.0, 1.0)
                } else {
                    0.0
                };
            self.grip[k] += d;
            if self.held {
                self.block[k] += d;
            }
        }
        if a[ACTION_YAW].is_finite() {
            self.yaw += 0.1 * a[ACTION_YAW].clamp(-1.0, 1.0);
        }
        if rng.chance(0.03) {
            self.held = !self.held;
            self.width = if self.held { 0.03 } else { 0.08 };
        }
    }
}

fn bits(x: &[f32]) -> Vec<u32> {
    x.iter().map(|v| v.to_bits()).collect()
}

#[test]
fn the_estimator_computes_the_reference_bits() {
    let mut rng = Rng::new(0x5EED_0E57_1A70_0001);
    let (mut steps, mut held, mut gated) = (0usize, 0usize, 0usize);
    let mut delays = [0usize; MAX_DELAY + 2];
    let mut yaw_modes = [0usize; 2];
    for episode in 0..3000 {
        let c = config(&mut rng);
        delays[c.delay_steps.min(MAX_DELAY + 1)] += 1;
        yaw_modes[c.gripper_yaw as usize] += 1;
        let mut new = policy_core::estimator::Estimator::new(c);
        let mut old = reference::Estimator::new(c);
        assert_eq!(new.config(), old.config());
        assert_eq!(format!("{new:?}"), format!("{old:?}"));
        let mut world = World::new(&mut rng);
        for step in 0..rng.below(80) {
            if rng.chance(0.01) {
                new.reset();
                old.reset();
                world = World::new(&mut rng);
            }
            let x = world.input(&mut rng);
            let (a, b) = (new.estimate(&x), old.estimate(&x));
            assert_eq!(
                bits(&a),
                bits(&b),
                "episode {episode} step {step} config {c:?} input {x:?}"
            );
            assert_eq!(
                format!("{new:?}"),
                format!("{old:?}"),
                "episode {episode} step {step} after estimate"
            );
            steps += 1;
            held += format!("{old:?}").contains("held: true") as usize;
            // A restarted coordinate (gate, first measurement): its output is the input.
            gated += (step > 3 && a[OBJECT_POS.start] == x[OBJECT_POS.start]) as usize;
            let action = world.action(&mut rng);
            new.commanded(&action);
            old.commanded(&action);
            assert_eq!(
                format!("{new:?}"),
                format!("{old:?}"),
                "episode {episode} step {step} after commanded {action:?}"
            );
            world.step(&mut rng, &action);
        }
    }
    // The sequences reach what they are meant to.
    assert!(steps > 100_000, "{steps}");
    assert!(held > steps / 10, "held {held} of {steps}");
    assert!(gated > steps / 100, "gated {gated} of {steps}");
    assert!(delays.iter().all(|&n| n > 100), "{delays:?}");
    assert!(yaw_modes.iter().all(|&n| n > 1000), "{yaw_modes:?}");
}

#[test]
fn fold_computes_the_reference_bits() {
    let mut rng = Rng::new(0x5EED_0F01_D000_0002);
    let periods = [
        core::f32::consts::FRAC_PI_2,
        core::f32::consts::PI,
        core::f32::consts::TAU,
        1.0,
        0.0,
        -1.0,
        1e-30,
        1e30,
        f32::MIN_POSITIVE,
        f32::from_bits(1),
        f32::MAX,
        f32::INFINITY,
        f32::NAN,
    ];
    let specials = [
        0.0,
        -0.0,
        f32::from_bits(1),
        -f32::from_bits(1),
        8_388_607.5,
        -8_388_607.5,
        8_388_608.0,
        -8_388_608.0,
        8_388_609.0,
        -0.5,
        0.5,
        -1.0,
        1.0,
        f32::MAX,
        f32::MIN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NAN,
    ];
    let check = |x: f32, p: f32| {
        assert_eq!(
            policy_core::estimator::fold(x, p).to_bits(),
            reference::fold(x, p).to_bits(),
            "fold({x:e} = {:#x}, {p:e})",
            x.to_bits()
        );
    };
    for &p in &periods {
        for &x in &specials {
            check(x, p);
            // Exact multiples of the period and their neighbours.
            for m in [-3.0f32, -1.0, 1.0, 2.0, 1e7, -1e7] {
                let y = m * p;
                check(y, p);
                check(f32::from_bits(y.to_bits().wrapping_add(1)), p);
                check(f32::from_bits(y.to_bits().wrapping_sub(1)), p);
            }
        }
        for _ in 0..200_000 {
            check(f32::from_bits(rng.next_u64() as u32), p);
            check(rng.uniform(-20.0, 20.0), p);
        }
    }
    // With period 1 the quotient is `x` itself: a sweep of every 61st bit pattern (every
    // exponent, both signs) checks the floor inside `fold` directly.
    for bits in (0..=u32::MAX).step_by(61) {
        check(f32::from_bits(bits), 1.0);
    }
    for _ in 0..1_000_000 {
        let p = f32::from_bits(rng.next_u64() as u32);
        check(f32::from_bits(rng.next_u64() as u32), p);
        check(rng.uniform(-10.0, 10.0), libm::fabsf(p) % 10.0);
    }
}
