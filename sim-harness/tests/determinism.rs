//! Determinism: a seed and an action sequence fix the episode bit for bit, whatever
//! environment, scene handle or thread runs it.

mod common;

use std::f64::consts::PI;

use sim_harness::{FetchEnv, Object, RewardKind, Task};

const SEED: u64 = 42;

#[test]
fn same_seed_and_actions_reproduce_bits() {
    for (task, object) in [
        (Task::GymV4, Object::Cube),
        (Task::Rotated, Object::Cube),
        (Task::Rotated, Object::Bar),
    ] {
        let actions = common::random_actions(task, 50, 7);
        let mut env = common::env(task, object);
        let first = common::rollout_bits(&mut env, SEED, &actions);
        // Same environment, after a full episode and some unrelated steps.
        env.reset_seeded(999);
        env.step(&actions[0]).unwrap();
        let second = common::rollout_bits(&mut env, SEED, &actions);
        assert_eq!(
            first, second,
            "{task:?}/{object:?}: a reused environment diverged"
        );
        // A fresh environment over the same scene.
        let third = common::rollout_bits(&mut common::env(task, object), SEED, &actions);
        assert_eq!(
            first, third,
            "{task:?}/{object:?}: a fresh environment diverged"
        );
        assert_eq!(first.len(), 51);
    }
}

#[test]
fn different_seeds_give_different_episodes() {
    let mut env = common::env(Task::Rotated, Object::Cube);
    let a = env.reset_seeded(1);
    let b = env.reset_seeded(2);
    assert_ne!(a.observation[3..5], b.observation[3..5], "object position");
    assert_ne!(a.desired_goal, b.desired_goal, "goal");
    assert_ne!(a.observation[13], b.observation[13], "block yaw");
    // Only the initial conditions are random: the robot starts in the same place.
    assert_eq!(a.observation[0..3], b.observation[0..3]);
}

#[test]
fn reset_sequence_after_a_seed_is_reproducible() {
    let mut a = common::env(Task::Rotated, Object::Cube);
    let mut b = common::env(Task::Rotated, Object::Cube);
    a.reset_seeded(5);
    b.reset_seeded(5);
    for _ in 0..5 {
        assert_eq!(common::obs_bits(&a.reset()), common::obs_bits(&b.reset()));
    }
    // `reseed` + `reset` is `reset_seeded`.
    a.reseed(77);
    assert_eq!(
        common::obs_bits(&a.reset()),
        common::obs_bits(&b.reset_seeded(77))
    );
}

#[test]
fn interleaved_environments_over_one_scene_agree() {
    let scene = common::scene(Object::Cube);
    let mut a = FetchEnv::new(scene, Task::Rotated, RewardKind::Sparse).unwrap();
    let mut b = FetchEnv::new(&scene.clone(), Task::Rotated, RewardKind::Sparse).unwrap();
    assert_eq!(
        common::obs_bits(&a.reset_seeded(SEED)),
        common::obs_bits(&b.reset_seeded(SEED))
    );
    for action in common::random_actions(Task::Rotated, 50, 3) {
        let (sa, sb) = (a.step(&action).unwrap(), b.step(&action).unwrap());
        assert_eq!(common::step_bits(&sa), common::step_bits(&sb));
    }
}

#[test]
fn environments_on_other_threads_agree() {
    let scene = common::scene(Object::Cube);
    let actions = common::random_actions(Task::Rotated, 50, 11);
    let here = common::rollout_bits(
        &mut common::env(Task::Rotated, Object::Cube),
        SEED,
        &actions,
    );
    let there: Vec<_> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..3)
            .map(|_| {
                let actions = &actions;
                s.spawn(move || {
                    let mut env = FetchEnv::new(scene, Task::Rotated, RewardKind::Sparse).unwrap();
                    common::rollout_bits(&mut env, SEED, actions)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for (i, t) in there.iter().enumerate() {
        assert_eq!(&here, t, "thread {i} diverged");
    }
}

#[test]
fn sampled_initial_conditions_follow_gymnasium() {
    let scene = common::scene(Object::Cube);
    let g = scene.initial().gripper_xpos;
    let h = scene.initial().height_offset;
    let mut env = common::env(Task::Rotated, Object::Cube);
    env.reseed(2024);
    let n = 2000;
    let (mut lifted, mut yaw_min, mut yaw_max, mut yaw_sum) = (0, f64::MAX, f64::MIN, 0.0);
    for _ in 0..n {
        let c = env.sample_initial_conditions();
        let (dx, dy) = (c.object_xy[0] - g[0], c.object_xy[1] - g[1]);
        assert!(
            dx.abs() <= 0.15 && dy.abs() <= 0.15,
            "object within ±0.15 m: {c:?}"
        );
        assert!(
            dx.hypot(dy) >= 0.1,
            "object at least 0.1 m from the gripper: {c:?}"
        );
        for (goal, gripper) in c.goal.iter().zip(&g).take(2) {
            assert!((goal - gripper).abs() <= 0.15, "goal within ±0.15 m: {c:?}");
        }
        assert!(c.goal[2] >= h && c.goal[2] < h + 0.45, "goal height: {c:?}");
        lifted += usize::from(c.goal[2] > h);
        assert!((-PI..PI).contains(&c.object_yaw));
        yaw_min = yaw_min.min(c.object_yaw);
        yaw_max = yaw_max.max(c.object_yaw);
        yaw_sum += c.object_yaw;
    }
    // Goals in the air with probability 1/2: 1000 ± 22 (1 sd) of 2000; allow 5 sd.
    assert!(
        (lifted as f64 - n as f64 / 2.0).abs() < 5.0 * (n as f64 / 4.0).sqrt(),
        "{lifted}"
    );
    // Block yaw over the full circle.
    assert!(
        yaw_min < -PI + 0.05 && yaw_max > PI - 0.05,
        "yaw spans [{yaw_min}, {yaw_max}]"
    );
    assert!(
        (yaw_sum / n as f64).abs() < 5.0 * PI / (3.0 * n as f64).sqrt(),
        "yaw mean"
    );

    let mut v4 = common::env(Task::GymV4, Object::Cube);
    for seed in 0..50 {
        v4.reseed(seed);
        assert_eq!(
            v4.sample_initial_conditions().object_yaw,
            0.0,
            "gym-v4 never rotates the block"
        );
    }
}
