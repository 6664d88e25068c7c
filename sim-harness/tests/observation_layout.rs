//! The observation layout against values known by hand for a known state.

mod common;

use sim_harness::env::DISTANCE_THRESHOLD;
use sim_harness::geometry::fold_yaw;
use sim_harness::layout::{self, OBS_LEN, POLICY_INPUT_LEN};
use sim_harness::{InitialConditions, Object, Task};

/// gymnasium-robotics' grip-site position and finger joint positions right after a reset
/// (line 0 of every reference trajectory; they do not depend on the sampled object or goal).
const GRIP_AT_RESET: [f64; 3] = [1.3419135601172278, 0.7491010096967585, 0.5347227428697142];
const FINGERS_AT_RESET: [f64; 2] = [5.16650724002928e-06, 1.299916467992159e-07];

#[test]
fn layout_ranges_tile_the_vectors() {
    let ranges = [
        layout::GRIP_POS,
        layout::OBJECT_POS,
        layout::OBJECT_REL_POS,
        layout::GRIPPER_STATE,
        layout::OBJECT_ROT,
        layout::OBJECT_VELP,
        layout::OBJECT_VELR,
        layout::GRIP_VELP,
        layout::GRIPPER_VEL,
    ];
    let mut next = 0;
    for r in ranges {
        assert_eq!(r.start, next, "{r:?} does not follow the previous field");
        next = r.end;
    }
    assert_eq!(next, OBS_LEN);
    assert_eq!(layout::DESIRED_GOAL, OBS_LEN..POLICY_INPUT_LEN);
    assert_eq!(layout::OBJECT_YAW, layout::OBJECT_ROT.end - 1);
    assert_eq!(POLICY_INPUT_LEN, 28);
    assert_eq!(
        [
            layout::ACTION_POS.start,
            layout::ACTION_POS.end,
            layout::ACTION_YAW,
            layout::ACTION_GRIPPER
        ],
        [0, 3, 3, 4]
    );
    assert_eq!(layout::POLICY_ACTION_LEN, 5);
}

#[test]
fn reset_observation_holds_the_known_values() {
    let scene = common::scene(Object::Cube);
    let initial = scene.initial();
    let scenario = common::gym_v4_scenario(0);
    let c = scenario.conditions;
    let mut env = common::env(Task::GymV4, Object::Cube);
    let r = env.reset_to(&c).unwrap();
    let o = &r.observation;

    // Positions.
    for k in 0..3 {
        assert!(
            (o[layout::GRIP_POS][k] - GRIP_AT_RESET[k]).abs() < 1e-9,
            "grip[{k}] = {}",
            o[k]
        );
        // The setup's recorded gripper position lags the reset's mj_forward by one step.
        assert!(
            (o[k] - initial.gripper_xpos[k]).abs() < 1e-5,
            "grip[{k}] vs setup"
        );
        assert_eq!(
            o[layout::OBJECT_REL_POS][k],
            o[3 + k] - o[k],
            "object_rel_pos[{k}]"
        );
    }
    assert_eq!(
        &o[3..5],
        &c.object_xy,
        "object xy is the scenario's, exactly"
    );
    assert!(
        (o[5] - initial.height_offset).abs() < 1e-6,
        "object z {} on the table",
        o[5]
    );
    assert!(
        (o[5] - 0.4249).abs() < 1e-3,
        "block centre 2.5 cm above the 0.4 m table top"
    );
    assert_eq!(
        r.achieved_goal.as_slice(),
        &o[layout::OBJECT_POS],
        "achieved goal is the block"
    );
    assert_eq!(r.desired_goal, c.goal, "desired goal is the scenario's");
    assert_eq!(env.goal(), c.goal);

    // Fingers: closed to a few micrometres, as in gymnasium.
    for k in 0..2 {
        let f = o[layout::GRIPPER_STATE][k];
        assert!((f - FINGERS_AT_RESET[k]).abs() < 1e-9, "finger {k} = {f}");
    }
    // The block rests upright, and nothing moves yet (velocities are per control step).
    for (i, v) in o[layout::OBJECT_ROT].iter().enumerate() {
        assert!(v.abs() < 1e-9, "object_rot[{i}] = {v}");
    }
    for (i, v) in o.iter().enumerate().skip(layout::OBJECT_VELP.start) {
        assert!(v.abs() < 1e-4, "velocity obs[{i}] = {v} at reset");
    }

    // The policy input is the observation then the desired goal, in f32.
    let input = r.policy_input();
    for i in 0..OBS_LEN {
        assert_eq!(input[i], o[i] as f32, "policy input [{i}]");
    }
    for (k, (got, goal)) in input[layout::DESIRED_GOAL].iter().zip(&c.goal).enumerate() {
        assert_eq!(*got, *goal as f32, "policy input goal [{k}]");
    }
    assert!((r.goal_distance() - dist(&r.achieved_goal, &c.goal)).abs() < 1e-15);
}

