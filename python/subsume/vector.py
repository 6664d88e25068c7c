"""N environments stepped together in Rust, with gymnasium's vector API."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector import VectorEnv as GymVectorEnv
from gymnasium.vector.utils import batch_space

from subsume import _native
from subsume.envs import compute_reward, goal_spaces


class VectorEnv(GymVectorEnv):
    """``num_envs`` sim-harness environments stepped in one Rust call with the GIL
    released (on ``threads`` threads), numpy arrays in and out.

    Autoreset is gymnasium's next-step mode: the step after an environment's episode ends
    resets it (its action ignored, reward 0) and returns the new episode's first
    observation. ``reset(seed=s)`` seeds environment ``i`` with ``s + i`` (a list gives one
    seed per environment); environment ``i`` then matches ``FetchEnv::reset_seeded``.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int,
        task: str = "rotated",
        object: str = "cube",
        reward_type: str = "sparse",
        threads: int = 1,
    ):
        self._native = _native.VectorEnv(num_envs, task, object, reward_type, threads)
        self.num_envs = num_envs
        self.task = self._native.task
        self.object = self._native.object
        self.reward_type = self._native.reward_type
        self.single_action_space = spaces.Box(
            -1.0, 1.0, shape=(self._native.action_len,), dtype=np.float32
        )
        self.single_observation_space = goal_spaces()
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self._seeded = False

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict | None = None):
        n = self.num_envs
        if seed is None:
            if self._seeded:
                seeds: list[Any] = [None] * n
            else:
                state = np.random.SeedSequence().generate_state(n, dtype=np.uint64)
                seeds = [int(s) >> 1 for s in state]
        elif isinstance(seed, (int, np.integer)):
            super().reset(seed=int(seed))
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = [None if s is None else int(s) for s in seed]
            if len(seeds) != n:
                raise ValueError(f"{len(seeds)} seeds for {n} environments")
        o, a, d = self._native.reset(seeds)
        self._seeded = True
        self._autoreset[:] = False
        return {"observation": o, "achieved_goal": a, "desired_goal": d}, {}

    def step(self, actions):
        o, a, d, reward, success, truncated, fault = self._native.step(
            np.asarray(actions, dtype=np.float64), self._autoreset.tolist()
        )
        stepped = ~self._autoreset
        infos = {
            "is_success": success.astype(np.float64),
            "_is_success": stepped,
            "sim_fault": fault,
            "_sim_fault": stepped,
        }
        self._autoreset = truncated.copy()
        terminated = np.zeros(self.num_envs, dtype=bool)
        obs = {"observation": o, "achieved_goal": a, "desired_goal": d}
        return obs, reward, terminated, truncated, infos

    def compute_reward(self, achieved_goal, desired_goal, info=None):
        return compute_reward(achieved_goal, desired_goal, self.reward_type)
