//! Every seed derivation of the project, in one place. A run is fixed by one `u64`; each
//! random stream it needs (training episodes, evaluation episodes, fault draws, worker
//! generators) is derived from it here, so streams never collide by accident and the same
//! seed always means the same episodes.
//!
//! - Training and evaluation episodes of a trainer run come from one SplitMix64 sequence:
//!   training uses the even indices, evaluation the odd ones, so they never share a seed.
//! - Harness runs (parity, fault sweeps, renders) run a trainer run's evaluation episodes,
//!   so the same `--seed` gives the same episodes in every harness command and in
//!   `trainer eval`.
//! - Named streams ([`Stream`]) separate generators that start from the same run seed.

use policy_core::splitmix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Independent generator streams derived from one seed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stream {
    /// The choreographer's per-episode generators (indexed by the episode).
    A3cWorker,
    /// A condition profile's sensor noise and calibration bias, per episode.
    Sensor,
    /// A condition profile's dynamics draw, per episode.
    Dynamics,
    /// When and where a knock moves the block, per episode.
    Knock,
    /// Whether a training episode is knocked (a run that knocks a share of them).
    TrainingKnock,
    /// Whether a training episode runs under the ideal counterpart of the run's profile.
    TrainingIdeal,
}

impl Stream {
    /// The constant mixed into the seed to open this stream (kept as first released, so
    /// recorded runs stay reproducible).
    const fn salt(self) -> u64 {
        match self {
            Stream::A3cWorker => 0xA3C0,
            // ASCII "sensor", "dynamo", "knock".
            Stream::Sensor => 0x7365_6E73_6F72,
            Stream::Dynamics => 0x6479_6E61_6D6F,
            Stream::Knock => 0x006B_6E6F_636B,
            // ASCII "tknock", "tideal".
            Stream::TrainingKnock => 0x746B_6E6F_636B,
            Stream::TrainingIdeal => 0x7469_6465_616C,
        }
    }

    /// The seed of this stream under `seed`.
    pub const fn of(self, seed: u64) -> u64 {
        seed ^ self.salt()
    }

    /// Whether the episode seeded `episode_seed` is among the `share` (0 to 1) of episodes
    /// this stream picks: an independent draw per episode, the same on any thread count.
    pub fn picks(self, episode_seed: u64, share: f64) -> bool {
        share >= 1.0
            || (share > 0.0
                && ChaCha8Rng::seed_from_u64(self.of(episode_seed)).random::<f64>() < share)
    }
}

/// Mixes a run seed and an index into an independent episode seed (SplitMix64's output
/// function, policy-core's [`splitmix::mix`]).
pub fn episode_seed(seed: u64, index: u64) -> u64 {
    splitmix::mix(
        seed ^ index
            .wrapping_mul(splitmix::GAMMA)
            .wrapping_add(0xD1B5_4A32_D192_ED03),
    )
}

/// Seed of training episode `i` of a trainer run: the even indices of its sequence.
pub fn train_episode_seed(run_seed: u64, i: usize) -> u64 {
    episode_seed(run_seed, 2 * i as u64)
}

/// Seed of evaluation episode `i` of a trainer run: the odd indices, so never a training
/// episode's seed.
pub fn eval_episode_seed(run_seed: u64, i: usize) -> u64 {
    episode_seed(run_seed, 2 * i as u64 + 1)
}

/// The seeds of episodes `0..n` of a harness run seeded `seed`: the evaluation episodes
/// of a trainer run with that seed, so `sim-harness parity --seed S` and
/// `trainer eval --seed S` run the same episodes.
pub fn harness_episode_seeds(seed: u64, n: usize) -> Vec<u64> {
    (0..n).map(|i| eval_episode_seed(seed, i)).collect()
}

/// Seed of the fault draws of the episode seeded `episode`, in a run with `fault_seed`.
pub fn episode_fault_seed(fault_seed: u64, episode: u64) -> u64 {
    fault_seed ^ episode.wrapping_mul(splitmix::GAMMA).rotate_left(17)
}

#[cfg(test)]
mod tests {
    use std::collections::HashSet;

    use super::*;

    #[test]
    fn training_and_evaluation_seeds_never_overlap() {
        for run in [0, 1, 2, 3, 41, 59, u64::MAX] {
            let train: HashSet<u64> = (0..20_000).map(|i| train_episode_seed(run, i)).collect();
            let eval: HashSet<u64> = (0..20_000).map(|i| eval_episode_seed(run, i)).collect();
            assert_eq!(train.len(), 20_000, "training seeds repeat for run {run}");
            assert_eq!(eval.len(), 20_000, "evaluation seeds repeat for run {run}");
            assert!(train.is_disjoint(&eval), "run {run}: a seed is both");
        }
    }

    #[test]
    fn episode_seeds_of_recorded_runs_do_not_change() {
        // Values of the first release (an independent Python evaluation of the same
        // SplitMix64 finaliser): a change here silently changes every recorded run.
        assert_eq!(episode_seed(1, 0), 0x01D6_0447_FEA3_5413);
        assert_eq!(episode_seed(1, 1), 0x6078_BF18_0FF8_632F);
        assert_eq!(episode_seed(7, 3), 0xF175_5CBA_1933_645E);
    }

    #[test]
    fn streams_of_one_seed_differ() {
        let all = [
            Stream::A3cWorker,
            Stream::Sensor,
            Stream::Dynamics,
            Stream::Knock,
        ];
        let seeds: HashSet<u64> = all.iter().map(|s| s.of(7)).collect();
        assert_eq!(seeds.len(), all.len());
        assert!(!seeds.contains(&7));
    }

    #[test]
    fn harness_seeds_are_a_prefix_stable_sequence() {
        let long = harness_episode_seeds(9, 10);
        assert_eq!(harness_episode_seeds(9, 4), long[..4]);
        assert_ne!(harness_episode_seeds(10, 4), long[..4]);
    }

    #[test]
    fn a_harness_run_runs_the_evaluation_episodes_of_a_trainer_run_with_its_seed() {
        let harness = harness_episode_seeds(5, 6);
        let trainer: Vec<u64> = (0..6).map(|i| eval_episode_seed(5, i)).collect();
        assert_eq!(harness, trainer);
        assert!(
            harness
                .iter()
                .all(|s| (0..100).all(|i| train_episode_seed(5, i) != *s))
        );
    }
}
