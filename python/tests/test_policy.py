"""subsume.Policy against policy-core, on the repository's real test blobs."""

from __future__ import annotations

import struct
import zlib

import gymnasium
import numpy as np
import pytest

import subsume
from conftest import bits32, bits64, blob, from_bits32

BLOBS = ["deployed-int8.blob", "deployed-f32.blob", "end_to_end-int8.blob", "end_to_end-f32.blob", "behaviours-int8.blob"]


def episode_inputs(n_episodes: int = 2) -> np.ndarray:
    """Policy inputs of real states: seeded episodes under random actions, plus noise."""
    env = gymnasium.make("subsume/FetchPickAndPlaceRotated-v0")
    rng = np.random.default_rng(0)
    inputs = []
    for ep in range(n_episodes):
        obs, _ = env.reset(seed=100 + ep)
        inputs.append(subsume.policy_input(obs))
        for _ in range(30):
            obs, *_ = env.step(rng.uniform(-1, 1, 5))
            inputs.append(subsume.policy_input(obs))
    x = np.array(inputs, dtype=np.float32)
    noisy = x + rng.normal(0, 0.5, x.shape).astype(np.float32)
    return np.concatenate([x, noisy])


@pytest.mark.parametrize("name", BLOBS)
def test_outputs_equal_policy_core_bit_for_bit(name, reference):
    inputs = episode_inputs()
    resets = [0, 31, 62]
    ref = reference(
        {"mode": "policy", "blob": str(blob(name)), "inputs": [bits32(x) for x in inputs], "resets": resets}
    )
    policy = subsume.Policy.from_blob(blob(name))
    assert (policy.kind, policy.precision) == (ref["kind"], ref["precision"])
    for i, (x, out) in enumerate(zip(inputs, ref["outputs"])):
        if i in resets:
            policy.reset()
        assert "error" not in out, out
        step = policy.step(x)
        assert bits32(step.action) == out["action"], f"{name} step {i}: {step.action} vs {from_bits32(out['action'])}"
        assert bits32(step.probabilities) == out["probabilities"], f"{name} step {i}"
        assert step.behaviour == out["behaviour"]
        assert (None if step.value is None else bits32(np.float32(step.value))[0]) == out["value"]
        assert np.all(np.abs(step.action) <= 1.0)
    if policy.kind == "deployed":
        assert {o["behaviour"] for o in ref["outputs"]} <= {"approach", "grasp", "retract"}


def test_from_bytes_equals_from_path_and_int8_differs_from_f32():
    x = episode_inputs(1)[:10]
    by_path = subsume.Policy.from_blob(blob("deployed-int8.blob"))
    by_bytes = subsume.Policy.from_blob(blob("deployed-int8.blob").read_bytes())
    by_str = subsume.Policy.from_blob(str(blob("deployed-int8.blob")))
    f32 = subsume.Policy.from_blob(bytearray(blob("deployed-f32.blob").read_bytes()))
    assert by_path.crc == by_bytes.crc == by_str.crc != f32.crc
    assert by_path.heads == ["approach", "grasp", "retract"]
    diff = 0.0
    for row in x:
        a, b, c = by_path.act(row), by_bytes.act(row), f32.act(row)
        assert bits32(a) == bits32(b)
        diff = max(diff, float(np.max(np.abs(a - c))))
    assert 0 < diff < 0.5, "int8 is close to, not equal to, f32"


@pytest.mark.parametrize("env_id, seed", [("subsume/FetchPickAndPlaceRotated-v0", 21), ("subsume/FetchPickAndPlace-v0", 4)])
def test_closed_loop_episode_equals_the_rust_evaluation_loop(env_id, seed, reference):
    spec = subsume.ENV_IDS[env_id]
    ref = reference({"mode": "closed_loop", **spec, "seed": seed, "blob": str(blob("deployed-int8.blob"))})
    assert ref["refused_steps"] == 0 and ref["episode_steps"] == 50
    env = gymnasium.make(env_id)
    policy = subsume.Policy.from_blob(blob("deployed-int8.blob"))
    obs, _ = env.reset(seed=seed)
    policy.reset()
    truncated, t, first_success = False, 0, None
    while not truncated:
        line = ref["steps"][t]
        x = subsume.policy_input(obs)
        assert bits32(x) == line["input"], f"step {t}: policy input"
        step = policy.step(x)
        assert bits32(step.action) == line["policy_action"], f"step {t}"
        assert step.behaviour == line["behaviour"]
        obs, reward, _, truncated, info = env.step(subsume.task_action(spec["task"], step.action))
        t += 1
        assert bits64(obs["observation"]) == line["observation"]["observation"], f"step {t}"
        assert bits64(reward) == [line["reward"]]
        if info["is_success"] and first_success is None:
            first_success = t
    assert t == len(ref["steps"]) == 50
    assert bool(info["is_success"]) == ref["success"]
    assert first_success == ref["first_success_step"]


