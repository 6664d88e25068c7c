//! The estimator: positions kept and velocities derived under `ideal`, exact delay compensation when its motion
//! model holds, less noise on a still block (but not less bias), restarts on a knock,
//! per-episode resets, determinism, and no poisoning by non-finite inputs.

use super::*;
use crate::conditions::{Profile, Sensor};
use crate::layout::*;
use std::f64::consts::FRAC_PI_2;

const PERIOD: f64 = FRAC_PI_2;
const GOAL: [f64; GOAL_LEN] = [1.3, 0.7, 0.5];

/// A world the estimator's motion model describes exactly: the grip site moves
/// `pos_gain × MAX_POS_STEP × action` per step, the gripper's yaw follows the clamped
/// integrated yaw command with the model's lag, and the block rests at `block` with world
/// yaw `block_yaw`.
struct ModelWorld {
    config: EstimatorConfig,
    grip: [f64; 3],
    yaw_command: f64,
    gripper_yaw: f64,
    block: [f64; 3],
    block_yaw: f64,
}

impl ModelWorld {
    fn new(config: EstimatorConfig) -> ModelWorld {
        ModelWorld {
            config,
            grip: [1.2, 0.7, 0.55],
            yaw_command: 0.0,
            gripper_yaw: 0.0,
            block: [1.35, 0.8, 0.425],
            block_yaw: 0.3,
        }
    }

    fn truth(&self) -> [f64; OBS_LEN] {
        let mut o = [0.0; OBS_LEN];
        for k in 0..3 {
            o[GRIP_POS.start + k] = self.grip[k];
            o[OBJECT_POS.start + k] = self.block[k];
            o[OBJECT_REL_POS.start + k] = self.block[k] - self.grip[k];
        }
        o[GRIPPER_STATE.start] = 0.04;
        o[GRIPPER_STATE.start + 1] = 0.04;
        o[OBJECT_YAW] = crate::geometry::fold_yaw(self.block_yaw - self.gripper_yaw, PERIOD);
        o
    }

    fn step(&mut self, a: &[f32; POLICY_ACTION_LEN]) {
        let c = self.config;
        for (g, u) in self.grip.iter_mut().zip(a) {
            *g += f64::from(c.pos_gain * c.pos_step * u.clamp(-1.0, 1.0));
        }
        let limit = f64::from(c.yaw_limit);
        self.yaw_command = (self.yaw_command
            + f64::from(c.yaw_step * a[ACTION_YAW].clamp(-1.0, 1.0)))
        .clamp(-limit, limit);
        self.gripper_yaw += f64::from(c.yaw_lag) * (self.yaw_command - self.gripper_yaw);
    }
}

/// A varied action sequence (no gripper command: the block stays where it is).
fn action(t: usize) -> [f32; POLICY_ACTION_LEN] {
    let s = t as f32;
    [
        (0.7 * s).sin(),
        (0.3 * s + 1.0).cos(),
        -0.4 * (0.5 * s).sin(),
        (0.9 * s).sin(),
        0.0,
    ]
}

fn realistic_without_bias() -> Profile {
    let mut p = Profile::realistic();
    p.sensor.object_bias_m = 0.0;
    p
}

/// Under `ideal` the estimate is the input's positions and yaw (to f32 rounding) with the
/// velocities, as under noise, finite differences of consecutive estimates: the sensor's
/// own velocity entries never reach the controller.
#[test]
fn under_ideal_it_keeps_the_positions_and_derives_the_velocities() {
    let config = for_profile(&Profile::ideal(), PERIOD, true);
    let mut world = ModelWorld::new(config);
    let mut e = Estimator::new(config);
    let mut last: Option<[f32; POLICY_INPUT_LEN]> = None;
    for t in 0..30 {
        let mut x = crate::layout::policy_input(&world.truth(), &GOAL);
        // What a simulator reports as velocities: anything but finite differences.
        for i in OBJECT_VELP
            .chain(OBJECT_VELR)
            .chain(GRIP_VELP)
            .chain(GRIPPER_VEL)
        {
            x[i] = 0.123;
        }
        let out = e.estimate(&x);
        for i in GRIP_POS.chain(OBJECT_POS).chain(OBJECT_REL_POS) {
            assert!((out[i] - x[i]).abs() < 1e-6, "step {t} entry {i}");
        }
        assert!(fold(out[OBJECT_YAW] - x[OBJECT_YAW], PERIOD as f32).abs() < 1e-5);
        let before = last.unwrap_or(out);
        for k in 0..3 {
            assert_eq!(
                out[GRIP_VELP.start + k],
                out[GRIP_POS.start + k] - before[GRIP_POS.start + k]
            );
            assert_eq!(
                out[OBJECT_VELP.start + k],
                out[OBJECT_REL_POS.start + k] - before[OBJECT_REL_POS.start + k]
            );
        }
        assert_ne!(out[GRIP_VELP.start], 0.123);
        last = Some(out);
        let a = action(t);
        e.commanded(&a);
        world.step(&a);
    }
}

