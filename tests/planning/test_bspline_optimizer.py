"""Cost gradients, clearance improvement in a narrow gap, and time reallocation."""

import numpy as np
import pytest

from jitgym.planning.bspline import UniformBspline, fit_bspline
from jitgym.planning.bspline_optimizer import (
    BsplineOptimizerConfig,
    TimeReallocationConfig,
    distance_cost,
    endpoint_cost,
    feasibility_cost,
    optimize_bspline,
    reallocate_time,
    smoothness_cost,
    total_cost,
)
from jitgym.planning.esdf import LocalMap
from jitgym.planning.limits import DynamicLimits
from jitgym.planning.synthetic_scenes import Box

GAP_LOWER = Box((-0.4, -3.0, 0.0), (0.4, -0.5, 3.0))
GAP_UPPER = Box((-0.4, 0.5, 0.0), (0.4, 3.0, 3.0))  # a 1.0 m gap around y = 0


@pytest.fixture(scope="module")
def gap_map() -> LocalMap:
    points = np.concatenate([GAP_LOWER.surface_points(0.05), GAP_UPPER.surface_points(0.05)])
    return LocalMap.from_points(points, (0.0, 0.0, 1.5))


def numeric_gradient(function, points: np.ndarray, h: float = 1e-6) -> np.ndarray:
    gradient = np.zeros_like(points)
    for index in np.ndindex(points.shape):
        step = np.zeros_like(points)
        step[index] = h
        gradient[index] = (function(points + step) - function(points - step)) / (2 * h)
    return gradient


def check_gradient(cost_and_gradient, points: np.ndarray) -> None:
    cost, analytic = cost_and_gradient(points)
    assert cost > 0, "the term must be active for the check to mean anything"
    numeric = numeric_gradient(lambda q: cost_and_gradient(q)[0], points)
    np.testing.assert_allclose(analytic, numeric, rtol=1e-4, atol=1e-6)


def random_points(seed: int, n: int = 9, scale: float = 0.5) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(0, scale, (n, 3)), axis=0) + [-1.0, 0.0, 1.5]


def test_smoothness_gradient():
    check_gradient(smoothness_cost, random_points(0))


def test_distance_gradient(gap_map):
    # Control points along the gap, inside the clearance band of its walls.
    points = np.stack([np.linspace(-1.0, 1.0, 9), np.full(9, 0.27), np.full(9, 1.5)], 1)
    points += np.random.default_rng(1).normal(0, 0.03, points.shape)
    check_gradient(lambda q: distance_cost(q, gap_map, 0.5), points)


@pytest.mark.parametrize("metric", ["axis", "norm"])
def test_feasibility_gradient(metric):
    limits = DynamicLimits(max_velocity_mps=1.0, max_acceleration_mps2=1.0, metric=metric)
    check_gradient(lambda q: feasibility_cost(q, 0.2, limits), random_points(2))


def test_endpoint_gradient():
    check_gradient(lambda q: endpoint_cost(q, np.array([1.0, 2.0, 0.5])), random_points(3))


def test_total_gradient(gap_map):
    points = np.stack([np.linspace(-1.0, 1.0, 10), np.full(10, 0.25), np.full(10, 1.5)], 1)
    points += np.random.default_rng(4).normal(0, 0.1, points.shape)
    limits = DynamicLimits(max_velocity_mps=1.0, max_acceleration_mps2=1.0)
    config = BsplineOptimizerConfig()
    check_gradient(
        lambda q: total_cost(q, 0.2, gap_map, limits, config, np.array([1.0, 0.0, 1.5])), points
    )


def min_true_clearance(spline: UniformBspline) -> float:
    positions = spline.position(spline.sample_times(32))
    return float(
        np.min(
            np.minimum(GAP_LOWER.signed_distance(positions), GAP_UPPER.signed_distance(positions))
        )
    )


def test_optimiser_increases_clearance_through_a_narrow_gap(gap_map):
    # A straight path through the 1 m gap, 0.3 m off its centre line (0.2 m from a wall).
    dt = 0.5 / 3.0
    x = np.linspace(-2.5, 2.5, 25)
    samples = np.stack([x, np.full_like(x, 0.3), np.full_like(x, 1.5)], axis=1)
    velocity = np.array([(x[1] - x[0]) / dt, 0.0, 0.0])
    initial = fit_bspline(samples, dt, velocity, np.zeros(3), velocity, np.zeros(3))
    limits = DynamicLimits(max_velocity_mps=3.0, max_acceleration_mps2=2.0)
    result = optimize_bspline(initial, gap_map, limits, fix_end=True)
    before, after = min_true_clearance(initial), min_true_clearance(result.spline)
    assert before == pytest.approx(0.2, abs=0.02)
    assert after > before + 0.15  # pushed towards the gap's centre (0.5 m at best)
    assert result.final_cost < result.initial_cost
    # The fixed start and end control points did not move.
    np.testing.assert_array_equal(result.spline.control_points_m[:3], initial.control_points_m[:3])
    np.testing.assert_array_equal(
        result.spline.control_points_m[-3:], initial.control_points_m[-3:]
    )


@pytest.mark.parametrize("metric", ["axis", "norm"])
def test_time_reallocation_meets_limits_within_ten_percent(gap_map, metric):
    limits = DynamicLimits(max_velocity_mps=2.0, max_acceleration_mps2=1.5, metric=metric)
    rng = np.random.default_rng(5)
    dt = 0.12  # far too fast for these control points
    points = np.cumsum(rng.normal(0, 0.35, (16, 3)), axis=0) * [1.0, 1.0, 0.3]
    points += [-8.0, 8.0, 1.5]  # outside the obstacles (and the window): distance term idle
    spline = UniformBspline(points, dt)
    start_state = (spline.position([0.0])[0], spline.velocity([0.0])[0] * 0.3, np.zeros(3))
    end_state = (spline.position([spline.duration_s])[0], np.zeros(3), np.zeros(3))
    assert spline.max_velocity(metric) > 1.5 * limits.max_velocity_mps
    result = reallocate_time(
        spline, gap_map, limits, start_state, end_state, TimeReallocationConfig(max_passes=3)
    )
    out = result.spline
    assert result.feasible
    assert out.max_velocity(metric) <= 1.1 * limits.max_velocity_mps
    assert out.max_acceleration(metric) <= 1.1 * limits.max_acceleration_mps2
    assert out.knot_span_s > dt
    # The boundary states are kept exactly.
    np.testing.assert_allclose(out.position([0.0])[0], start_state[0], atol=1e-9)
    np.testing.assert_allclose(out.velocity([0.0])[0], start_state[1], atol=1e-9)
    np.testing.assert_allclose(out.acceleration([0.0])[0], start_state[2], atol=1e-9)
    np.testing.assert_allclose(out.velocity([out.duration_s])[0], end_state[1], atol=1e-9)


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="clearance_m"):
        BsplineOptimizerConfig(clearance_m=-1.0)
    with pytest.raises(ValueError, match="max_evaluations"):
        BsplineOptimizerConfig(max_evaluations=0)
    with pytest.raises(ValueError, match="max_stretch_per_pass"):
        TimeReallocationConfig(max_stretch_per_pass=1.0)
    with pytest.raises(ValueError, match="metric"):
        DynamicLimits(metric="l1")  # type: ignore[arg-type]
