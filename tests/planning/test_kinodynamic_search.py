"""Kinodynamic A*: heuristic, free space, a wall, being boxed in, the horizon."""

import numpy as np
import pytest

from jitgym.planning.esdf import LocalMap
from jitgym.planning.kinodynamic_search import (
    KinodynamicSearchConfig,
    SearchStatus,
    boundary_value_heuristic,
    depressed_quartic_real_roots,
    kinodynamic_search,
)
from jitgym.planning.limits import DynamicLimits
from jitgym.planning.synthetic_scenes import Box

# Deterministic: no wall-clock budget in tests.
CONFIG = KinodynamicSearchConfig(time_budget_s=None, max_expansions=3000)
LIMITS = DynamicLimits()


def dense_path(result, step=0.01):
    times = np.arange(0.0, result.duration_s, step)
    return result.evaluate(times)


def test_quartic_roots_match_numpy_roots():
    rng = np.random.default_rng(0)
    p, q, r = -rng.uniform(0, 20, 300), rng.normal(0, 20, 300), -rng.uniform(0, 50, 300)
    roots = depressed_quartic_real_roots(p, q, r)
    for i in range(300):
        reference = np.roots([1.0, 0.0, p[i], q[i], r[i]])
        reference = np.sort(reference[np.abs(reference.imag) < 1e-7].real)
        found = np.sort(roots[i][~np.isnan(roots[i])])
        np.testing.assert_allclose(found, reference, atol=1e-6)


def test_heuristic_is_the_minimum_over_durations():
    rng = np.random.default_rng(1)
    p0, v0 = rng.normal(0, 3, (50, 3)), rng.uniform(-2, 2, (50, 3))
    p1, v1 = np.array([1.0, -2.0, 1.5]), np.array([0.5, 0.0, 0.0])
    cost, duration = boundary_value_heuristic(p0, v0, p1, v1, 10.0, 3.0)
    dp = p1 - p0
    dp2, b = np.sum(dp * dp, 1)[:, None], np.sum((v0 + v1) * dp, 1)[:, None]
    c = (np.sum(v0 * v0 + v0 * v1, 1) + v1 @ v1)[:, None]
    t_bar = (np.max(np.abs(dp), 1) / 1.5)[:, None]  # ‖Δp‖∞ / (v_max / 2)
    t = np.concatenate([np.broadcast_to(np.linspace(1e-3, 20, 40001), (50, 40001)), t_bar], 1)
    grid_cost = 12 * dp2 / t**3 - 12 * b / t**2 + 4 * c / t + 10 * t
    grid_cost = np.where(t >= t_bar, grid_cost, np.inf).min(axis=1)
    np.testing.assert_allclose(cost / (1 + 1e-4), grid_cost, rtol=1e-6)
    assert np.all(duration >= t_bar[:, 0] - 1e-9)


def test_free_space_reaches_goal_within_limits():
    local_map = LocalMap.from_points(np.zeros((0, 3)), (0.0, 0.0, 1.5))
    start, velocity = np.array([0.0, 0.0, 1.5]), np.array([0.5, -0.3, 0.0])
    goal = np.array([4.0, 2.0, 2.0])
    result = kinodynamic_search(
        local_map, start, velocity, np.zeros(3), goal, limits=LIMITS, config=CONFIG
    )
    assert result.status is SearchStatus.REACHED and result.success
    np.testing.assert_allclose(result.positions_m[0], start)
    np.testing.assert_allclose(result.velocities_mps[0], velocity)
    np.testing.assert_allclose(result.positions_m[-1], goal, atol=1e-9)
    _, velocities, accelerations = dense_path(result)
    assert np.max(np.abs(velocities)) <= LIMITS.max_velocity_mps + 1e-6
    assert np.max(np.abs(accelerations)) <= LIMITS.max_acceleration_mps2 + 1e-6


