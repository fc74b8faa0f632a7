import numpy as np
import pybullet as pb
import pytest

from jitgym.sensors.lidar import Lidar, LidarConfig, scan_pattern
from jitgym.sim.quadrotor import QuadrotorParams
from jitgym.sim.world import World


@pytest.fixture()
def wall_world():
    w = World(QuadrotorParams())
    w.build((), [], "grass")
    c = w.client
    col = c.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.25, 10, 5])
    wall = c.createMultiBody(0, col, -1, [5.25, 0, 5])  # face at x = 5.0
    yield w, wall
    w.close()


def test_pattern_covers_the_band():
    cfg = LidarConfig(inverted=False)
    d = scan_pattern(cfg)
    el = np.degrees(np.arcsin(d[:, 2]))
    assert el.min() >= -7.0 - 1e-9 and el.max() <= 52.0 + 1e-9
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    az = np.arctan2(d[:, 1], d[:, 0])
    hist, _ = np.histogram(az, bins=12)
    assert hist.min() > 0.8 * hist.mean()


def test_consecutive_scans_use_different_directions():
    lidar = Lidar(LidarConfig(rays_per_scan=500))
    a, b = lidar.directions_for_next_scan(), lidar.directions_for_next_scan()
    assert not np.allclose(a, b)


def test_ray_hits_wall_at_known_distance(wall_world):
    world, wall = wall_world
    lidar = Lidar(LidarConfig(range_noise_std_m=0.0, rays_per_scan=4000, pattern_size=4000))
    pos = np.array([0.0, 0.0, 2.0])
    scan = lidar.scan(world.client, pos, np.eye(3), np.random.default_rng(0))
    on_wall = scan.body_ids == wall
    assert on_wall.sum() > 50
    assert np.all(np.abs(scan.points[on_wall, 0] - 5.0) < 0.03)
    # Range along the ray matches the plane distance: r = (5 - x0) / d_x.
    origin = scan.origin
    expected = (5.0 - origin[0]) / scan.directions[on_wall, 0]
    assert np.allclose(scan.ranges[on_wall], expected, atol=0.03)
    assert world.drone_id not in set(scan.body_ids.tolist())  # own body excluded


def test_range_noise_has_configured_spread(wall_world):
    world, wall = wall_world
    lidar = Lidar(LidarConfig(rays_per_scan=4000, pattern_size=4000))
    scan = lidar.scan(world.client, np.array([0.0, 0.0, 2.0]), np.eye(3), np.random.default_rng(1))
    on_wall = scan.body_ids == wall
    err = scan.ranges[on_wall] - (5.0 - scan.origin[0]) / scan.directions[on_wall, 0]
    assert 0.015 < err.std() < 0.025 and abs(err.mean()) < 0.01


def test_bad_lidar_config_raises():
    with pytest.raises(ValueError, match="rays_per_scan"):
        LidarConfig(rays_per_scan=0)
    with pytest.raises(ValueError, match="pattern_size"):
        LidarConfig(rays_per_scan=5000, pattern_size=100)
