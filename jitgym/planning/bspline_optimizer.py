"""Gradient-based B-spline optimisation and time reallocation (Fast-Planner ``bspline_opt``).

Cost over the control points ``Q`` (world ENU, m) of a uniform cubic B-spline with knot span
``dt``, each term with its analytic gradient:

    J = λs Σ‖Q_{i+3} - 3Q_{i+2} + 3Q_{i+1} - Q_i‖²                       smoothness (jerk)
      + λd Σ_{d(Q_i) < d0} (d(Q_i) - d0)²                                ESDF clearance
      + λf [Σ max(V_ij² - v_max², 0)² + Σ max(A_ij² - a_max², 0)²]        feasibility
      + λe ‖(Q_{K-3} + 4 Q_{K-2} + Q_{K-1})/6 - p_end‖²                   endpoint (horizon only)

with ``V_i = (Q_{i+1} - Q_i)/dt`` and ``A_i = (Q_{i+2} - 2Q_{i+1} + Q_i)/dt²``. The first three
control points (the vehicle's state) are fixed; the last three too when the search reached the
goal, otherwise the endpoint term holds the end near the searched path's end.
Minimised with ``scipy.optimize.minimize(method="L-BFGS-B", jac=True)``.

Time reallocation scales the whole time axis (``dt``) when the limits are exceeded, re-pins the
boundary control points to the unchanged boundary states and re-optimises briefly; a uniform
scaling by ``r`` divides velocities by ``r`` and accelerations by ``r²``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize

from jitgym.planning._blas import single_threaded_blas
from jitgym.planning.bspline import UniformBspline, boundary_control_points
from jitgym.planning.esdf import LocalMap
from jitgym.planning.limits import DynamicLimits

FloatArray = NDArray[np.float64]
CostAndGradient = tuple[float, FloatArray]
KinematicBoundary = tuple[ArrayLike, ArrayLike, ArrayLike]
"""(position m, velocity m/s, acceleration m/s²), each (3,), world ENU."""

N_FIXED = 3  # control points fixed by a boundary state (cubic: order 3)


@dataclass(frozen=True)
class BsplineOptimizerConfig:
    """Weights and limits of the B-spline optimisation (Fast-Planner ``kino_replan.launch``)."""

    smoothness_weight: float = 10.0
    """λs on the squared third difference of the control points (Fast-Planner lambda1 10)."""
    distance_weight: float = 5.0
    """λd on (d - d0)² below the clearance (Fast-Planner lambda2 5)."""
    feasibility_weight: float = 0.01
    """λf on the squared excess of V² and A² over the limits, per (m/s)⁴ or (m/s²)⁴. Fast-Planner
    uses 1e-5 and leaves the limits to time reallocation; at 0.01 a 10 % excess of 3 m/s (≈1.9
    (m/s)² over) costs ≈0.04, comparable to one smoothness term of a 0.5 m-spaced turn, so the
    optimiser does not push velocities up and reallocation has less to undo."""
    endpoint_weight: float = 0.01
    """λe on the squared distance of the end from the searched end, m² (Fast-Planner lambda4)."""
    clearance_m: float = 0.5
    """d0: control points closer than this to an obstacle are pushed away, m (Fast-Planner
    ``dist0`` 0.4; 0.5 m here for a LiDAR map of 0.15 m cells)."""
    max_evaluations: int = 60
    """Cap on cost evaluations per optimisation. Fast-Planner allows 300 iterations or 5 ms of
    C++; here one evaluation costs ≈0.15–0.2 ms, so 60 (≈9–12 ms). On the benchmark the clearance
    is the same at 60, 100 and 300 evaluations; the jerk integral keeps falling slowly (−22 % at
    100, −50 % at 300)."""
    bound_m: float = 10.0
    """Each coordinate stays within ±bound of its initial value, m (Fast-Planner 10)."""

    def __post_init__(self) -> None:
        for name in (
            "smoothness_weight",
            "distance_weight",
            "feasibility_weight",
            "endpoint_weight",
            "clearance_m",
        ):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite value >= 0, got {value!r}")
        if not (np.isfinite(self.bound_m) and self.bound_m > 0):
            raise ValueError(f"bound_m must be a finite value > 0 m, got {self.bound_m!r}")
        if not (isinstance(self.max_evaluations, int) and self.max_evaluations >= 1):
            raise ValueError(f"max_evaluations must be an int >= 1, got {self.max_evaluations!r}")


@dataclass(frozen=True)
class TimeReallocationConfig:
    """Time reallocation after optimisation (Fast-Planner ``reallocateTime``, up to 3 passes)."""

    max_passes: int = 3
    """Stretch-and-reoptimise passes (Fast-Planner 3)."""
    tolerance: float = 0.05
    """Accepted relative excess over the limits (0.05: up to 5 % over)."""
    stretch_margin: float = 0.02
    """Each pass stretches by the measured excess ratio times (1 + this)."""
    max_stretch_per_pass: float = 2.0
    """Largest time scaling of one pass. Fast-Planner stretches single spans by ≤ 1.1× per pass;
    a uniform spline is scaled as a whole, where the exact ratio is known."""
    reoptimize_evaluations: int = 30
    """Cost evaluations of the short re-optimisation after each stretch."""

    def __post_init__(self) -> None:
        if not (isinstance(self.max_passes, int) and self.max_passes >= 0):
            raise ValueError(f"max_passes must be an int >= 0, got {self.max_passes!r}")
        if not (np.isfinite(self.tolerance) and 0 <= self.tolerance < 1):
            raise ValueError(f"tolerance must be in [0, 1), got {self.tolerance!r}")
        if not (np.isfinite(self.stretch_margin) and 0 <= self.stretch_margin < 1):
            raise ValueError(f"stretch_margin must be in [0, 1), got {self.stretch_margin!r}")
        if not (np.isfinite(self.max_stretch_per_pass) and self.max_stretch_per_pass > 1):
            raise ValueError(
                "max_stretch_per_pass must be a finite value > 1, "
                f"got {self.max_stretch_per_pass!r}"
            )
        if not (isinstance(self.reoptimize_evaluations, int) and self.reoptimize_evaluations >= 0):
            raise ValueError(
                f"reoptimize_evaluations must be an int >= 0, got {self.reoptimize_evaluations!r}"
            )


def smoothness_cost(control_points_m: FloatArray) -> CostAndGradient:
    """Σ‖Q_{i+3} - 3Q_{i+2} + 3Q_{i+1} - Q_i‖² (m²) and its (K, 3) gradient."""
    q = control_points_m
    jerk = q[3:] - 3 * q[2:-1] + 3 * q[1:-2] - q[:-3]
    gradient = np.zeros_like(q)
    gradient[3:] += 2 * jerk
    gradient[2:-1] -= 6 * jerk
    gradient[1:-2] += 6 * jerk
    gradient[:-3] -= 2 * jerk
    return float(np.sum(jerk * jerk)), gradient


def distance_cost(
    control_points_m: FloatArray, local_map: LocalMap, clearance_m: float
) -> CostAndGradient:
    """Σ (d(Q_i) - d0)² over control points closer than ``clearance_m`` (m²), and gradient."""
    distance, distance_gradient = local_map.distance_and_gradient(control_points_m)
    shortfall = np.minimum(distance - clearance_m, 0.0)
    return float(np.sum(shortfall**2)), 2 * shortfall[:, None] * distance_gradient


def _excess_cost(derivative: FloatArray, limit: float, metric: str) -> tuple[float, FloatArray]:
    """Σ max(x² - limit², 0)² per axis (``"axis"``) or on ‖x‖² (``"norm"``); d/dx of it."""
    if metric == "axis":
        excess = np.maximum(derivative**2 - limit**2, 0.0)
        return float(np.sum(excess**2)), 4 * excess * derivative
    excess = np.maximum(np.sum(derivative**2, axis=1) - limit**2, 0.0)
    return float(np.sum(excess**2)), 4 * excess[:, None] * derivative


def feasibility_cost(
    control_points_m: FloatArray, knot_span_s: float, limits: DynamicLimits
) -> CostAndGradient:
    """Velocity and acceleration excess over the limits at the derivative control points.

    Returns:
        Cost in (m/s)⁴ + (m/s²)⁴ and its (K, 3) gradient with respect to the control points.
    """
    q, dt = control_points_m, knot_span_s
    velocity = (q[1:] - q[:-1]) / dt
    acceleration = (q[2:] - 2 * q[1:-1] + q[:-2]) / dt**2
    cost_v, d_velocity = _excess_cost(velocity, limits.max_velocity_mps, limits.metric)
    cost_a, d_acceleration = _excess_cost(acceleration, limits.max_acceleration_mps2, limits.metric)
    gradient = np.zeros_like(q)
    gradient[1:] += d_velocity / dt
    gradient[:-1] -= d_velocity / dt
    gradient[2:] += d_acceleration / dt**2
    gradient[1:-1] -= 2 * d_acceleration / dt**2
    gradient[:-2] += d_acceleration / dt**2
    return cost_v + cost_a, gradient


def endpoint_cost(control_points_m: FloatArray, target_m: FloatArray) -> CostAndGradient:
    """‖p(end) - target‖² (m²) with ``p(end) = (Q_{K-3} + 4 Q_{K-2} + Q_{K-1}) / 6``."""
    q = control_points_m
    residual = (q[-3] + 4 * q[-2] + q[-1]) / 6 - target_m
    gradient = np.zeros_like(q)
    gradient[-3:] = 2 * residual * np.array([[1.0], [4.0], [1.0]]) / 6
    return float(residual @ residual), gradient


def total_cost(
    control_points_m: FloatArray,
    knot_span_s: float,
    local_map: LocalMap,
    limits: DynamicLimits,
    config: BsplineOptimizerConfig,
    end_target_m: FloatArray | None = None,
) -> CostAndGradient:
    """Weighted sum of the cost terms (endpoint only when ``end_target_m`` is given)."""
    cost, gradient = smoothness_cost(control_points_m)
    cost, gradient = config.smoothness_weight * cost, config.smoothness_weight * gradient
    terms = [
        (config.distance_weight, distance_cost(control_points_m, local_map, config.clearance_m)),
        (config.feasibility_weight, feasibility_cost(control_points_m, knot_span_s, limits)),
    ]
    if end_target_m is not None:
        terms.append((config.endpoint_weight, endpoint_cost(control_points_m, end_target_m)))
    for weight, (term_cost, term_gradient) in terms:
        cost += weight * term_cost
        gradient += weight * term_gradient
    return cost, gradient


@dataclass(frozen=True, eq=False)
class OptimizationResult:
    """Outcome of :func:`optimize_bspline`."""

    spline: UniformBspline
    """Optimised spline (same knot span and number of control points)."""
    initial_cost: float
    final_cost: float
    evaluations: int
    """Cost evaluations used."""
    message: str
    """scipy's termination message."""


