"""The gymnasium environments against sim-harness's Rust FetchEnv."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import subsume
from conftest import assert_obs_bits, bits64

IDS = list(subsume.ENV_IDS)


def random_actions(width: int, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    # Components beyond [-1, 1] exercise the environment's own clamping.
    return rng.uniform(-1.3, 1.3, size=(n, width))


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("seed", [0, 7, 2**40 + 3])
def test_trajectory_equals_rust_env_bit_for_bit(env_id, seed, reference):
    spec = subsume.ENV_IDS[env_id]
    env = gymnasium.make(env_id)
    width = env.action_space.shape[0]
    actions = random_actions(width, 60, seed)
    ref = reference({"mode": "episode", **spec, "seed": seed, "actions": [bits64(a) for a in actions]})
    steps = ref["steps"]
    assert len(steps) == 51, "the Rust episode lasts 50 steps"

    obs, info = env.reset(seed=seed)
    assert_obs_bits(obs, steps[0], f"{env_id} seed {seed} reset")
    for t, action in enumerate(actions[:50], start=1):
        obs, reward, terminated, truncated, info = env.step(action)
        line = steps[t]
        assert_obs_bits(obs, line, f"{env_id} seed {seed} step {t}")
        assert bits64(reward) == [line["reward"]], f"step {t}: reward"
        assert bool(info["is_success"]) == line["is_success"]
        assert not terminated
        assert truncated == line["truncated"] == (t == 50)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_spaces_and_time_limit(env_id):
    env = gymnasium.make(env_id)
    width = 4 if subsume.ENV_IDS[env_id]["task"] == "gym-v4" else 5
    assert env.action_space.shape == (width,)
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    assert env.observation_space["observation"].shape == (25,)
    assert env.observation_space["achieved_goal"].shape == (3,)
    assert env.observation_space["desired_goal"].shape == (3,)
    assert env.spec.max_episode_steps == 50
    obs, _ = env.reset(seed=1)
    for key, space in env.observation_space.spaces.items():
        assert obs[key].dtype == np.float64 and space.contains(obs[key]), key
    steps = 0
    truncated = False
    while not truncated:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert not terminated
        steps += 1
    assert steps == 50


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env_passes(env_id):
    env = gymnasium.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)


def test_same_seed_same_episode_and_unseeded_resets_continue_the_stream():
    env = gymnasium.make(IDS[0])
    a, _ = env.reset(seed=11)
    b, _ = env.reset()
    c, _ = env.reset(seed=11)
    d, _ = env.reset()
    assert bits64(a["observation"]) == bits64(c["observation"])
    assert bits64(b["observation"]) == bits64(d["observation"])
    assert bits64(a["desired_goal"]) != bits64(b["desired_goal"])
    e, _ = env.reset(seed=12)
    assert bits64(e["desired_goal"]) != bits64(a["desired_goal"])


def test_unseeded_first_resets_differ_between_envs():
    goals = {tuple(gymnasium.make(IDS[0]).reset()[0]["desired_goal"]) for _ in range(3)}
    assert len(goals) > 1


def test_compute_reward_on_batches_matches_the_steps():
    env = gymnasium.make(IDS[0])
    obs, _ = env.reset(seed=3)
    achieved, desired, rewards = [], [], []
    for action in random_actions(5, 20, 3):
        obs, r, *_ = env.step(action)
        achieved.append(obs["achieved_goal"])
        desired.append(obs["desired_goal"])
        rewards.append(r)
    achieved, desired = np.array(achieved), np.array(desired)
    batch = env.unwrapped.compute_reward(achieved, desired, {})
    assert batch.shape == (20,) and batch.dtype == np.float64
    assert bits64(batch) == bits64(rewards)
    # Hindsight relabelling: the achieved goal as the goal is a success.
    assert np.all(env.unwrapped.compute_reward(achieved, achieved, {}) == 0.0)
    # Any leading shape, and broadcasting one goal over a batch.
    grid = env.unwrapped.compute_reward(achieved.reshape(4, 5, 3), desired.reshape(4, 5, 3), {})
    assert grid.shape == (4, 5)
    assert bits64(grid.ravel()) == bits64(batch)
    g = np.array([1.3, 0.75, 0.45])
    near = g + np.array([[0.049, 0, 0], [0.051, 0, 0], [0, 0, 0.0], [0.0, 0.03, 0.04]])
    assert env.unwrapped.compute_reward(near, g, {}).tolist() == [0.0, -1.0, 0.0, 0.0]
    single = env.unwrapped.compute_reward(near[1], g, {})
    assert single == -1.0 and np.ndim(single) == 0
    assert env.unwrapped.compute_terminated(near, g, {}).tolist() == [False] * 4
    assert env.unwrapped.compute_truncated(near, g, {}).tolist() == [False] * 4
    with pytest.raises(ValueError, match="last dimension"):
        env.unwrapped.compute_reward(np.zeros((2, 2)), np.zeros((2, 2)), {})


def test_dense_reward_is_minus_the_distance():
    env = gymnasium.make(IDS[0], reward_type="dense")
    obs, _ = env.reset(seed=5)
    obs, r, *_ = env.step(np.zeros(5))
    d = np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"])
    assert r == pytest.approx(-d, rel=1e-12)
    assert env.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], {}) == r


def test_reset_to_a_scenario():
    env = gymnasium.make(IDS[0]).unwrapped
    obs, _ = env.reset(options={"object_xy": [1.30, 0.80], "goal": [1.25, 0.70, 0.6], "object_yaw": 0.5})
    assert obs["desired_goal"].tolist() == [1.25, 0.70, 0.6]
    assert obs["achieved_goal"][:2] == pytest.approx([1.30, 0.80], abs=1e-9)
    with pytest.raises(ValueError, match="off the table"):
        env.reset(options={"object_xy": [3.0, 0.8], "goal": [1.25, 0.7, 0.6]})
    with pytest.raises(ValueError, match="must be a scenario"):
        env.reset(options={"object_xy": [1.3, 0.8]})
    with pytest.raises(ValueError, match="must be a scenario"):
        env.reset(options={"object_xy": [1.3, 0.8], "goal": [1.25, 0.7, 0.6], "yaw": 1})
    # A seed with a scenario seeds the stream the next unseeded reset continues.
    env.reset(seed=8, options={"object_xy": [1.30, 0.80], "goal": [1.25, 0.70, 0.6]})
    after, _ = env.reset()
    other = gymnasium.make(IDS[0]).unwrapped
    other.reset(seed=8)
    expected, _ = other.reset()
    assert bits64(after["observation"]) == bits64(expected["observation"])


def test_bad_actions_and_stepping_a_finished_episode_raise():
    env = gymnasium.make(IDS[2]).unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="takes 4"):
        env.step(np.zeros(5))
    with pytest.raises(ValueError, match="not finite"):
        env.step(np.array([0.0, np.nan, 0.0, 0.0]))
    for _ in range(50):
        env.step(np.zeros(4))
    with pytest.raises(subsume.SimulationError, match="episode is over"):
        env.step(np.zeros(4))
    with pytest.raises(ValueError, match="unknown task"):
        subsume.FetchPickAndPlaceEnv(task="gym-v5")
    with pytest.raises(ValueError, match="unknown object"):
        subsume.FetchPickAndPlaceEnv(object="sphere")


def test_policy_input_is_observation_then_goal_in_float32():
    env = gymnasium.make(IDS[0])
    obs, _ = env.reset(seed=2)
    x = subsume.policy_input(obs)
    assert x.dtype == np.float32 and x.shape == (28,)
    assert x.tolist() == np.concatenate([obs["observation"], obs["desired_goal"]]).astype(np.float32).tolist()
    assert subsume.policy_input(obs).tolist() == env.unwrapped.policy_input().tolist()
    assert subsume.task_action("gym-v4", [0.1, 0.2, 0.3, 0.4, 0.5]).tolist() == [0.1, 0.2, 0.3, 0.5]
    assert subsume.task_action("rotated", [0.1, 0.2, 0.3, 0.4, 0.5]).tolist() == [0.1, 0.2, 0.3, 0.4, 0.5]


def test_missing_fetch_model_is_a_simulation_error_not_a_crash(tmp_path):
    import os
    import subprocess
    import sys

    code = (
        "import subsume\n"
        "try:\n"
        "    subsume.FetchPickAndPlaceEnv()\n"
        "except subsume.SimulationError as e:\n"
        "    print('REFUSED', e)\n"
    )
    env = dict(os.environ, SUBSUME_ASSETS_DIR=str(tmp_path / "nowhere"))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("REFUSED the Fetch model was not found in"), done.stdout
    assert "nowhere" in done.stdout


def test_episode_seeds_are_sim_harness_seeds():
    # The values sim-harness's own test pins (seeds.rs): recorded runs depend on them.
    assert subsume.seeds.episode_seed(1, 0) == 0x01D6_0447_FEA3_5413
    assert subsume.seeds.episode_seed(1, 1) == 0x6078_BF18_0FF8_632F
    assert subsume.seeds.episode_seed(7, 3) == 0xF175_5CBA_1933_645E
    assert subsume.seeds.train_episode_seed(1, 0) == subsume.seeds.episode_seed(1, 0)
    assert subsume.seeds.eval_episode_seed(1, 0) == subsume.seeds.episode_seed(1, 1)
    long = subsume.seeds.harness_episode_seeds(9, 10)
    assert len(set(long)) == 10 and subsume.seeds.harness_episode_seeds(9, 4) == long[:4]
    env = gymnasium.make(IDS[0])
    a, _ = env.reset(seed=subsume.seeds.eval_episode_seed(3, 5))
    b, _ = env.reset(seed=subsume.seeds.eval_episode_seed(3, 5))
    assert bits64(a["desired_goal"]) == bits64(b["desired_goal"])
