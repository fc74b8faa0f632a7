"""ESDF against analytic geometry, the sliding grid, moving obstacles and config checks."""

import numpy as np
import pytest

from jitgym.planning.esdf import DynamicObstacle, LocalMap, LocalMapConfig, OccupancyGrid
from jitgym.planning.synthetic_scenes import Box

RES = LocalMapConfig().resolution_m


def test_vertical_plane_distance_is_offset_within_one_cell():
    ys, zs = np.meshgrid(np.arange(-4.0, 4.0, 0.05), np.arange(0.0, 4.0, 0.05))
    wall = np.stack([np.full(ys.size, 2.0), ys.ravel(), zs.ravel()], axis=1)
    local_map = LocalMap.from_points(wall, (0.0, 0.0, 1.5))
    x = np.linspace(0.3, 3.8, 36)
    queries = np.stack([x, np.full_like(x, 0.2), np.full_like(x, 1.8)], axis=1)
    expected = np.minimum(np.abs(x - 2.0), 1.8)  # the ground is 1.8 m below
    np.testing.assert_allclose(local_map.distance(queries), expected, atol=RES)


def test_horizontal_plane_and_ground():
    xs, ys = np.meshgrid(np.arange(-5.0, 5.0, 0.05), np.arange(-5.0, 5.0, 0.05))
    ceiling = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, 3.0)], axis=1)
    local_map = LocalMap.from_points(ceiling, (0.3, -0.2, 1.5))
    z = np.linspace(0.2, 3.8, 25)
    queries = np.stack([np.full_like(z, 0.4), np.full_like(z, -0.7), z], axis=1)
    expected = np.minimum(np.abs(z - 3.0), z)  # ceiling above, ground (z = 0) below
    np.testing.assert_allclose(local_map.distance(queries), expected, atol=RES)
    # Below the ground the distance is negative.
    assert local_map.distance([[0.0, 0.0, -0.3]])[0] < 0


def test_box_signed_distance_outside_and_inside():
    box = Box((-0.6, -0.5, 0.6), (0.9, 0.7, 2.1))
    local_map = LocalMap.from_points(box.volume_points(RES / 2), (0.0, 0.0, 1.5))
    rng = np.random.default_rng(0)
    queries = rng.uniform((-2.0, -2.0, 0.8), (2.0, 2.0, 3.0), (400, 3))
    truth = np.minimum(box.signed_distance(queries), queries[:, 2])
    np.testing.assert_allclose(local_map.distance(queries), truth, atol=RES)
    inside = queries[box.signed_distance(queries) < -RES]
    assert len(inside) > 5
    assert np.all(local_map.distance(inside) < 0)


def test_gradient_points_away_from_box_and_matches_finite_differences():
    box = Box((-0.5, -0.5, 0.5), (0.5, 0.5, 2.5))
    local_map = LocalMap.from_points(box.volume_points(RES / 2), (0.0, 0.0, 1.5))
    # Points beside the box's +x face: the true gradient is +x.
    queries = np.array([[0.9, y, z] for y in (-0.2, 0.0, 0.3) for z in (1.0, 1.5, 2.0)])
    _, gradient = local_map.distance_and_gradient(queries)
    cosine = gradient[:, 0] / np.linalg.norm(gradient, axis=1)
    assert np.all(cosine > 0.95)
    # The gradient is the exact derivative of the trilinear interpolant.
    rng = np.random.default_rng(1)
    points = rng.uniform((-2.0, -2.0, 0.3), (2.0, 2.0, 3.0), (200, 3))
    _, analytic = local_map.distance_and_gradient(points)
    h = 1e-6
    numeric = np.stack(
        [
            (local_map.distance(points + h * e) - local_map.distance(points - h * e)) / (2 * h)
            for e in np.eye(3)
        ],
        axis=1,
    )
    np.testing.assert_allclose(analytic, numeric, rtol=1e-4, atol=1e-6)