def optimize_bspline(
    spline: UniformBspline,
    local_map: LocalMap,
    limits: DynamicLimits,
    config: BsplineOptimizerConfig | None = None,
    fix_end: bool = True,
    end_target_m: ArrayLike | None = None,
    max_evaluations: int | None = None,
) -> OptimizationResult:
    """Optimise the control points of ``spline`` against the map.

    Args:
        spline: initial spline (e.g. :func:`~jitgym.planning.bspline.fit_bspline` of the search).
        local_map: ESDF for the clearance term.
        limits: velocity and acceleration limits for the feasibility term.
        config: weights and caps (defaults when None).
        fix_end: keep the last three control points (the goal state) fixed.
        end_target_m: (3,) end position for the endpoint term, world ENU, m; used only when
            ``fix_end`` is False (defaults to the spline's current end).
        max_evaluations: overrides ``config.max_evaluations``.

    Returns:
        The optimised spline and bookkeeping. Failure to converge within the cap is not an error:
        the best point found is returned.
    """
    config = config if config is not None else BsplineOptimizerConfig()
    points = np.array(spline.control_points_m)
    n_points = len(points)
    end = n_points - N_FIXED if fix_end else n_points
    if end <= N_FIXED:
        cost, _ = total_cost(points, spline.knot_span_s, local_map, limits, config)
        return OptimizationResult(spline, cost, cost, 1, "no free control points")
    target = None
    if not fix_end:
        target = (
            np.asarray(end_target_m, dtype=float)
            if end_target_m is not None
            else spline.position([spline.duration_s])[0]
        )
    dt = spline.knot_span_s

    def objective(x: FloatArray) -> tuple[float, FloatArray]:
        points[N_FIXED:end] = x.reshape(-1, 3)
        cost, gradient = total_cost(points, dt, local_map, limits, config, target)
        return cost, gradient[N_FIXED:end].ravel()

    x0 = points[N_FIXED:end].ravel().copy()
    initial_cost = objective(x0)[0]
    bounds = np.stack([x0 - config.bound_m, x0 + config.bound_m], axis=1)
    cap = config.max_evaluations if max_evaluations is None else max_evaluations
    with single_threaded_blas():
        result = minimize(
            objective,
            x0,
            jac=True,
            method="L-BFGS-B",
            bounds=bounds,
            options={"maxfun": cap, "maxiter": cap, "ftol": 1e-9, "gtol": 1e-6},
        )
    points[N_FIXED:end] = result.x.reshape(-1, 3)
    return OptimizationResult(
        spline=spline.with_control_points(points),
        initial_cost=initial_cost,
        final_cost=float(result.fun),
        evaluations=int(result.nfev) + 1,
        message=str(result.message),
    )