#[test]
fn latency_is_compensated_exactly_when_the_motion_model_holds() {
    for delay in [1, 2, 3] {
        let mut profile = Profile::ideal();
        profile.delay_steps = delay;
        let config = for_profile(&profile, PERIOD, true);
        let mut world = ModelWorld::new(config);
        let mut sensor = Sensor::new(&profile, PERIOD);
        sensor.begin_episode(1);
        let mut e = Estimator::new(config);
        let (mut raw_err, mut est_err) = (0.0f64, 0.0f64);
        for t in 0..40 {
            let truth = crate::layout::policy_input(&world.truth(), &GOAL);
            let seen = sensor.observe(&world.truth(), &GOAL);
            let est = e.estimate(&seen);
            for i in GRIP_POS.chain(OBJECT_REL_POS).chain([OBJECT_YAW]) {
                let wrap = if i == OBJECT_YAW {
                    config.yaw_period
                } else {
                    0.0
                };
                let d = |x: f32| f64::from(fold(x - truth[i], wrap)).abs();
                assert!(d(est[i]) < 1e-4, "delay {delay} step {t} index {i}");
                raw_err = raw_err.max(d(seen[i]));
                est_err = est_err.max(d(est[i]));
            }
            let a = action(t);
            e.commanded(&a);
            world.step(&a);
        }
        assert!(
            raw_err > 0.02,
            "the raw input was late (else the test is void)"
        );
        assert!(est_err < 1e-4);
    }
}

/// Per-step errors of the raw input and the estimate against the truth, of the block
/// position (one coordinate) and the relative yaw, over steps `from..40` of `episodes`
/// episodes with a still gripper over a still block.
fn still_block_errors(profile: &Profile, episodes: u64, from: usize) -> [Vec<f64>; 4] {
    let config = for_profile(profile, PERIOD, true);
    let world = ModelWorld::new(config);
    let truth = crate::layout::policy_input(&world.truth(), &GOAL);
    let mut sensor = Sensor::new(profile, PERIOD);
    let mut e = Estimator::new(config);
    let mut out: [Vec<f64>; 4] = Default::default();
    for seed in 0..episodes {
        sensor.begin_episode(seed);
        e.reset();
        for t in 0..40 {
            let seen = sensor.observe(&world.truth(), &GOAL);
            let est = e.estimate(&seen);
            e.commanded(&[0.0; POLICY_ACTION_LEN]);
            if t >= from {
                let x = OBJECT_POS.start;
                out[0].push(f64::from(seen[x] - truth[x]));
                out[1].push(f64::from(est[x] - truth[x]));
                let y = |v: f32| f64::from(fold(v - truth[OBJECT_YAW], PERIOD as f32));
                out[2].push(y(seen[OBJECT_YAW]));
                out[3].push(y(est[OBJECT_YAW]));
            }
        }
    }
    out
}

fn rms(xs: &[f64]) -> f64 {
    (xs.iter().map(|x| x * x).sum::<f64>() / xs.len() as f64).sqrt()
}

#[test]
fn on_a_still_block_it_cuts_the_per_step_noise_of_position_and_yaw() {
    let [raw_pos, est_pos, raw_yaw, est_yaw] =
        still_block_errors(&realistic_without_bias(), 200, 20);
    // The sensor's σ: 5 mm and 3°.
    assert!((rms(&raw_pos) - 0.005).abs() < 0.0005, "{}", rms(&raw_pos));
    assert!((rms(&raw_yaw) - 3f64.to_radians()).abs() < 0.3f64.to_radians());
    // After 20 steps the filters have averaged well over ten measurements.
    assert!(
        rms(&est_pos) < 0.3 * rms(&raw_pos),
        "{} vs {}",
        rms(&est_pos),
        rms(&raw_pos)
    );
    assert!(
        rms(&est_yaw) < 0.35 * rms(&raw_yaw),
        "{} vs {}",
        rms(&est_yaw),
        rms(&raw_yaw)
    );
}

#[test]
fn the_calibration_bias_passes_through() {
    // The block's per-episode error of the estimate is the sensor's per-episode bias: the
    // filter averages the per-step noise away around it, not the bias.
    let [raw, est, _, _] = still_block_errors(&Profile::realistic(), 100, 10);
    let mean = |xs: &[f64]| xs.iter().sum::<f64>() / xs.len() as f64;
    let biases: Vec<f64> = raw.chunks(30).map(mean).collect();
    assert!(
        rms(&biases) > 0.002,
        "the bias is there (else the test is void)"
    );
    for (r, e) in raw.chunks(30).zip(est.chunks(30)) {
        assert!(
            (mean(r) - mean(e)).abs() < 0.002,
            "{} vs {}",
            mean(r),
            mean(e)
        );
    }
}

