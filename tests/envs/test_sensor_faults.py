"""Sensor faults (FollowConfig camera_drop_prob, lidar_drop_prob, perception_latency_steps):
validation, what a lost frame, a lost scan and the perception latency do, their generator."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import jitgym  # noqa: F401
from jitgym.envs.config import ConfigTypeError, FollowConfig
from jitgym.envs.follow_env import FAULT_SEED_KEY
from jitgym.perception import backends
from jitgym.types import Track

TYPE = ConfigTypeError
ZERO = np.zeros(4, dtype=np.float32)


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"camera_drop_prob": 1.5}, ValueError, r"camera_drop_prob must be a probability in "
         r"\[0, 1\], got 1.5"),
        ({"lidar_drop_prob": -0.1}, ValueError, r"lidar_drop_prob must be a probability in "
         r"\[0, 1\], got -0.1"),
        ({"camera_drop_prob": "0.2"}, TYPE, r"camera_drop_prob must be a finite number, "
         r"got '0.2' \(str\)"),
        ({"lidar_drop_prob": math.nan}, ValueError, "lidar_drop_prob must be finite, got nan"),
        ({"camera_drop_prob": True}, TYPE, "camera_drop_prob must be a finite number"),
        ({"perception_latency_steps": 1.5}, TYPE, r"perception_latency_steps must be an int, "
         r"got 1.5 \(float\)"),
        ({"perception_latency_steps": True}, TYPE, "perception_latency_steps must be an int"),
        ({"perception_latency_steps": -1}, ValueError, r"perception_latency_steps must be an "
         r"int in \[0, 50\] \(control steps\), got -1"),
        ({"perception_latency_steps": 51}, ValueError, r"in \[0, 50\] .*got 51"),
    ],
)  # fmt: skip
def test_fault_fields_are_validated_naming_the_field_and_range(kwargs, error, match):
    with pytest.raises(error, match=match):
        FollowConfig.from_kwargs(**kwargs)
    with pytest.raises(error, match=match):
        gym.make("jitgym/Follow-v1", perception="oracle", **kwargs)


def test_faults_are_off_by_default_and_draw_no_generator():
    cfg = FollowConfig()
    assert (cfg.camera_drop_prob, cfg.lidar_drop_prob, cfg.perception_latency_steps) == (0, 0, 0)
    env = gym.make("jitgym/Follow-v1", perception="oracle", perception_latency_steps=1)
    env.reset(seed=0)
    assert env.unwrapped.sensor_faults.rng is None  # latency alone draws nothing
    env.close()


def _counting(env):
    """Count the backend's update calls of ``env`` (the unwrapped one)."""
    backend = env.unwrapped.backend
    calls = []
    update = backend.update

    def counted(frame):
        calls.append(frame.time_s)
        return update(frame)

    backend.update = counted
    return calls


def _fly(env, steps: int, seed: int = 3):
    """Zero actions for ``steps`` steps; per step (reset included): observation, the tracks the
    lock got (id, box, score), LiDAR point count, whether the camera / LiDAR was lost."""
    u = env.unwrapped
    layout = u.observation_layout
    obs, _ = env.reset(seed=seed)
    rows = []
    for k in range(steps + 1):
        if k:
            obs, *_ = env.step(ZERO)
        sd = u.sensor_data()
        rows.append(
            {
                "obs": obs.copy(),
                "visible": float(obs[layout["box_visible"]][0]),
                "box": obs[layout["box"]].copy(),
                "sectors": obs[layout["lidar_sectors"]].copy(),
                "tracks": [(t.id, tuple(t.box_xywh_px), t.score) for t in sd.tracks],
                "estimate": tuple(sd.estimate.position) + (sd.estimate.initialized,),
                "points": len(sd.lidar.points),
                "camera_lost": u.sensor_faults.camera_lost,
                "lidar_lost": u.sensor_faults.lidar_lost,
                "source": u.fusion.last_source,
            }
        )
    return rows


def test_camera_drop_prob_1_never_steps_the_backend_and_the_box_is_never_visible():
    env = gym.make("jitgym/Follow-v1", perception="oracle", camera_drop_prob=1.0)
    calls = _counting(env)
    rows = _fly(env, 12)
    u = env.unwrapped
    assert calls == [] and u.sensor_faults.camera_drops == 13  # the reset's frame and 12 steps
    assert all(r["visible"] == 0.0 and not r["box"].any() and r["tracks"] == [] for r in rows)
    assert u.lock.locked_id is None and not u.fusion.initialized  # the fusion only predicts
    assert all(r["points"] > 0 for r in rows)  # the LiDAR is not affected
    env.close()


