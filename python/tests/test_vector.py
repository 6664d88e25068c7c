"""subsume.VectorEnv against the Rust environment, one reference episode per member."""

from __future__ import annotations

import numpy as np
import pytest

import subsume
from conftest import bits64


@pytest.mark.parametrize("threads", [1, 2])
def test_each_member_equals_its_rust_episode(threads, reference):
    n, seed = 3, 40
    venv = subsume.VectorEnv(n, task="rotated", object="bar", threads=threads)
    assert venv.action_space.shape == (n, 5)
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1, 1, size=(50, n, 5))
    refs = [
        reference(
            {"mode": "episode", "task": "rotated", "object": "bar", "seed": seed + i, "actions": [bits64(a) for a in actions[:, i]]}
        )["steps"]
        for i in range(n)
    ]
    obs, _ = venv.reset(seed=seed)
    for i in range(n):
        assert bits64(obs["observation"][i]) == refs[i][0]["observation"]
    for t in range(50):
        obs, reward, terminated, truncated, info = venv.step(actions[t])
        assert obs["observation"].shape == (n, 25) and obs["desired_goal"].shape == (n, 3)
        for i in range(n):
            line = refs[i][t + 1]
            assert bits64(obs["observation"][i]) == line["observation"], f"env {i} step {t + 1}"
            assert bits64(obs["achieved_goal"][i]) == line["achieved_goal"]
            assert bits64(reward[i]) == [line["reward"]]
            assert bool(info["is_success"][i]) == line["is_success"]
        assert not terminated.any()
        assert truncated.tolist() == [t == 49] * n
    # Next-step autoreset: the step after the last one starts each member's next episode.
    obs, reward, terminated, truncated, info = venv.step(np.zeros((n, 5)))
    assert reward.tolist() == [0.0] * n and not truncated.any()
    assert not info["_is_success"].any()
    fresh = subsume.VectorEnv(n, task="rotated", object="bar")
    fresh.reset(seed=seed)
    for _ in range(50):
        fresh.step(np.zeros((n, 5)))
    again, *_ = fresh.step(np.zeros((n, 5)))
    assert bits64(obs["observation"]) == bits64(again["observation"])


def test_seed_lists_and_shape_errors():
    venv = subsume.VectorEnv(2, task="gym-v4")
    a, _ = venv.reset(seed=[5, 9])
    single = subsume.FetchPickAndPlaceEnv(task="gym-v4")
    assert bits64(a["observation"][1]) == bits64(single.reset(seed=9)[0]["observation"])
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((2, 5)))
    with pytest.raises(ValueError, match="3 seeds for 2"):
        venv.reset(seed=[1, 2, 3])
    rewards = venv.compute_reward(a["achieved_goal"], a["desired_goal"])
    assert rewards.shape == (2,)
    with pytest.raises(ValueError, match="environment 1: action component 2 is not finite"):
        venv.step(np.array([[0.0] * 4, [0.0, 0.0, np.inf, 0.0]]))


def test_a_vector_step_releases_the_gil():
    import threading
    import time

    n = 128
    venv = subsume.VectorEnv(n)
    venv.reset(seed=0)
    actions = np.zeros((n, 5))
    t0 = time.perf_counter()
    venv.step(actions)
    duration = time.perf_counter() - t0
    started, done = threading.Event(), threading.Event()

    def step():
        started.set()
        venv.step(actions)
        done.set()

    worker = threading.Thread(target=step)
    worker.start()
    started.wait()
    # Holding the GIL, the step would keep this thread from waking until it returned.
    time.sleep(duration / 10)
    ran_during_the_step = not done.is_set()
    worker.join()
    assert ran_during_the_step, f"this thread could not run during a {duration * 1e3:.0f} ms step"