def test_outside_window_only_ground_is_known():
    box = Box((-0.5, -0.5, 0.0), (0.5, 0.5, 2.0))
    local_map = LocalMap.from_points(box.volume_points(RES / 2), (0.0, 0.0, 1.5))
    far = np.array([[30.0, 0.0, 1.2], [0.0, -40.0, 6.0]])
    distance, gradient = local_map.distance_and_gradient(far)
    np.testing.assert_allclose(distance, far[:, 2])
    np.testing.assert_allclose(gradient, [[0, 0, 1], [0, 0, 1]])
    assert not np.any(local_map.contains(far))


def test_moving_obstacle_is_excluded_from_static_map_and_added_back():
    person = DynamicObstacle((1.0, 0.0, 0.9), radius_m=0.3, height_m=1.8, safety_margin_m=0.3)
    angles = np.linspace(0, 2 * np.pi, 60)
    heights = np.linspace(0.1, 1.8, 15)
    a, h = np.meshgrid(angles, heights)
    body = np.stack([1.0 + 0.3 * np.cos(a.ravel()), 0.3 * np.sin(a.ravel()), h.ravel()], 1)
    static_only = LocalMap.from_points(body, (0.0, 0.0, 1.5), dynamic_obstacles=())
    with_person = LocalMap.from_points(body, (0.0, 0.0, 1.5), dynamic_obstacles=(person,))
    query = np.array([[1.8, 0.0, 1.0]])  # 0.5 m from the person's surface
    assert static_only.distance(query)[0] == pytest.approx(0.5, abs=RES)
    # Static map: the person's points were removed, so only the ground (1 m below) is near.
    assert with_person.static_distance(query)[0] == pytest.approx(1.0, abs=RES)
    # Query: the cylinder distance less its safety margin.
    assert with_person.distance(query)[0] == pytest.approx(0.5 - 0.3, abs=1e-9)
    distance, gradient = with_person.distance_and_gradient(query)
    np.testing.assert_allclose(gradient[0], [1.0, 0.0, 0.0], atol=1e-9)


def test_sliding_grid_keeps_world_positions_and_forgets_after_memory():
    config = LocalMapConfig(memory_frames=3)
    grid = OccupancyGrid(config)
    hit = np.array([[1.02, 0.51, 1.23]])
    grid.update(hit, (0.0, 0.0, 1.5))
    cell_centre = (np.floor(hit[0] / RES) + 0.5) * RES

    def occupied_at(point: np.ndarray) -> bool:
        index = np.floor((point - grid.origin_m) / RES).astype(int)
        return bool(grid.occupied()[tuple(index)])

    assert occupied_at(cell_centre)
    grid.update(np.zeros((0, 3)), (1.4, -0.9, 1.5))  # the window moves; memory stays
    assert occupied_at(cell_centre)
    grid.update(np.zeros((0, 3)), (1.4, -0.9, 1.5))
    assert occupied_at(cell_centre)  # third update: still remembered
    grid.update(np.zeros((0, 3)), (1.4, -0.9, 1.5))
    assert not occupied_at(cell_centre)  # fourth: forgotten


def test_ground_returns_are_dropped():
    ground = np.random.default_rng(2).uniform((-4, -4, -0.02), (4, 4, 0.03), (2000, 3))
    grid = OccupancyGrid()
    grid.update(ground, (0.0, 0.0, 1.5))
    z_centres = grid.origin_m[2] + (np.arange(grid.shape[2]) + 0.5) * RES
    assert not np.any(grid.occupied()[:, :, z_centres > 0])


@pytest.mark.parametrize(
    ("field", "value", "fragment"),
    [
        ("resolution_m", 0.0, "resolution_m"),
        ("size_xy_m", -1.0, "size_xy_m"),
        ("z_min_m", 0.5, "ground_height_m"),
        ("memory_frames", 0, "memory_frames"),
        ("inflation_m", -0.1, "inflation_m"),
    ],
)
def test_bad_config_names_the_field(field, value, fragment):
    with pytest.raises(ValueError, match=fragment):
        LocalMapConfig(**{field: value})


def test_bad_points_shape_is_rejected():
    local_map = LocalMap.from_points(np.zeros((0, 3)), (0.0, 0.0, 1.5))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        local_map.distance(np.zeros((4, 2)))