def test_path_goes_around_a_wall_and_keeps_the_clearance():
    wall = Box((1.9, -1.5, 0.0), (2.1, 1.5, 4.5))  # taller than the flight ceiling
    local_map = LocalMap.from_points(wall.surface_points(0.05), (1.0, 0.0, 1.5))
    result = kinodynamic_search(
        local_map,
        [0.0, 0.0, 1.5],
        np.zeros(3),
        np.zeros(3),
        [4.0, 0.0, 1.5],
        limits=LIMITS,
        config=CONFIG,
    )
    assert result.status is SearchStatus.REACHED
    positions, _, _ = dense_path(result)
    true_clearance = wall.signed_distance(positions)
    # Never within the clearance of the wall, up to the map's one-cell discretisation.
    assert np.min(true_clearance) >= CONFIG.clearance_m - local_map.resolution_m
    assert np.max(np.abs(positions[:, 1])) > 1.5  # it went round, not through


def test_boxed_in_reports_failure_without_raising():
    room = [
        Box((-1.0, -1.0, 0.0), (-0.8, 1.0, 4.5)),
        Box((0.8, -1.0, 0.0), (1.0, 1.0, 4.5)),
        Box((-1.0, -1.0, 0.0), (1.0, -0.8, 4.5)),
        Box((-1.0, 0.8, 0.0), (1.0, 1.0, 4.5)),
    ]
    points = np.concatenate([box.surface_points(0.05) for box in room])
    local_map = LocalMap.from_points(points, (0.0, 0.0, 1.5))
    result = kinodynamic_search(
        local_map,
        [0.0, 0.0, 1.5],
        np.zeros(3),
        np.zeros(3),
        [4.0, 0.0, 1.5],
        limits=LIMITS,
        config=CONFIG,
    )
    assert not result.success
    assert result.status in (SearchStatus.NO_PATH, SearchStatus.BUDGET_EXHAUSTED)


def test_start_inside_an_obstacle():
    box = Box((-0.5, -0.5, 0.0), (0.5, 0.5, 3.0))
    local_map = LocalMap.from_points(box.volume_points(0.05), (0.0, 0.0, 1.5))
    result = kinodynamic_search(
        local_map, [0.0, 0.0, 1.5], np.zeros(3), np.zeros(3), [3.0, 0.0, 1.5], config=CONFIG
    )
    assert result.status is SearchStatus.START_IN_COLLISION
    assert not result.success and not result.has_path


def test_far_goal_stops_at_the_horizon():
    local_map = LocalMap.from_points(np.zeros((0, 3)), (0.0, 0.0, 1.5))
    result = kinodynamic_search(
        local_map, [0.0, 0.0, 1.5], np.zeros(3), np.zeros(3), [20.0, 5.0, 1.5], config=CONFIG
    )
    assert result.status is SearchStatus.HORIZON and result.success
    end = result.positions_m[-1]
    assert np.linalg.norm(end - [0.0, 0.0, 1.5]) >= CONFIG.horizon_m
    assert end[0] > 6.0  # towards the goal


def test_time_budget_is_reported():
    room = Box((1.0, -3.0, 0.0), (1.2, 3.0, 4.5))
    local_map = LocalMap.from_points(room.surface_points(0.05), (0.0, 0.0, 1.5))
    config = KinodynamicSearchConfig(max_expansions=3, time_budget_s=None)
    result = kinodynamic_search(
        local_map, [0.0, 0.0, 1.5], np.zeros(3), np.zeros(3), [4.0, 0.0, 1.5], config=config
    )
    assert result.status is SearchStatus.BUDGET_EXHAUSTED
    assert not result.success and result.iterations <= 3 + config.expansion_batch


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("tau_s", 0.0),
        ("acceleration_levels", 4),
        ("horizon_m", -1.0),
        ("time_budget_s", 0.0),
        ("shot_time_scales", ()),
    ],
)
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        KinodynamicSearchConfig(**{field: value})


def test_bad_state_shape_names_the_argument():
    local_map = LocalMap.from_points(np.zeros((0, 3)), (0.0, 0.0, 1.5))
    with pytest.raises(ValueError, match="goal_position_m"):
        kinodynamic_search(local_map, np.zeros(3), np.zeros(3), np.zeros(3), [1.0, 2.0])
