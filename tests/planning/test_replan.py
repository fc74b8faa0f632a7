"""The replanning pipeline, trajectory sampling, yaw helpers, and the scripts' smoke runs."""

import numpy as np
import pytest

from jitgym.planning.bench import bench_replanning
from jitgym.planning.esdf import LocalMap
from jitgym.planning.figures import plot_planner_esdf
from jitgym.planning.kinodynamic_search import KinodynamicSearchConfig
from jitgym.planning.synthetic_scenes import Box, demo_scene, random_cluttered_scene
from jitgym.planning.trajectory import (
    ReplanConfig,
    ReplanStatus,
    find_free_goal,
    replan,
    yaw_along_velocity,
    yaw_towards,
)

# Deterministic searches (no wall-clock budget) for the asserts below.
CONFIG = ReplanConfig(search=KinodynamicSearchConfig(time_budget_s=None, max_expansions=3000))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_replan_in_clutter_is_safe_feasible_and_starts_at_the_state(seed):
    scene = random_cluttered_scene(np.random.default_rng(seed))
    local_map = LocalMap.from_points(scene.points_m, scene.start_m)
    start_acceleration = np.array([0.3, -0.2, 0.1])
    result = replan(
        local_map,
        scene.start_m,
        scene.start_velocity_mps,
        start_acceleration,
        scene.goal_m,
        start_time_s=12.0,
        config=CONFIG,
    )
    assert result.success, result.status
    trajectory = result.trajectory
    start = trajectory.sample(12.0)
    np.testing.assert_allclose(start.position_m, scene.start_m, atol=1e-9)
    np.testing.assert_allclose(start.velocity_mps, scene.start_velocity_mps, atol=1e-9)
    np.testing.assert_allclose(start.acceleration_mps2, start_acceleration, atol=1e-9)
    if result.reached_goal:
        np.testing.assert_allclose(
            trajectory.sample(trajectory.end_time_s).position_m, scene.goal_m, atol=0.25
        )
    limits = CONFIG.limits
    spline = trajectory.spline
    assert spline.max_velocity(limits.metric) <= 1.1 * limits.max_velocity_mps
    assert spline.max_acceleration(limits.metric) <= 1.1 * limits.max_acceleration_mps2
    positions = spline.position(spline.sample_times(32))
    assert np.min(scene.signed_distance(positions)) > CONFIG.min_clearance_m
    assert result.timings.total_ms >= result.timings.search_ms > 0


def test_replan_around_a_moving_obstacle_in_the_demo_scene():
    scene = demo_scene()
    local_map = LocalMap.from_points(
        scene.points_m, (0.0, 0.0, 1.5), dynamic_obstacles=scene.people
    )
    result = replan(
        local_map, scene.start_m, scene.start_velocity_mps, np.zeros(3), scene.goal_m, config=CONFIG
    )
    assert result.success and result.reached_goal
    positions = result.trajectory.spline.position(result.trajectory.spline.sample_times(32))
    person = scene.people[0]
    # The person's own points were excluded, yet the path keeps its safety margin.
    assert np.min(person.shape_distance(positions)) > person.safety_margin_m


def test_blocked_goal_is_moved_to_free_space():
    box = Box((2.0, -0.5, 0.0), (3.0, 0.5, 3.0))
    local_map = LocalMap.from_points(box.volume_points(0.05), (0.0, 0.0, 1.5))
    goal = np.array([2.6, 0.0, 1.5])  # inside the box
    free = find_free_goal(local_map, goal, 0.35, 1.5, prefer_near_m=(0.0, 0.0, 1.5))
    assert free is not None and local_map.distance(free[None])[0] >= 0.35
    result = replan(local_map, [0.0, 0.0, 1.5], np.zeros(3), np.zeros(3), goal, config=CONFIG)
    assert result.success
    np.testing.assert_allclose(result.goal_m, free)
    assert find_free_goal(local_map, goal, 0.35, 0.2) is None
    blocked = replan(
        local_map,
        [0.0, 0.0, 1.5],
        np.zeros(3),
        np.zeros(3),
        goal,
        config=ReplanConfig(free_goal_radius_m=0.2),
    )
    assert blocked.status is ReplanStatus.GOAL_BLOCKED and blocked.trajectory is None


def test_trajectory_sample_outside_its_interval():
    local_map = LocalMap.from_points(np.zeros((0, 3)), (0.0, 0.0, 1.5))
    result = replan(
        local_map,
        [0.0, 0.0, 1.5],
        [1.0, 0.0, 0.0],
        np.zeros(3),
        [3.0, 1.0, 1.5],
        start_time_s=5.0,
        config=CONFIG,
    )
    trajectory = result.trajectory
    before = trajectory.sample(4.0)
    np.testing.assert_allclose(before.position_m, [0.0, 0.0, 1.5], atol=1e-9)
    after = trajectory.sample(trajectory.end_time_s + 3.0)
    np.testing.assert_allclose(
        after.position_m, trajectory.sample(trajectory.end_time_s).position_m
    )
    np.testing.assert_array_equal(after.velocity_mps, np.zeros(3))
    batch = trajectory.sample(np.array([5.0, 5.5, 6.0]))
    assert batch.position_m.shape == (3, 3)


def test_yaw_helpers():
    assert yaw_towards([0, 0, 1], [0, 2, 1]) == pytest.approx(np.pi / 2)
    assert yaw_towards([0, 0, 1], [0, 0, 3], fallback_rad=0.7) == pytest.approx(0.7)
    yaws = yaw_along_velocity(np.array([[1.0, 1.0, 0.0], [0.0, 0.01, 0.0]]), fallback_rad=-1.0)
    np.testing.assert_allclose(yaws, [np.pi / 4, -1.0])


def test_bench_smoke():
    summary = bench_replanning(n=2, seed=0)
    for key in ("replan_ms_median", "replan_ms_p95", "map_ms_median", "success_rate"):
        assert key in summary
    assert summary["n"] == 2


def test_figure_smoke(tmp_path):
    output = tmp_path / "planner.png"
    result = plot_planner_esdf(output, replan_config=CONFIG)
    assert result.success
    assert output.stat().st_size > 10_000


@pytest.mark.parametrize("start_velocity", [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0)])
def test_start_at_the_goal_gives_a_trajectory_that_ends_at_rest_there(start_velocity):
    local_map = LocalMap.from_points(np.zeros((0, 3)), (0.0, 0.0, 1.5))
    goal = np.array([0.0, 0.0, 1.5])
    result = replan(local_map, goal, start_velocity, np.zeros(3), goal, config=CONFIG)
    assert result.success and result.reached_goal
    end = result.trajectory.sample(result.trajectory.end_time_s)
    np.testing.assert_allclose(end.position_m, goal, atol=1e-9)
    np.testing.assert_allclose(end.velocity_mps, np.zeros(3), atol=1e-9)
