"""Record reference trajectories of gymnasium-robotics FetchPickAndPlace-v4 on MuJoCo 3.17.0.

The Rust `gym-v4` task is compared against these files step by step
(sim-harness/tests/gym_v4_reference.rs). Regenerate with:

    python3 -m venv /tmp/ref && /tmp/ref/bin/pip install mujoco==3.17.0 gymnasium-robotics==1.4.2
    /tmp/ref/bin/python tools/reference/gym_v4_reference.py sim-harness/tests/data/gym_v4

Compatibility shim: on MuJoCo 3.17.0's Python enums, gymnasium-robotics 1.4.2's
`assert joint_type in (mjJNT_HINGE, mjJNT_SLIDE)` fails for numpy integers, so the joint
accessors are re-declared here with integer comparisons. Nothing else is changed.
"""

import json
import sys
from pathlib import Path

import gymnasium as gym
import gymnasium_robotics
import mujoco
import numpy as np
from gymnasium_robotics.utils import mujoco_utils

JOINT_DIMS = {int(mujoco.mjtJoint.mjJNT_FREE): (7, 6), int(mujoco.mjtJoint.mjJNT_BALL): (4, 3)}


def _span(model, name, vel):
    joint_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
    assert joint_id != -1, name
    nq, nv = JOINT_DIMS.get(int(model.jnt_type[joint_id]), (1, 1))
    start = (model.jnt_dofadr if vel else model.jnt_qposadr)[joint_id]
    return start, start + (nv if vel else nq)


def set_joint_qpos(model, data, name, value):
    a, b = _span(model, name, False)
    data.qpos[a:b] = np.array(value)


def get_joint_qpos(model, data, name):
    a, b = _span(model, name, False)
    return data.qpos[a:b].copy()


def get_joint_qvel(model, data, name):
    a, b = _span(model, name, True)
    return data.qvel[a:b].copy()


mujoco_utils.set_joint_qpos = set_joint_qpos
mujoco_utils.get_joint_qpos = get_joint_qpos
mujoco_utils.get_joint_qvel = get_joint_qvel


def scripted_pick(obs, rng):
    """A pick-and-place script (the same phases as trainer/src/expert.rs) so the reference
    covers finger-block contact, lifting and carrying, plus a little action noise."""
    o = obs["observation"]
    rel, obj, width = o[6:9], o[3:6], o[9] + o[10]
    goal = obs["desired_goal"]
    holding = np.linalg.norm(rel[:2]) < 0.02 and abs(rel[2]) < 0.03 and width < 0.058
    aligned = np.linalg.norm(rel[:2]) < 0.012 and -rel[2] < 0.06
    if holding and obj[2] > 0.455:
        delta, grip = goal - obj, -1.0
    elif holding:
        delta, grip = np.array([rel[0], rel[1], 0.475 - obj[2]]), -1.0
    elif aligned:
        delta, grip = rel, (1.0 if -rel[2] > 0.008 else -1.0)
    else:
        delta, grip = rel + np.array([0.0, 0.0, 0.04]), 1.0
    a = np.append(np.clip(delta * 12.0, -1.0, 1.0), grip)
    return a + rng.normal(0, 0.02, 4)


def main(out_dir):
    gym.register_envs(gymnasium_robotics)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for k, policy in enumerate(["random", "scripted", "scripted"]):
        env = gym.make("FetchPickAndPlace-v4")
        obs, _ = env.reset(seed=100 + k)
        u = env.unwrapped
        rng = np.random.default_rng(k)
        object_xy = get_joint_qpos(u.model, u.data, "object0:joint")[:2]
        lines = [
            {
                "observation": obs["observation"].tolist(),
                "achieved_goal": obs["achieved_goal"].tolist(),
                "desired_goal": obs["desired_goal"].tolist(),
            }
        ]
        actions = []
        for t in range(50):
            if policy == "random":
                action = rng.uniform(-1.2, 1.2, 4)
            else:
                action = scripted_pick(obs, rng)
            actions.append(action.tolist())
            obs, reward, _, _, info = env.step(action)
            lines.append(
                {
                    "t": t + 1,
                    "observation": obs["observation"].tolist(),
                    "achieved_goal": obs["achieved_goal"].tolist(),
                    "desired_goal": obs["desired_goal"].tolist(),
                    "reward": float(reward),
                    "is_success": bool(info["is_success"]),
                }
            )
        scenario = {
            "object_xy": object_xy.tolist(),
            "goal": u.goal.tolist(),
            "actions": actions,
        }
        (out / f"scenario_{k}.json").write_text(json.dumps(scenario, indent=1) + "\n")
        with open(out / f"reference_{k}.jsonl", "w") as f:
            for line in lines:
                f.write(json.dumps(line) + "\n")
        print(k, policy, "final success", lines[-1]["is_success"])


if __name__ == "__main__":
    main(sys.argv[1])
