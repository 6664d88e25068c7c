//! The `rotated` task's fifth action component turns the gripper about the vertical axis.
//!
//! The commanded yaw moves by `action × MAX_YAW_STEP` per control step and is clamped to
//! ±`YAW_LIMIT`; the gripper follows through the mocap weld with a lag. Measured (cube
//! scene, gripper in free space, full-rate turn): the gripper trails the command by 0.67,
//! 1.08, 1.33, … steps' worth, levelling off near 1.7 steps (a first-order lag whose error
//! shrinks by about 0.61 per step once the command stops); 15 steps after the command stops
//! it is within 3.5e-4 rad of it, and at the clamp within 4e-5 rad, with no overshoot. The
//! tolerances follow: a lag of at most 2 steps' worth during the turn, and 0.01 rad (0.6°,
//! about 30 times the measured error) once settled.

mod common;

use sim_harness::env::{MAX_YAW_STEP, YAW_LIMIT};
use sim_harness::geometry::fold_yaw;
use sim_harness::{FetchEnv, InitialConditions, Object, Task};

const SETTLE_STEPS: usize = 15;
const SETTLED_TOL: f64 = 0.01;

/// A reset with the block well clear of the turning fingers.
fn reset_clear(env: &mut FetchEnv) {
    let g = common::scene(Object::Cube).initial().gripper_xpos;
    let c = InitialConditions {
        object_xy: [g[0] + 0.12, g[1] + 0.12],
        object_yaw: 0.4,
        goal: g,
    };
    env.reset_to(&c).unwrap();
    assert!(
        env.gripper_yaw().abs() < 1e-4,
        "the gripper starts at yaw 0"
    );
}

fn yaw_step(env: &mut FetchEnv, rate: f64) {
    let s = env.step(&[0.0, 0.0, 0.0, rate, 0.0]).unwrap();
    assert!(s.fault.is_none());
}

#[test]
fn a_constant_yaw_rate_turns_the_gripper_by_n_steps() {
    let n = ((YAW_LIMIT / MAX_YAW_STEP).floor() as usize)
        .saturating_sub(1)
        .max(2);
    let mut env = common::env(Task::Rotated, Object::Cube);
    for sign in [1.0, -1.0] {
        reset_clear(&mut env);
        let mut last = 0.0;
        for k in 1..=n {
            yaw_step(&mut env, sign);
            let commanded = sign * k as f64 * MAX_YAW_STEP;
            assert!(
                (env.yaw_command() - commanded).abs() < 1e-12,
                "step {k}: command"
            );
            let yaw = env.gripper_yaw();
            assert!(
                sign * (yaw - last) > 0.0,
                "step {k}: the gripper keeps turning ({last} -> {yaw})"
            );
            let lag = sign * (commanded - yaw);
            assert!(
                (0.0..=2.0 * MAX_YAW_STEP).contains(&lag),
                "step {k}: lag {lag} rad"
            );
            last = yaw;
        }
        for _ in 0..SETTLE_STEPS {
            yaw_step(&mut env, 0.0);
        }
        let target = sign * n as f64 * MAX_YAW_STEP;
        let err = env.gripper_yaw() - target;
        assert!(
            err.abs() < SETTLED_TOL,
            "sign {sign}: turned {} for {target}",
            env.gripper_yaw()
        );
        // The observation's relative block yaw follows the gripper.
        let o = env.observe().observation;
        let relative = fold_yaw(0.4 - env.gripper_yaw(), Object::Cube.yaw_period());
        assert!((o[13] - relative).abs() < 1e-3, "{} vs {relative}", o[13]);
    }
}

#[test]
fn the_commanded_yaw_clamps_at_the_limit() {
    let to_limit = (YAW_LIMIT / MAX_YAW_STEP).ceil() as usize;
    let mut env = common::env(Task::Rotated, Object::Cube);
    for sign in [1.0, -1.0] {
        reset_clear(&mut env);
        let mut extreme: f64 = 0.0;
        for k in 1..=to_limit + 5 {
            yaw_step(&mut env, sign);
            if k >= to_limit {
                assert_eq!(env.yaw_command(), sign * YAW_LIMIT, "step {k}: clamped");
            } else {
                assert!(env.yaw_command().abs() < YAW_LIMIT);
            }
            extreme = extreme.max(sign * env.gripper_yaw());
        }
        for _ in 0..SETTLE_STEPS {
            yaw_step(&mut env, sign);
            extreme = extreme.max(sign * env.gripper_yaw());
        }
        assert_eq!(env.yaw_command(), sign * YAW_LIMIT);
        let yaw = env.gripper_yaw();
        assert!(
            (yaw - sign * YAW_LIMIT).abs() < SETTLED_TOL,
            "sign {sign}: settled at {yaw}"
        );
        assert!(
            extreme < YAW_LIMIT + SETTLED_TOL,
            "no overshoot past the limit: {extreme}"
        );
        // Turning back works from the limit.
        yaw_step(&mut env, -sign);
        assert!((env.yaw_command() - sign * (YAW_LIMIT - MAX_YAW_STEP)).abs() < 1e-12);
    }
}

#[test]
fn yaw_rate_scales_and_clips() {
    let mut a = common::env(Task::Rotated, Object::Cube);
    reset_clear(&mut a);
    yaw_step(&mut a, 0.5);
    yaw_step(&mut a, 0.5);
    assert!(
        (a.yaw_command() - MAX_YAW_STEP).abs() < 1e-12,
        "two half-rate steps make one step"
    );
    yaw_step(&mut a, 7.0);
    assert!(
        (a.yaw_command() - 2.0 * MAX_YAW_STEP).abs() < 1e-12,
        "the rate clips to 1"
    );
    yaw_step(&mut a, -0.25);
    assert!((a.yaw_command() - 1.75 * MAX_YAW_STEP).abs() < 1e-12);
}

#[test]
fn without_yaw_action_the_gripper_keeps_yaw_zero() {
    // gym-v4 has no yaw action; rotated with a zero yaw rate must behave the same. Random
    // Cartesian and finger actions make the arm wobble a little: measured |yaw| ≤ 0.008 rad
    // over these episodes; the bound is 0.03 rad (1.7°).
    let mut v4 = common::env(Task::GymV4, Object::Cube);
    let mut rot = common::env(Task::Rotated, Object::Cube);
    let mut worst: f64 = 0.0;
    for seed in 0..4 {
        let c = {
            v4.reseed(seed);
            v4.sample_initial_conditions()
        };
        v4.reset_to(&c).unwrap();
        rot.reset_to(&c).unwrap();
        for a in common::random_actions(Task::GymV4, 50, seed) {
            let s4 = v4.step(&a).unwrap();
            let sr = rot.step(&[a[0], a[1], a[2], 0.0, a[3]]).unwrap();
            worst = worst.max(v4.gripper_yaw().abs());
            assert!(
                v4.gripper_yaw().abs() < 0.03,
                "seed {seed}: gym-v4 yaw {}",
                v4.gripper_yaw()
            );
            assert_eq!(v4.yaw_command(), 0.0);
            assert_eq!(rot.yaw_command(), 0.0);
            // Same physics: everything but the (relative) block yaw agrees closely.
            for i in (0..25).filter(|&i| i != 13) {
                let (x, y) = (s4.observation.observation[i], sr.observation.observation[i]);
                assert!(
                    (x - y).abs() < 1e-6,
                    "seed {seed} obs[{i}]: gym-v4 {x}, rotated {y}"
                );
            }
        }
    }
    eprintln!("largest |gripper yaw| without yaw action: {worst}");
}
