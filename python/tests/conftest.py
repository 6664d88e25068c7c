"""Shared fixtures: the Rust reference binary and the repository's test blobs.

The reference (``python/examples/reference.rs``) runs sim-harness and policy-core
directly, without the binding; ``cargo xtask test`` builds it and names it in
``SUBSUME_REFERENCE``. Without that variable the debug build in the workspace's target
directory is used.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
BLOBS = REPO / "policy-core" / "tests" / "data"


def reference_binary() -> Path:
    named = os.environ.get("SUBSUME_REFERENCE")
    if named:
        return Path(named)
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    return target / "debug" / "examples" / "reference"


@pytest.fixture(scope="session")
def reference():
    """Runs one request through the Rust reference and returns its JSON answer."""
    binary = reference_binary()
    if not binary.is_file():
        pytest.fail(
            f"the Rust reference {binary} is missing: build it with "
            "`cargo build -p subsume-py --example reference` (cargo xtask test does)"
        )

    def run(request: dict) -> dict:
        done = subprocess.run(
            [str(binary)], input=json.dumps(request), capture_output=True, text=True, timeout=300
        )
        assert done.returncode == 0, f"reference failed: {done.stderr}"
        return json.loads(done.stdout)

    return run


def blob(name: str) -> Path:
    path = BLOBS / name
    assert path.is_file(), f"test blob {path} is missing"
    return path


def bits64(x) -> list[int]:
    return np.ascontiguousarray(x, dtype=np.float64).view(np.uint64).ravel().tolist()


def bits32(x) -> list[int]:
    arr = np.ascontiguousarray(x)
    assert arr.dtype == np.float32, f"expected float32, got {arr.dtype}"
    return arr.view(np.uint32).ravel().tolist()


def from_bits32(bits) -> np.ndarray:
    return np.asarray(bits, dtype=np.uint32).view(np.float32)


def assert_obs_bits(obs: dict, line: dict, where: str) -> None:
    for key in ("observation", "achieved_goal", "desired_goal"):
        got = bits64(obs[key])
        assert got == line[key], (
            f"{where}: {key} differs from the Rust environment: "
            f"{obs[key]} vs {np.asarray(line[key], dtype=np.uint64).view(np.float64)}"
        )
