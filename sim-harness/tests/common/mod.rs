//! Helpers shared by the sim-harness integration tests.
#![allow(dead_code, reason = "each test binary uses a different subset")]

use std::path::PathBuf;
use std::sync::OnceLock;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim_harness::scenario::Scenario;
use sim_harness::{FetchEnv, Object, Observation, RewardKind, Scene, Step, Task};

/// The directory of the gymnasium-robotics v4 reference trajectories.
pub fn gym_v4_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/gym_v4")
}

pub fn gym_v4_scenario_path(k: usize) -> PathBuf {
    gym_v4_dir().join(format!("scenario_{k}.json"))
}

/// Reference scenario `k` (0, 1, 2), parsed for `task`.
pub fn gym_v4_scenario(k: usize) -> Scenario {
    Scenario::load(&gym_v4_scenario_path(k), Task::GymV4).expect("reference scenario parses")
}

/// One scene per object per test binary (loading parses XML and meshes and runs the setup).
pub fn scene(object: Object) -> &'static Scene {
    static CUBE: OnceLock<Scene> = OnceLock::new();
    static BAR: OnceLock<Scene> = OnceLock::new();
    let cell = match object {
        Object::Cube => &CUBE,
        Object::Bar => &BAR,
    };
    cell.get_or_init(|| Scene::load(object).expect("run `cargo xtask setup` first"))
}

pub fn env(task: Task, object: Object) -> FetchEnv {
    FetchEnv::new(scene(object), task, RewardKind::Sparse).expect("env")
}

/// `n` actions for `task` drawn uniformly from [-1.2, 1.2] (so clipping is exercised).
pub fn random_actions(task: Task, n: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            (0..task.action_len())
                .map(|_| rng.random_range(-1.2..1.2))
                .collect()
        })
        .collect()
}

/// The bit patterns of everything an observation holds.
pub fn obs_bits(o: &Observation) -> Vec<u64> {
    o.observation
        .iter()
        .chain(&o.achieved_goal)
        .chain(&o.desired_goal)
        .map(|v| v.to_bits())
        .collect()
}

/// The bit patterns of a step's observation, reward and flags.
pub fn step_bits(s: &Step) -> Vec<u64> {
    let mut bits = obs_bits(&s.observation);
    bits.extend([
        s.reward.to_bits(),
        u64::from(s.is_success),
        u64::from(s.truncated),
    ]);
    bits.push(u64::from(s.fault.is_some()));
    bits
}

/// Resets with `seed`, runs `actions`, and returns the bits of the reset and of every step.
pub fn rollout_bits(env: &mut FetchEnv, seed: u64, actions: &[Vec<f64>]) -> Vec<Vec<u64>> {
    let mut out = vec![obs_bits(&env.reset_seeded(seed))];
    for a in actions {
        out.push(step_bits(&env.step(a).expect("step")));
    }
    out
}

pub fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "length mismatch");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}