def limit_ratio(spline: UniformBspline, limits: DynamicLimits) -> float:
    """Time stretch that would bring ``spline`` exactly onto the limits (≤ 1: feasible).

    ``max(v_max / v_limit, sqrt(a_max / a_limit))``: scaling time by ``r`` divides velocity by
    ``r`` and acceleration by ``r²``.
    """
    velocity = spline.max_velocity(limits.metric)
    acceleration = spline.max_acceleration(limits.metric)
    return max(
        velocity / limits.max_velocity_mps,
        float(np.sqrt(acceleration / limits.max_acceleration_mps2)),
    )


@dataclass(frozen=True, eq=False)
class ReallocationResult:
    """Outcome of :func:`reallocate_time`."""

    spline: UniformBspline
    passes: int
    """Stretch passes done (0 when already feasible)."""
    feasible: bool
    """Velocity and acceleration within ``1 + tolerance`` of the limits."""
    ratio: float
    """Final :func:`limit_ratio`."""
    evaluations: int
    """Cost evaluations spent re-optimising."""


def reallocate_time(
    spline: UniformBspline,
    local_map: LocalMap,
    limits: DynamicLimits,
    start_state: KinematicBoundary,
    end_state: KinematicBoundary | None = None,
    config: TimeReallocationConfig | None = None,
    optimizer_config: BsplineOptimizerConfig | None = None,
    end_target_m: ArrayLike | None = None,
) -> ReallocationResult:
    """Stretch the knot span until the velocity and acceleration limits hold.

    Each pass scales ``dt`` by the measured excess (:func:`limit_ratio`), re-pins the first three
    control points to ``start_state`` (and the last three to ``end_state`` when given, the goal
    state) for the new ``dt``, and re-optimises with a small evaluation cap.

    Args:
        spline: optimised spline.
        local_map: map for the re-optimisation.
        limits: the limits to meet.
        start_state: vehicle state at the start, kept exact.
        end_state: goal state kept exact (None: the end is free, held by the endpoint term).
        config: passes and tolerance (defaults when None).
        optimizer_config: weights for the re-optimisation (defaults when None).
        end_target_m: endpoint target when ``end_state`` is None.

    Returns:
        The reallocated spline; ``feasible`` False when the passes ran out (e.g. the start
        velocity itself exceeds the limit).
    """
    config = config if config is not None else TimeReallocationConfig()
    evaluations = 0
    ratio = limit_ratio(spline, limits)
    passes = 0
    while ratio > 1 + config.tolerance and passes < config.max_passes:
        passes += 1
        stretch = min(ratio * (1 + config.stretch_margin), config.max_stretch_per_pass)
        dt = spline.knot_span_s * stretch
        points = np.array(spline.control_points_m)
        points[:N_FIXED] = boundary_control_points(*start_state, dt)
        if end_state is not None:
            points[-N_FIXED:] = boundary_control_points(*end_state, dt)
        spline = UniformBspline(points, dt)
        if config.reoptimize_evaluations > 0:
            result = optimize_bspline(
                spline,
                local_map,
                limits,
                optimizer_config,
                fix_end=end_state is not None,
                end_target_m=end_target_m,
                max_evaluations=config.reoptimize_evaluations,
            )
            spline = result.spline
            evaluations += result.evaluations
        ratio = limit_ratio(spline, limits)
    return ReallocationResult(
        spline=spline,
        passes=passes,
        feasible=ratio <= 1 + config.tolerance,
        ratio=ratio,
        evaluations=evaluations,
    )
