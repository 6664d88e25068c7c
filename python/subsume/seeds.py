"""sim-harness's episode seeds: the seed that makes ``reset(seed=...)`` the episode a run used.

- ``eval_episode_seed(run_seed, i)``: evaluation episode ``i`` of a trainer run;
- ``train_episode_seed(run_seed, i)``: training episode ``i`` (never an evaluation seed);
- ``harness_episode_seeds(seed, n)``: episodes ``0..n`` of a parity or fault sweep run
  with ``--seed seed`` (the same as ``eval_episode_seed(seed, i)`` for ``i < n``);
- ``episode_seed(seed, index)``: the SplitMix64 mix the first two use.
"""

from subsume._native import episode_seed, eval_episode_seed, harness_episode_seeds, train_episode_seed

__all__ = ["episode_seed", "eval_episode_seed", "harness_episode_seeds", "train_episode_seed"]
