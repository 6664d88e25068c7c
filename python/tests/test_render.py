"""render(): an RGB frame from sim-harness's offscreen renderer, or a clear exception."""

from __future__ import annotations

import os
import subprocess
import sys

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import subsume


def frame_or_skip(env):
    try:
        return env.render()
    except subsume.RenderUnavailableError as e:
        pytest.skip(f"offscreen rendering is unavailable here: {e}")


def test_rgb_array_frames_show_the_episode():
    env = gymnasium.make("subsume/FetchPickAndPlaceRotated-v0", render_mode="rgb_array", width=160, height=120)
    env.reset(seed=0)
    first = frame_or_skip(env)
    assert first.shape == (120, 160, 3) and first.dtype == np.uint8
    assert len(np.unique(first.reshape(-1, 3), axis=0)) > 10, "a blank frame"
    for _ in range(10):
        env.step(np.array([1.0, 0.0, 1.0, 0.0, 1.0]))
    moved = env.render()
    assert np.mean(first != moved) > 0.001, "the frame does not follow the state"
    again = env.render()
    assert np.array_equal(moved, again), "rendering changes nothing"
    check_env(env.unwrapped)
    env.close()


def test_render_without_a_render_mode_returns_none():
    env = gymnasium.make("subsume/FetchPickAndPlace-v0").unwrapped
    env.reset(seed=0)
    assert env.render() is None
    with pytest.raises(ValueError, match="rgb_array"):
        subsume.FetchPickAndPlaceEnv(render_mode="human")


def test_oversized_frames_are_refused():
    env = subsume.FetchPickAndPlaceEnv(render_mode="rgb_array", width=4000, height=10)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="frame size 4000x10"):
        env.render()


def test_missing_egl_raises_render_unavailable_error_not_a_crash():
    # With no EGL vendor library, the probe (a forked child) fails; the interpreter lives.
    code = (
        "import subsume\n"
        "env = subsume.FetchPickAndPlaceEnv(render_mode='rgb_array', width=64, height=48)\n"
        "env.reset(seed=0)\n"
        "try:\n"
        "    env.render()\n"
        "    print('RENDERED')\n"
        "except subsume.RenderUnavailableError as e:\n"
        "    print('UNAVAILABLE', str(e).splitlines()[0])\n"
    )
    env = dict(os.environ, __EGL_VENDOR_LIBRARY_FILENAMES="/nonexistent/egl_vendor.json", EGL_PLATFORM="surfaceless")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("UNAVAILABLE offscreen rendering is unavailable"), done.stdout