def test_non_finite_observation_raises_value_error_and_keeps_the_state():
    x = episode_inputs(1)[:3]
    a = subsume.Policy.from_blob(blob("deployed-int8.blob"))
    b = subsume.Policy.from_blob(blob("deployed-int8.blob"))
    a.step(x[0])
    b.step(x[0])
    bad = x[1].copy()
    bad[7] = np.nan
    with pytest.raises(ValueError, match="input component 7 is not finite"):
        a.step(bad)
    bad[7] = np.inf
    with pytest.raises(ValueError, match="not finite"):
        a.act(bad)
    assert bits32(a.step(x[1]).action) == bits32(b.step(x[1]).action)
    with pytest.raises(ValueError, match="28"):
        a.step(np.zeros(25, dtype=np.float32))
    assert a.safe_action().shape == (5,)


def test_heads_and_missing_heads():
    x = episode_inputs(1)[0]
    deployed = subsume.Policy.from_blob(blob("deployed-f32.blob"))
    assert deployed.head_action("grasp", x).shape == (5,)
    with pytest.raises(RuntimeError, match="no end_to_end head"):
        deployed.head_action("end_to_end", x)
    with pytest.raises(ValueError, match="unknown head"):
        deployed.head_action("lift", x)
    e2e = subsume.Policy.from_blob(blob("end_to_end-f32.blob"))
    assert e2e.heads == ["end_to_end"] and e2e.step(x).behaviour is None


def with_crc(body: bytes) -> bytes:
    return body + struct.pack("<I", zlib.crc32(body))


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda b: with_crc(b[:100]), "blob is truncated"),
        (lambda b: b[:100], "CRC mismatch"),
        (lambda b: b[:3], "blob is truncated"),
        (lambda b: b"", "blob is truncated"),
        (lambda b: b"XXXX" + b[4:], "bad magic"),
        (lambda b: b[:500] + bytes([b[500] ^ 0x40]) + b[501:], "CRC mismatch: stored 0x"),
        (lambda b: with_crc(b[:4] + bytes([2]) + b[5:-4]), "unsupported format version 2 (this decoder reads 1)"),
        (lambda b: with_crc(b[:-4] + b"\0\0\0\0"), "data follows the last tensor"),
    ],
    ids=["truncated", "cut", "tiny", "empty", "magic", "corrupted", "version", "trailing"],
)
def test_bad_blobs_raise_blob_error_naming_the_problem(mutate, message):
    good = blob("deployed-int8.blob").read_bytes()
    assert good[4] == 1, "version 1 is one varint byte after the magic"
    assert zlib.crc32(good[:-4]) == struct.unpack("<I", good[-4:])[0], "the blob CRC is CRC-32 (IEEE)"
    with pytest.raises(subsume.BlobError) as caught:
        subsume.Policy.from_blob(mutate(good))
    assert message in str(caught.value)
    assert isinstance(caught.value, ValueError)
    assert "BlobError" not in str(caught.value), "the message is the Display text, not Debug"


def test_unreadable_sources_raise_os_and_type_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.blob"):
        subsume.Policy.from_blob(tmp_path / "missing.blob")
    with pytest.raises(TypeError, match="path"):
        subsume.Policy.from_blob(42)
    junk = tmp_path / "junk.blob"
    junk.write_bytes(b"\x00" * 64)
    with pytest.raises(subsume.BlobError, match="bad magic"):
        subsume.Policy.from_blob(junk)


def test_a_behaviours_only_model_runs_the_behaviour_it_is_given(reference):
    x = episode_inputs(1)[:4]
    policy = subsume.Policy.from_blob(blob("behaviours-int8.blob"))
    assert policy.kind == "behaviours" and policy.behaviour == "approach"
    for name in ["grasp", "retract", "approach"]:
        policy.behaviour = name
        step = policy.step(x[0])
        assert step.behaviour == name
        assert bits32(step.action) == bits32(policy.head_action(name, x[0]))
        assert step.probabilities.tolist() == [float(b == name) for b in ["approach", "grasp", "retract"]]
    with pytest.raises(ValueError, match="unknown behaviour `lift`"):
        policy.behaviour = "lift"
