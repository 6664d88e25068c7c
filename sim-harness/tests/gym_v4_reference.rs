//! The `gym-v4` task against gymnasium-robotics FetchPickAndPlace-v4 on MuJoCo 3.17.0.
//!
//! `tests/data/gym_v4/` holds three episodes recorded from the real environment by
//! `tools/reference/gym_v4_reference.py` (one of uniform random actions in [-1.2, 1.2], so
//! clipping is exercised, and two of a scripted reach with noise): the scenario (initial object
//! position, goal, actions) and every observation gymnasium returned. Replaying each scenario
//! must reproduce every line to 1e-9 (the port currently agrees to about 1e-15).

mod common;

use serde_json::Value;
use sim_harness::scenario::{self, ReplayLine};
use sim_harness::{FetchEnv, Object, RewardKind, Task};

const TOL: f64 = 1e-9;

fn reference(k: usize) -> Vec<Value> {
    let path = common::gym_v4_dir().join(format!("reference_{k}.jsonl"));
    let text = std::fs::read_to_string(&path).expect("reference file");
    text.lines()
        .map(|l| serde_json::from_str(l).expect("reference line parses"))
        .collect()
}

fn floats(v: &Value, key: &str) -> Vec<f64> {
    v[key]
        .as_array()
        .unwrap_or_else(|| panic!("`{key}` missing"))
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

/// Compares one replay line with one reference line; returns the largest deviation.
fn compare(k: usize, ours: &ReplayLine, theirs: &Value) -> f64 {
    let t = ours.t;
    let mut worst: f64 = 0.0;
    for (key, mine) in [
        ("observation", &ours.observation),
        ("achieved_goal", &ours.achieved_goal),
        ("desired_goal", &ours.desired_goal),
    ] {
        let reference = floats(theirs, key);
        assert_eq!(
            mine.len(),
            reference.len(),
            "scenario {k} t={t}: {key} length"
        );
        for (i, (a, b)) in mine.iter().zip(&reference).enumerate() {
            let d = (a - b).abs();
            assert!(
                d <= TOL,
                "scenario {k} t={t}: {key}[{i}] = {a}, reference {b} (|d| = {d:e})"
            );
            worst = worst.max(d);
        }
    }
    if t == 0 {
        assert!(
            theirs.get("reward").is_none(),
            "the reference reset line has no reward"
        );
        assert_eq!(
            ours.reward, None,
            "scenario {k}: the reset line carries no reward"
        );
        assert_eq!(
            ours.is_success, None,
            "scenario {k}: the reset line carries no success"
        );
    } else {
        assert_eq!(
            theirs["t"].as_u64(),
            Some(t as u64),
            "scenario {k}: step index"
        );
        let reward = theirs["reward"].as_f64().expect("reward");
        assert_eq!(
            ours.reward,
            Some(reward),
            "scenario {k} t={t}: sparse reward"
        );
        let success = theirs["is_success"].as_bool().expect("is_success");
        assert_eq!(
            ours.is_success,
            Some(success),
            "scenario {k} t={t}: is_success"
        );
        assert_eq!(
            ours.sim_fault, None,
            "scenario {k} t={t}: no simulator fault"
        );
    }
    worst
}

#[test]
fn replay_matches_gymnasium_v4_step_for_step() {
    let scene = common::scene(Object::Cube);
    for k in 0..3 {
        let scenario = common::gym_v4_scenario(k);
        let reference = reference(k);
        assert_eq!(
            reference.len(),
            51,
            "reference {k}: reset line plus 50 steps"
        );
        assert_eq!(scenario.actions.len(), 50);
        let mut env = FetchEnv::new(scene, Task::GymV4, RewardKind::Sparse).unwrap();
        let ours = scenario::replay(&mut env, &scenario).unwrap();
        assert_eq!(ours.len(), reference.len(), "scenario {k}: number of lines");
        let mut worst: f64 = 0.0;
        for (line, reference_line) in ours.iter().zip(&reference) {
            worst = worst.max(compare(k, line, reference_line));
        }
        eprintln!("scenario {k}: largest deviation from gymnasium {worst:e}");
    }
}

#[test]
fn dense_reward_is_minus_the_reference_distance() {
    let scene = common::scene(Object::Cube);
    let scenario = common::gym_v4_scenario(2);
    let reference = reference(2);
    let mut env = FetchEnv::new(scene, Task::GymV4, RewardKind::Dense).unwrap();
    let ours = scenario::replay(&mut env, &scenario).unwrap();
    for (line, r) in ours.iter().zip(&reference).skip(1) {
        let (a, g) = (floats(r, "achieved_goal"), floats(r, "desired_goal"));
        let d = a
            .iter()
            .zip(&g)
            .map(|(x, y)| (x - y).powi(2))
            .sum::<f64>()
            .sqrt();
        let reward = line.reward.expect("step lines carry a reward");
        assert!(
            (reward + d).abs() <= TOL,
            "t={}: dense reward {reward}, -distance {}",
            line.t,
            -d
        );
        assert_eq!(line.is_success, Some(d < 0.05), "t={}", line.t);
    }
}