fn dist(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[test]
fn step_observation_keeps_its_identities() {
    let mut env = common::env(Task::GymV4, Object::Cube);
    let mut sparse_seen = [false, false];
    for (seed, action) in [(1, [0.5, -0.3, 0.2, 1.0]), (2, [-1.0, 1.0, -1.0, -1.0])] {
        env.reset_seeded(seed);
        for _ in 0..5 {
            let s = env.step(&action).unwrap();
            let o = &s.observation.observation;
            for k in 0..3 {
                assert_eq!(o[6 + k], o[3 + k] - o[k], "object_rel_pos[{k}]");
            }
            assert_eq!(s.observation.achieved_goal.as_slice(), &o[3..6]);
            let d = dist(&s.observation.achieved_goal, &s.observation.desired_goal);
            assert_eq!(s.reward, if d > DISTANCE_THRESHOLD { -1.0 } else { 0.0 });
            assert_eq!(s.is_success, d < DISTANCE_THRESHOLD);
            sparse_seen[usize::from(s.is_success)] = true;
            // A displacement of 5 cm per unit action bounds the gripper's speed per step.
            for (i, v) in o[layout::GRIP_VELP].iter().enumerate() {
                assert!(v.abs() < 0.06, "grip_velp[{i}] = {v} m per step");
            }
        }
    }
    assert!(
        sparse_seen[0],
        "the block is far from the goal at some step"
    );
}

#[test]
fn rotated_reports_block_yaw_relative_to_the_gripper() {
    use std::f64::consts::{FRAC_PI_2, PI};
    // (object, block yaw θ, index 13 by hand): θ reduced by the block's symmetry (cube: a
    // quarter turn, into (−π/4, π/4]; bar: a half turn, into (−π/2, π/2]), the gripper being
    // at yaw 0 after a reset.
    let cases = [
        (Object::Cube, 0.6, 0.6),
        (Object::Cube, 0.0, 0.0),
        (Object::Cube, -2.5, -2.5 + PI),
        (Object::Cube, 3.0, 3.0 - PI),
        (Object::Cube, -1.2, -1.2 + FRAC_PI_2),
        (Object::Cube, 1.0, 1.0 - FRAC_PI_2),
        (Object::Bar, 1.2, 1.2),
        (Object::Bar, 2.1, 2.1 - PI),
        (Object::Bar, -2.0, -2.0 + PI),
        (Object::Bar, -0.3, -0.3),
    ];
    for (object, theta, by_hand) in cases {
        let mut env = common::env(Task::Rotated, object);
        let g = common::scene(object).initial().gripper_xpos;
        let c = InitialConditions {
            object_xy: [g[0] + 0.12, g[1] - 0.08],
            object_yaw: theta,
            goal: g,
        };
        let o = env.reset_to(&c).unwrap().observation;
        let gripper = env.gripper_yaw();
        assert!(gripper.abs() < 1e-4, "gripper starts at yaw 0: {gripper}");
        let period = object.yaw_period();
        // Exact up to the rounding of θ through the block's quaternion and rotation matrix.
        let expected = fold_yaw(theta - gripper, period);
        assert!(
            (o[layout::OBJECT_YAW] - expected).abs() < 1e-12,
            "{object:?} θ {theta}: {} vs {expected}",
            o[13]
        );
        assert!(
            (o[layout::OBJECT_YAW] - by_hand).abs() < 1e-4,
            "{object:?} θ {theta}: index 13 is {}, by hand {by_hand}",
            o[13]
        );
        assert!(o[13] > -period / 2.0 && o[13] <= period / 2.0);
        assert!(
            o[11].abs() < 1e-9 && o[12].abs() < 1e-9,
            "block upright: {:?}",
            &o[11..13]
        );
        // No yaw action: the gripper keeps its yaw and the untouched block keeps its own
        // (it settles on the table by a few nanoradians).
        for _ in 0..3 {
            let s = env.step(&[0.0, 0.0, 0.0, 0.0, 0.0]).unwrap();
            let o = s.observation.observation;
            let expected = fold_yaw(theta - env.gripper_yaw(), period);
            assert!(
                (o[13] - expected).abs() < 1e-9,
                "θ {theta}: {} vs {expected}",
                o[13]
            );
            assert!((o[13] - by_hand).abs() < 1e-3, "θ {theta}: {}", o[13]);
        }
    }
}

#[test]
fn velocities_are_per_control_step() {
    // gymnasium scales site velocities by dt = 20 × 2 ms, so a velocity reads as metres per
    // control step and is comparable to the step-to-step displacement. The mocap target is
    // re-anchored at the gripper every step, so the gripper slows down towards it within the
    // step: in steady motion the end-of-step velocity is about 0.72 of the step's mean
    // (measured), well inside [0.5, 1.0]; without the dt scaling it would be 25 times larger.
    let mut env = common::env(Task::GymV4, Object::Cube);
    let g = common::scene(Object::Cube).initial().gripper_xpos;
    let c = InitialConditions {
        object_xy: [g[0] - 0.1, g[1] + 0.1],
        object_yaw: 0.0,
        goal: g,
    };
    let mut prev = env.reset_to(&c).unwrap().observation;
    for t in 1..=8 {
        let o = env
            .step(&[0.6, -0.4, 0.0, 0.0])
            .unwrap()
            .observation
            .observation;
        if t >= 4 {
            for k in 0..2 {
                let moved = o[k] - prev[k];
                let velp = o[layout::GRIP_VELP][k];
                assert!(moved.abs() > 0.005, "the gripper moves along axis {k}");
                let ratio = velp / moved;
                assert!(
                    (0.5..1.0).contains(&ratio),
                    "t {t} axis {k}: velp {velp} vs {moved}"
                );
                // The block is still: its velocity relative to the gripper is minus the gripper's.
                assert!((o[layout::OBJECT_VELP][k] + velp).abs() < 1e-6);
            }
        }
        prev = o;
    }
}
