"""subsume: Fetch pick-and-place environments and the policy-blob runtime.

The environments are sim-harness's MuJoCo ``FetchEnv`` and the runtime is policy-core's
``Policy``, both in Rust (``subsume._native``); this package adds the gymnasium
conventions. Importing it registers three environments with gymnasium:

- ``subsume/FetchPickAndPlaceRotated-v0``: the rotated task (block yaw over the full
  circle, 5-dim action with a gripper yaw rate), cube;
- ``subsume/FetchPickAndPlaceRotatedBar-v0``: the rotated task with the bar;
- ``subsume/FetchPickAndPlace-v0``: gymnasium-robotics FetchPickAndPlace-v4 (25-dim
  observation, 4-dim action), cube.
"""

from subsume._native import (
    DISTANCE_THRESHOLD,
    MAX_EPISODE_STEPS,
    BlobError,
    Policy,
    PolicyStep,
    RenderUnavailableError,
    SimulationError,
)
from subsume import seeds
from subsume.envs import ENV_IDS, FetchPickAndPlaceEnv, policy_input, register_envs, task_action
from subsume.vector import VectorEnv

__all__ = [
    "BlobError",
    "DISTANCE_THRESHOLD",
    "ENV_IDS",
    "FetchPickAndPlaceEnv",
    "MAX_EPISODE_STEPS",
    "Policy",
    "PolicyStep",
    "RenderUnavailableError",
    "SimulationError",
    "VectorEnv",
    "policy_input",
    "register_envs",
    "seeds",
    "task_action",
]

register_envs()
