"""The gymnasium environment over sim-harness's ``FetchEnv`` and its registration."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from subsume import _native

#: Registered ids and the (task, object) each runs.
ENV_IDS = {
    "subsume/FetchPickAndPlaceRotated-v0": {"task": "rotated", "object": "cube"},
    "subsume/FetchPickAndPlaceRotatedBar-v0": {"task": "rotated", "object": "bar"},
    "subsume/FetchPickAndPlace-v0": {"task": "gym-v4", "object": "cube"},
}


def register_envs() -> None:
    """Registers :data:`ENV_IDS` with gymnasium (50-step time limit); idempotent."""
    for env_id, kwargs in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point="subsume.envs:FetchPickAndPlaceEnv",
                max_episode_steps=_native.MAX_EPISODE_STEPS,
                kwargs=dict(kwargs),
            )


def goal_spaces() -> spaces.Dict:
    """The goal-conditioned observation space (all ``float64``)."""

    def box(n: int) -> spaces.Box:
        return spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float64)

    return spaces.Dict(
        {
            "observation": box(_native.OBS_LEN),
            "achieved_goal": box(_native.GOAL_LEN),
            "desired_goal": box(_native.GOAL_LEN),
        }
    )


def _obs(o: np.ndarray, a: np.ndarray, d: np.ndarray) -> dict[str, np.ndarray]:
    return {"observation": o, "achieved_goal": a, "desired_goal": d}


def policy_input(observation: Any, desired_goal: Any = None) -> np.ndarray:
    """The policy's 28-float input (``float32``) from an observation dict, or from the
    observation and desired goal arrays (sim-harness's ``layout::policy_input``)."""
    if desired_goal is None:
        desired_goal = observation["desired_goal"]
        observation = observation["observation"]
    return _native.policy_input(observation, desired_goal)


def task_action(task: str, action: Any) -> np.ndarray:
    """The policy's five-component action as ``task`` (``rotated`` or ``gym-v4``) takes it."""
    return _native.task_action(task, action)


def compute_reward(achieved_goal: Any, desired_goal: Any, reward_type: str = "sparse"):
    """The reward of each goal pair over any leading batch shape (``float64``)."""
    a = np.asarray(achieved_goal, dtype=np.float64)
    d = np.asarray(desired_goal, dtype=np.float64)
    shape = np.broadcast_shapes(a.shape, d.shape)
    if len(shape) == 0 or shape[-1] != _native.GOAL_LEN:
        raise ValueError(f"goals must have a last dimension of {_native.GOAL_LEN}, got shape {shape}")
    flat = lambda x: np.ascontiguousarray(np.broadcast_to(x, shape).reshape(-1, _native.GOAL_LEN))
    r = _native.compute_reward(flat(a), flat(d), reward_type).reshape(shape[:-1])
    return r if r.ndim else r[()]


_SCENARIO_KEYS = {"object_xy", "goal", "object_yaw"}


def _scenario(options: dict | None):
    """``reset``'s options as ``Env.reset_to`` arguments, or ``None`` without a scenario."""
    if not options:
        return None
    unknown = set(options) - _SCENARIO_KEYS
    if unknown or not {"object_xy", "goal"} <= set(options):
        raise ValueError(
            f"reset options must be a scenario: object_xy and goal, optionally object_yaw "
            f"(got {sorted(options)})"
        )
    return options["object_xy"], options["goal"], float(options.get("object_yaw", 0.0))


class FetchPickAndPlaceEnv(gymnasium.Env):
    """sim-harness's Fetch pick-and-place environment with gymnasium's goal-env API.

    ``reset(seed=s)`` is ``FetchEnv::reset_seeded(s)``: the same seed gives the same
    episode as the Rust environment, bit for bit. ``reset()`` without a seed continues the
    environment's generator (the first one is seeded from ``np_random``).
    ``options={"object_xy": [x, y], "goal": [x, y, z], "object_yaw": θ}`` resets to a
    scenario's initial conditions instead.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(
        self,
        task: str = "rotated",
        object: str = "cube",
        reward_type: str = "sparse",
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r}: only 'rgb_array' is supported")
        self._env = _native.Env(task, object, reward_type)
        self.task = self._env.task
        self.object = self._env.object
        self.reward_type = self._env.reward_type
        self.distance_threshold = _native.DISTANCE_THRESHOLD
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self._env.action_len,), dtype=np.float32)
        self.observation_space = goal_spaces()
        self.render_mode = render_mode
        self.width, self.height = width, height
        self._renderer = None
        self._seeded = False

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        scenario = _scenario(options)
        if seed is not None:
            obs = self._env.reset(int(seed))
        elif not self._seeded:
            obs = self._env.reset(int(self.np_random.integers(0, 2**63)))
        elif scenario is None:
            obs = self._env.reset()
        self._seeded = True
        if scenario is not None:
            obs = self._env.reset_to(*scenario)
        return _obs(*obs), {}

    def step(self, action):
        o, a, d, reward, success, truncated, fault = self._env.step(np.asarray(action, dtype=np.float64))
        info: dict[str, Any] = {"is_success": float(success)}
        if fault is not None:
            info["sim_fault"] = fault
        return _obs(o, a, d), float(reward), False, bool(truncated), info

    def compute_reward(self, achieved_goal, desired_goal, info=None):
        """Vectorised over leading batch dimensions, as hindsight relabelling needs."""
        return compute_reward(achieved_goal, desired_goal, self.reward_type)

    def compute_terminated(self, achieved_goal, desired_goal, info=None):
        """Fetch episodes never terminate (only the time limit ends them)."""
        shape = np.broadcast_shapes(np.shape(achieved_goal), np.shape(desired_goal))[:-1]
        return np.zeros(shape, dtype=bool) if shape else False

    def compute_truncated(self, achieved_goal, desired_goal, info=None):
        """Truncation comes from the time limit, not from the goals."""
        return self.compute_terminated(achieved_goal, desired_goal, info)

    def policy_input(self) -> np.ndarray:
        """The policy's 28-float input of the current state."""
        o, _, d = self._env.observe()
        return _native.policy_input(o, d)

    def render(self):
        """An RGB frame, ``(height, width, 3)`` ``uint8`` (``render_mode="rgb_array"``).

        Raises :class:`subsume.RenderUnavailableError` when offscreen rendering (EGL and a
        Mesa driver) cannot be used here.
        """
        if self.render_mode is None:
            gymnasium.logger.warn(
                "render() was called without a render mode; make the environment with "
                "render_mode='rgb_array'"
            )
            return None
        if self._renderer is None:
            self._renderer = _native.Renderer(self._env, self.width, self.height)
        return self._renderer.render(self._env)

    def close(self):
        self._renderer = None
