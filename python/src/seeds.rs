//! sim-harness's episode seeds (`seeds.rs`), so that Python resets the episodes a run used:
//! `reset(seed=eval_episode_seed(run_seed, i))` is evaluation episode `i` of a trainer run
//! seeded `run_seed`, `harness_episode_seeds(seed, n)[i]` episode `i` of a parity or fault
//! sweep run with `--seed seed`.

use pyo3::prelude::*;
use sim_harness::seeds;

/// SplitMix64 of a run seed and an index: an independent episode seed.
#[pyfunction]
pub fn episode_seed(seed: u64, index: u64) -> u64 {
    seeds::episode_seed(seed, index)
}

/// Seed of training episode `i` of a trainer run (the even indices of its sequence).
#[pyfunction]
pub fn train_episode_seed(run_seed: u64, i: usize) -> u64 {
    seeds::train_episode_seed(run_seed, i)
}

/// Seed of evaluation episode `i` of a trainer run (the odd indices: never a training seed).
#[pyfunction]
pub fn eval_episode_seed(run_seed: u64, i: usize) -> u64 {
    seeds::eval_episode_seed(run_seed, i)
}

/// The seeds of episodes `0..n` of a harness run (parity, fault sweeps) seeded `seed`.
#[pyfunction]
pub fn harness_episode_seeds(seed: u64, n: usize) -> Vec<u64> {
    seeds::harness_episode_seeds(seed, n)
}
