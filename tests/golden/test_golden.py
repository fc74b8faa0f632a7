"""Golden tests: the shipped trackers' MOT rows on a fixed generated sequence and the env's
observations over a fixed seeded episode with each shipped tracker in the loop.

They pin what the shipped files compute, so a refactor of the tracker run time or of the env
cannot change it unnoticed. The reference files live beside this module; after a change that
is meant to alter the output, regenerate them with ``JITGYM_UPDATE_GOLDEN=1 pytest
tests/golden`` and state the change and its cause in the commit and CHANGELOG.md.

The env episode replays a fixed action sequence (recorded from the pursuit policy with the
oracle), so a tracker difference shows in the observations without changing the flight.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from jitgym.tracking.data.synthetic import DatasetSpec, flight
from jitgym.tracking.shipped import SHIPPED_TRACKERS, load_tracker

HERE = Path(__file__).parent
UPDATE = os.environ.get("JITGYM_UPDATE_GOLDEN") == "1"

SEQUENCE = DatasetSpec(
    out=Path("unused"), split="test", sequences=1, frames=60, seed=4242, jitter="high"
)
EPISODE_SCENARIO = "occlusion"
EPISODE_SEED = 7
EPISODE_STEPS = 120


def _sequence_frames() -> list[np.ndarray]:
    return [rgb for _, rgb, *_ in flight(SEQUENCE, 0)]


@pytest.fixture(scope="module")
def sequence_frames() -> list[np.ndarray]:
    return _sequence_frames()


def _mot_rows(name: str, frames: list[np.ndarray]) -> np.ndarray:
    """(N, 7) rows frame, id, x, y, w, h, score of the shipped tracker ``name``."""
    tracker = load_tracker(name, threads=1)
    tracker.reset()
    rows = []
    for t, rgb in enumerate(frames, start=1):
        for tr in tracker.update(rgb):
            rows.append([t, tr.id, *(float(v) for v in tr.box_xywh_px), float(tr.score)])
    return np.array(rows, dtype=np.float64).reshape(-1, 7)


@pytest.mark.parametrize("name", SHIPPED_TRACKERS)
def test_shipped_tracker_mot_rows(name: str, sequence_frames) -> None:
    rows = _mot_rows(name, sequence_frames)
    path = HERE / f"mot_rows_{name}.txt"
    if UPDATE:
        fmt = ["%d", "%d", "%.3f", "%.3f", "%.3f", "%.3f", "%.5f"]
        np.savetxt(path, rows, fmt=fmt, delimiter=",")
    want = np.loadtxt(path, delimiter=",", ndmin=2)
    assert len(want) > 100, "the golden sequence should give the tracker work"
    assert rows.shape == want.shape, f"{name}: {len(rows)} rows, golden {len(want)}"
    np.testing.assert_array_equal(rows[:, :2], want[:, :2], err_msg=f"{name}: frames / ids")
    np.testing.assert_allclose(rows[:, 2:6], want[:, 2:6], atol=2e-3, err_msg=f"{name}: boxes")
    np.testing.assert_allclose(rows[:, 6], want[:, 6], atol=2e-5, err_msg=f"{name}: scores")


def _pursuit_actions() -> np.ndarray:
    import gymnasium as gym

    import jitgym  # noqa: F401
    from jitgym.policies import load_policy

    env = gym.make("jitgym/Follow-v0", scenario=EPISODE_SCENARIO, perception="oracle")
    policy = load_policy("pursuit", env)
    obs, _ = env.reset(seed=EPISODE_SEED)
    policy.reset()
    actions = []
    for _ in range(EPISODE_STEPS):
        a = np.asarray(policy.predict(obs), dtype=np.float32)
        actions.append(a)
        obs, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            break
    env.close()
    return np.array(actions, dtype=np.float32)


def _episode(perception: str, actions: np.ndarray) -> dict[str, np.ndarray]:
    import gymnasium as gym

    import jitgym  # noqa: F401

    env = gym.make(
        "jitgym/Follow-v0",
        scenario=EPISODE_SCENARIO,
        perception=perception,
        perception_kwargs={"threads": 1},
    )
    obs, _ = env.reset(seed=EPISODE_SEED)
    observations, rewards, ends, locks = [obs], [], [], []
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        observations.append(obs)
        rewards.append(reward)
        ends.append([terminated, truncated])
        locks.append(info["target_id_switches"])
        if terminated or truncated:
            break
    env.close()
    return {
        "observations": np.array(observations, dtype=np.float32),
        "rewards": np.array(rewards, dtype=np.float64),
        "ends": np.array(ends, dtype=bool),
        "target_id_switches": np.array(locks, dtype=np.int64),
    }


def test_golden_actions_fly_the_episode() -> None:
    path = HERE / "episode_actions.npy"
    if UPDATE:
        np.save(path, _pursuit_actions())
    actions = np.load(path)
    assert actions.shape == (EPISODE_STEPS, 4)
    assert np.abs(actions).max() > 0.1, "the recorded flight should move"


@pytest.mark.parametrize("name", SHIPPED_TRACKERS)
def test_env_observations_with_shipped_tracker(name: str) -> None:
    actions = np.load(HERE / "episode_actions.npy")
    got = _episode(name, actions)
    path = HERE / f"episode_{name}.npz"
    if UPDATE:
        np.savez_compressed(path, **got)
    want = dict(np.load(path))
    assert want["observations"].shape == got["observations"].shape, name
    np.testing.assert_array_equal(got["ends"], want["ends"], err_msg=f"{name}: episode end")
    np.testing.assert_array_equal(
        got["target_id_switches"], want["target_id_switches"], err_msg=f"{name}: id switches"
    )
    np.testing.assert_allclose(
        got["observations"], want["observations"], atol=1e-5, err_msg=f"{name}: observations"
    )
    np.testing.assert_allclose(
        got["rewards"], want["rewards"], atol=1e-6, err_msg=f"{name}: rewards"
    )