#[test]
fn a_knock_restarts_the_block_estimate_at_once() {
    let profile = realistic_without_bias();
    let config = for_profile(&profile, PERIOD, true);
    let mut world = ModelWorld::new(config);
    let mut sensor = Sensor::new(&profile, PERIOD);
    sensor.begin_episode(9);
    let mut e = Estimator::new(config);
    for t in 0..60 {
        if t == 30 {
            world.block[0] -= 0.15;
            world.block[1] += 0.1;
            world.block_yaw += 0.5;
        }
        let seen = sensor.observe(&world.truth(), &GOAL);
        let est = e.estimate(&seen);
        e.commanded(&[0.0; POLICY_ACTION_LEN]);
        // One step of delay: the knock is seen at step 31.
        if t >= 31 {
            for k in 0..2 {
                let err = (est[OBJECT_POS.start + k] as f64 - world.block[k]).abs();
                assert!(err < 0.02, "step {t}: {err}");
            }
        }
    }
}

/// `n` steps of a realistic episode seeded `seed` with the model world's motion.
fn episode(e: &mut Estimator, seed: u64, n: usize) -> Vec<[f32; POLICY_INPUT_LEN]> {
    let profile = Profile::realistic();
    let mut world = ModelWorld::new(*e.config());
    let mut sensor = Sensor::new(&profile, PERIOD);
    sensor.begin_episode(seed);
    (0..n)
        .map(|t| {
            let est = e.estimate(&sensor.observe(&world.truth(), &GOAL));
            e.commanded(&action(t));
            world.step(&action(t));
            est
        })
        .collect()
}

#[test]
fn it_is_deterministic_and_resets_per_episode() {
    let config = for_profile(&Profile::realistic(), PERIOD, true);
    let fresh = |seed| episode(&mut Estimator::new(config), seed, 30);
    assert_eq!(fresh(4), fresh(4));
    let mut reused = Estimator::new(config);
    let first = episode(&mut reused, 3, 30);
    assert_ne!(first, fresh(4));
    reused.reset();
    assert_eq!(reused, Estimator::new(config));
    assert_eq!(episode(&mut reused, 4, 30), fresh(4));
}

#[test]
fn non_finite_inputs_and_actions_do_not_poison_the_state() {
    let config = for_profile(&Profile::realistic(), PERIOD, true);
    let mut e = Estimator::new(config);
    let good = episode(&mut e.clone(), 5, 10);
    episode(&mut e, 5, 10);
    e.estimate(&[f32::NAN; POLICY_INPUT_LEN]);
    e.commanded(&[f32::NAN, f32::INFINITY, 0.0, f32::NAN, 0.0]);
    let after = e.estimate(&good[9]);
    for i in GRIP_POS
        .chain(OBJECT_POS)
        .chain(OBJECT_REL_POS)
        .chain([OBJECT_YAW])
    {
        assert!(after[i].is_finite(), "index {i}");
    }
}

#[test]
fn the_runtime_checks_run_the_realistic_configuration() {
    // policy-core's no-panic check and footprint bench use REALISTIC_CUBE: it must be what
    // the harness configures for `realistic` on the cube (to f32 rounding of the degrees).
    let want = for_profile(&Profile::realistic(), PERIOD, true);
    let got = policy_core::estimator::REALISTIC_CUBE;
    assert_eq!(got.delay_steps, want.delay_steps);
    assert_eq!(got.gripper_yaw, want.gripper_yaw);
    let pairs = [
        (got.object_pos_m, want.object_pos_m),
        (got.object_yaw_rad, want.object_yaw_rad),
        (got.grip_pos_m, want.grip_pos_m),
        (got.yaw_period, want.yaw_period),
        (got.pos_gain, want.pos_gain),
        (got.pos_step, want.pos_step),
        (got.yaw_step, want.yaw_step),
        (got.yaw_limit, want.yaw_limit),
        (got.yaw_lag, want.yaw_lag),
        (got.still_pos_m, want.still_pos_m),
        (got.still_yaw_rad, want.still_yaw_rad),
        (got.held_pos_m, want.held_pos_m),
        (got.held_yaw_rad, want.held_yaw_rad),
        (got.reckon_pos_m, want.reckon_pos_m),
        (got.gate_sigmas, want.gate_sigmas),
        (got.held_width, want.held_width),
        (got.held_xy_m, want.held_xy_m),
        (got.held_z_m, want.held_z_m),
    ];
    for (i, (g, w)) in pairs.into_iter().enumerate() {
        assert!(
            (g - w).abs() <= 1e-6 * w.abs(),
            "field {i}: {g} against {w}"
        );
    }
}