def test_a_lost_frame_skips_the_backend_that_step_only():
    """camera_drop_prob = 0.5: the backend steps on exactly the frames that were not lost;
    the lost steps read "not visible" and deliver no tracks; the same seed loses the same
    frames, drawn from default_rng([sensor seed, FAULT_SEED_KEY])."""
    env = gym.make("jitgym/Follow-v1", perception="oracle", camera_drop_prob=0.5)
    calls = _counting(env)
    rows = _fly(env, 30)
    lost = [r["camera_lost"] for r in rows]
    assert 5 < sum(lost) < 26 and len(calls) == len(rows) - sum(lost)
    assert all(r["visible"] == 0.0 and r["tracks"] == [] for r in rows if r["camera_lost"])
    assert any(r["visible"] == 1.0 for r in rows if not r["camera_lost"])
    # The draws: one uniform per step from the fault generator, seeded beside the sensors'.
    seeds = np.random.default_rng(3).integers(0, 2**31 - 1, size=6)
    want = np.random.default_rng([int(seeds[2]), FAULT_SEED_KEY]).random(len(rows)) < 0.5
    assert lost == want.tolist()
    again = _fly(env, 30)
    assert [r["camera_lost"] for r in again] == lost
    np.testing.assert_array_equal([r["obs"] for r in again], [r["obs"] for r in rows])
    env.close()


class _CameraBackend:
    """A camera backend (it needs the rendered frame) that reports one fixed track."""

    needs_image = True

    def __init__(self) -> None:
        self.frames = 0

    def reset(self, seed: int) -> None:
        self.frames = 0

    def update(self, frame):
        assert frame.rgb is not None
        self.frames += 1
        return [Track(1, np.array([100.0, 50.0, 20.0, 40.0]), 0.9)]


def test_a_camera_backend_is_not_stepped_on_a_lost_frame(monkeypatch):
    backends.backend_names()  # the built-ins first
    monkeypatch.setitem(backends._REGISTRY, "test-camera-backend", _CameraBackend)
    env = gym.make("jitgym/Follow-v1", perception="test-camera-backend", camera_drop_prob=0.5)
    rows = _fly(env, 10)
    u = env.unwrapped
    lost = sum(r["camera_lost"] for r in rows)
    assert 0 < lost < len(rows) and u.backend.frames == len(rows) - lost
    assert all(r["tracks"] == [] for r in rows if r["camera_lost"])
    assert all(len(r["tracks"]) == 1 for r in rows if not r["camera_lost"])
    env.close()


def test_lidar_drop_prob_1_gives_no_points_free_sectors_and_no_lidar_fusion():
    # Seed 0 of cluttered has an obstacle within the sectors' range and height band.
    base = _fly(gym.make("jitgym/Follow-v1", perception="oracle", scenario="cluttered"), 15, 0)
    assert any(r["source"] == "lidar" for r in base)  # the comparison is not vacuous
    assert any((r["sectors"] < 1).any() for r in base)
    env = gym.make("jitgym/Follow-v1", perception="oracle", scenario="cluttered", lidar_drop_prob=1)
    rows = _fly(env, 15, 0)
    assert env.unwrapped.sensor_faults.lidar_drops == 16
    assert all(r["points"] == 0 and (r["sectors"] == 1).all() for r in rows)
    assert all(r["source"] in ("none", "box") for r in rows)  # box range only
    assert any(r["source"] == "box" for r in rows)
    # The camera is not affected: the backend saw the same frames (the drone flew the same).
    assert [r["tracks"] for r in rows] == [r["tracks"] for r in base]
    env.close()


def test_perception_latency_delivers_the_tracks_of_k_steps_earlier():
    """Latency 2 against no latency, same seed and actions (the backend, the lock and the
    fusion see the same frames, poses and scans in both): step j delivers the tracks and the
    fused estimate of step j - 2, the first frame's before step 2."""
    base = _fly(gym.make("jitgym/Follow-v1", perception="oracle"), 20)
    env = gym.make("jitgym/Follow-v1", perception="oracle", perception_latency_steps=2)
    calls = _counting(env)
    rows = _fly(env, 20)
    assert len(calls) == len(rows)  # the backend steps on every frame
    assert any(r["tracks"] != b["tracks"] for r, b in zip(rows, base, strict=True))
    for j, r in enumerate(rows):
        assert r["tracks"] == base[max(0, j - 2)]["tracks"], j
        assert r["estimate"] == base[max(0, j - 2)]["estimate"], j
    assert rows[0]["visible"] == 1.0  # designated on the first frame's tracks
    env.close()


def test_a_lost_frame_reaches_the_lock_after_the_latency():
    """With latency 3, the frame lost at step j is the step j + 3 that delivers nothing."""
    env = gym.make(
        "jitgym/Follow-v1", perception="oracle", camera_drop_prob=0.3, perception_latency_steps=3
    )
    rows = _fly(env, 25)
    lost = [j for j, r in enumerate(rows) if r["camera_lost"]]
    assert lost and all(rows[j + 3]["tracks"] == [] for j in lost if j + 3 < len(rows))
    assert all(rows[j + 3]["visible"] == 0.0 for j in lost if j + 3 < len(rows))
    env.close()
