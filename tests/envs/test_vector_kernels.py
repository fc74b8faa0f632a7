"""The batched env's per-env numba kernels against the single env's Python: the fusion step
(TargetFusion.step) and the observation (FollowEnv._observation with lidar_sectors)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from jitgym.envs.vector import FollowVectorEnv
from jitgym.perception.fusion import TargetFusion
from jitgym.sensors.lidar import LidarScan
from jitgym.sensors.odometry import OdometryReading
from jitgym.sim.frames import matrix_to_quat, yaw_frame_matrix
from jitgym.types import Track


@pytest.fixture(scope="module")
def venv():
    v = FollowVectorEnv(num_envs=1, scenario="straight", perception="oracle")
    v.reset(seed=0)
    yield v
    v.close()


def _rotation(yaw: float, tilt: float) -> np.ndarray:
    c, s = math.cos(tilt), math.sin(tilt)
    return yaw_frame_matrix(yaw) @ np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _scene(rng, camera, pose, target):
    """LiDAR points (float32): a person-sized cluster at the target, one nearer in front of it,
    clutter and ground; the target's box (float32) with pixel noise."""
    body = target + rng.normal(0, [0.15, 0.15, 0.4], (int(rng.integers(0, 60)), 3))
    near = target + np.array([-1.5, 0.0, 0.0]) + rng.normal(0, 0.1, (int(rng.integers(0, 8)), 3))
    clutter = rng.uniform([-10, -10, 0], [10, 10, 3], (200, 3))
    ground = np.c_[rng.uniform(-10, 10, (50, 2)), rng.uniform(0, 0.1, 50)]
    points = np.concatenate([body, near, clutter, ground]).astype(np.float32)
    corners = target + np.array([[dx, dy, dz] for dx in (-0.3, 0.3) for dy in (-0.3, 0.3)
                                 for dz in (-0.9, 0.9)])  # fmt: skip
    uv, z = camera.project(corners, pose)
    if (z <= 0.1).any():
        return points, None
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    box = np.array([*lo, *(hi - lo)]) + rng.normal(0, 1.5, 4)
    return points, box.astype(np.float32)


def test_fusion_kernel_matches_target_fusion(venv):
    """A walking target over 400 steps: initialisation, LiDAR clusters and the nearest-cluster
    choice, box-range fallbacks (no points in the box), tiny boxes, missing boxes (coasting),
    gaps past the coast timeout (reset), jumps the gate rejects."""
    env = venv.envs[0]
    camera = env.camera
    ref = TargetFusion(camera, env.fusion.config)
    got = TargetFusion(camera, env.fusion.config)
    rng = np.random.default_rng(3)
    target = np.array([6.0, 0.0, 0.9])
    vel = np.array([1.0, 0.3, 0.0])
    drone = np.array([0.0, 0.0, 2.5])
    sources, applied_count = set(), 0
    for step in range(400):
        dt = 0.1
        target = target + vel * dt
        drone = drone + vel * dt + rng.normal(0, 0.02, 3)
        d = target - drone
        pose = camera.pose(drone, _rotation(math.atan2(d[1], d[0]), rng.normal(0, 0.05)))
        points, box = _scene(rng, camera, pose, target)
        kind = step % 40
        if kind in (5, 6):
            points = points[:0]  # nothing in the box: the box-range measurement
        if kind == 9 and box is not None:
            box[3] = 1.5  # too small for a box range
        if 20 <= kind < 24 or (step >= 200 and step % 97 < 45):
            box = None  # coasting; past coast_timeout_s the filter resets
        if kind == 30 and box is not None:
            box[0] += 120.0  # a jump the gate rejects
        want_est, want_applied = ref.step(dt, box, pose, points)
        est, applied = venv._fusion_step(got, dt, box, pose, points)
        assert applied == want_applied, step
        assert est.initialized == want_est.initialized, step
        assert est.last_source == want_est.last_source, step
        assert est.time_since_update_s == pytest.approx(want_est.time_since_update_s, abs=1e-12)
        np.testing.assert_allclose(est.position, want_est.position, rtol=0, atol=1e-9)
        np.testing.assert_allclose(est.velocity, want_est.velocity, rtol=0, atol=1e-9)
        np.testing.assert_allclose(est.covariance, want_est.covariance, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(got.kf.x, ref.kf.x, rtol=0, atol=1e-9)
        sources.add(est.last_source)
        applied_count += applied
    assert {"lidar", "box", "none"} <= sources and 100 < applied_count < 400


def test_observation_kernel_matches_follow_env(venv):
    """Random odometry, estimates, locked tracks and scans: the kernel's vector and the lock
    bookkeeping equal FollowEnv._observation's."""
    env = venv.envs[0]
    rng = np.random.default_rng(5)
    for case in range(300):
        pos = rng.uniform([-20, -20, -2], [20, 20, 35])
        rot = _rotation(rng.uniform(-4, 4), rng.normal(0, 0.3))
        odo = OdometryReading(pos, rng.normal(0, 8, 3), matrix_to_quat(rot), rng.normal(0, 3, 3))
        est = env.fusion.estimate()
        if case % 3:
            env.fusion.initialized = True
            env.fusion.kf.x = np.r_[pos + rng.normal(0, 15, 3), rng.normal(0, 4, 3)]
            a = rng.normal(0, 2, (6, 6))
            env.fusion.kf.P = a @ a.T - (case % 7 == 0) * 50 * np.eye(6)
            est = env.fusion.estimate()
        locked = None
        if case % 4:
            box = np.r_[rng.uniform(-50, 300, 2), rng.uniform(0, 200, 2)]
            locked = Track(int(rng.integers(1, 9)), box, float(rng.uniform(0, 1)))
        env.lock.locked_id = None if case % 5 == 0 else 1
        pts = (pos + rng.normal(0, 6, (int(rng.integers(0, 500)), 3))).astype(np.float32)
        if case % 11 == 0:
            pts[:3] = np.nan
        action = rng.uniform(-1, 1, 4).astype(np.float32)
        scan = LidarScan(None, pts, np.zeros(0, np.int32), np.zeros(0, np.float32), pts[:0])
        env._sensor_data = None
        since, age = rng.uniform(0, 6), rng.uniform(0, 12)
        env._time_since_seen, env._lock_time = since, age
        with np.errstate(invalid="ignore"):
            want = env._observation(odo, est, locked, scan, action)
        want_state = (env._time_since_seen, env._lock_time)
        env._time_since_seen, env._lock_time = since, age
        got = venv._observation(env, odo, est, locked, pts, action)
        assert (env._time_since_seen, env._lock_time) == want_state
        assert got.dtype == np.float32
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-6, err_msg=f"case {case}")
    env.fusion.reset()
    env.lock.reset()
