"""Planned trajectories and the one-call replanning pipeline (Fast-Planner ``kinodynamicReplan``).

``replan`` runs: (free goal if the goal is blocked) → kinodynamic search → sample the path every
``control_point_spacing_m / v_max`` → fit a uniform cubic B-spline → optimise it against the ESDF
→ reallocate time until the limits hold → check clearance along the result. World ENU, metres,
seconds throughout; yaw is measured from +x (east) towards +y (north), radians.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from enum import Enum
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from jitgym.planning.bspline import UniformBspline, fit_bspline
from jitgym.planning.bspline_optimizer import (
    BsplineOptimizerConfig,
    TimeReallocationConfig,
    optimize_bspline,
    reallocate_time,
)
from jitgym.planning.esdf import LocalMap
from jitgym.planning.kinodynamic_search import (
    KinodynamicSearchConfig,
    SearchResult,
    SearchStatus,
    kinodynamic_search,
)
from jitgym.planning.limits import DynamicLimits

FloatArray = NDArray[np.float64]


class TrajectorySample(NamedTuple):
    """Reference state(s), world ENU; each (3,) for a scalar time or (M, 3) for M times."""

    position_m: FloatArray
    velocity_mps: FloatArray
    acceleration_mps2: FloatArray


@dataclass(frozen=True, eq=False)
class PlannedTrajectory:
    """A B-spline trajectory anchored at an absolute start time."""

    start_time_s: float
    """Absolute time of the spline's t = 0 (same clock as the caller's), s."""
    spline: UniformBspline

    @property
    def duration_s(self) -> float:
        """Length, s."""
        return self.spline.duration_s

    @property
    def end_time_s(self) -> float:
        """Absolute end time, s."""
        return self.start_time_s + self.spline.duration_s

    def sample(self, time_s: float | ArrayLike) -> TrajectorySample:
        """Position, velocity and acceleration at absolute time(s) ``time_s`` (s).

        Before the start the start state is returned. After the end the end position is held with
        zero velocity and acceleration (the trajectory is stale; a follow planner replans long
        before, and a horizon trajectory ends moving).
        """
        scalar = np.ndim(time_s) == 0
        t = np.atleast_1d(np.asarray(time_s, dtype=float)) - self.start_time_s
        local = np.clip(t, 0.0, self.duration_s)
        position = self.spline.position(local)
        velocity = self.spline.velocity(local)
        acceleration = self.spline.acceleration(local)
        after = t > self.duration_s
        velocity[after] = 0.0
        acceleration[after] = 0.0
        if scalar:
            return TrajectorySample(position[0], velocity[0], acceleration[0])
        return TrajectorySample(position, velocity, acceleration)

    def min_clearance(self, local_map: LocalMap, step_s: float = 0.02) -> float:
        """Smallest ESDF distance along the trajectory sampled every ``step_s``, m."""
        times = np.append(np.arange(0.0, self.duration_s, step_s), self.duration_s)
        return float(np.min(local_map.distance(self.spline.position(times))))


def yaw_towards(
    from_m: ArrayLike, to_m: ArrayLike, fallback_rad: float | ArrayLike = 0.0
) -> FloatArray:
    """Yaw that points the body x axis from ``from_m`` at ``to_m`` in the horizontal plane.

    Args:
        from_m: (3,) or (M, 3) positions (e.g. the trajectory), world ENU, m.
        to_m: (3,) or (M, 3) look-at points (e.g. the target estimate), m.
        fallback_rad: yaw where the two are within 1 cm horizontally, rad.

    Returns:
        () or (M,) yaw in (-π, π], rad, from +x (east) towards +y (north).
    """
    delta = np.asarray(to_m, dtype=float) - np.asarray(from_m, dtype=float)
    yaw = np.arctan2(delta[..., 1], delta[..., 0])
    return np.where(np.hypot(delta[..., 0], delta[..., 1]) > 0.01, yaw, fallback_rad)


def yaw_along_velocity(
    velocity_mps: ArrayLike, fallback_rad: float | ArrayLike = 0.0, min_speed_mps: float = 0.1
) -> FloatArray:
    """Yaw of the horizontal velocity (heading), ``fallback_rad`` below ``min_speed_mps``.

    Args:
        velocity_mps: (3,) or (M, 3) velocity, world ENU, m/s.

    Returns:
        () or (M,) yaw, rad.
    """
    velocity = np.asarray(velocity_mps, dtype=float)
    yaw = np.arctan2(velocity[..., 1], velocity[..., 0])
    return np.where(np.hypot(velocity[..., 0], velocity[..., 1]) > min_speed_mps, yaw, fallback_rad)


@dataclass(frozen=True)
class ReplanConfig:
    """Settings of the whole pipeline, one config per stage."""

    limits: DynamicLimits = field(default_factory=DynamicLimits)
    search: KinodynamicSearchConfig = field(default_factory=KinodynamicSearchConfig)
    optimizer: BsplineOptimizerConfig = field(default_factory=BsplineOptimizerConfig)
    reallocation: TimeReallocationConfig = field(default_factory=TimeReallocationConfig)
    control_point_spacing_m: float = 0.5
    """Knot span = this / v_max (Fast-Planner ``ctrl_pt_dist`` 0.5 m), m."""
    min_segments: int = 8
    """Fewest B-spline spans fitted to a path (Fast-Planner ``getSamples``: 8)."""
    min_clearance_m: float = 0.2
    """A trajectory closer than this to an obstacle anywhere is rejected, m."""
    clearance_check_step_s: float = 0.02
    """Time step of the final clearance check, s."""
    free_goal_radius_m: float = 1.5
    """How far from a blocked goal to look for a free one, m."""
    retry_without_start_acceleration: bool = True
    """Search again expanding all inputs at the start when the first search finds no path
    (Fast-Planner's second ``search(..., init=false)``)."""

    def __post_init__(self) -> None:
        for name in ("control_point_spacing_m", "clearance_check_step_s", "free_goal_radius_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite value > 0, got {value!r}")
        if not (np.isfinite(self.min_clearance_m) and self.min_clearance_m >= 0):
            raise ValueError(f"min_clearance_m must be >= 0 m, got {self.min_clearance_m!r}")
        if not (isinstance(self.min_segments, int) and self.min_segments >= 3):
            raise ValueError(f"min_segments must be an int >= 3, got {self.min_segments!r}")


class ReplanStatus(str, Enum):
    """Outcome of :func:`replan`."""

    SUCCESS = "success"
    """A trajectory that keeps ``min_clearance_m`` and the limits (within tolerance)."""
    GOAL_BLOCKED = "goal_blocked"
    """The goal and everything within ``free_goal_radius_m`` of it is too close to obstacles."""
    SEARCH_FAILED = "search_failed"
    """The kinodynamic search found no usable path (see ``search.status``)."""
    UNSAFE = "unsafe"
    """The optimised trajectory comes closer than ``min_clearance_m`` to an obstacle."""
    INFEASIBLE = "infeasible"
    """Time reallocation could not bring the trajectory within the limits."""


@dataclass(frozen=True)
class ReplanTimings:
    """Wall-clock time of each stage, ms."""

    search_ms: float = 0.0
    fit_ms: float = 0.0
    optimize_ms: float = 0.0
    reallocate_ms: float = 0.0
    total_ms: float = 0.0


@dataclass(frozen=True, eq=False)
class ReplanResult:
    """Outcome of :func:`replan`. ``trajectory`` is set whenever a path was found, also when
    the checks failed (``success`` False), so a caller can inspect it."""

    status: ReplanStatus
    trajectory: PlannedTrajectory | None
    search: SearchResult | None
    goal_m: FloatArray
    """(3,) goal actually planned to (moved when the requested one was blocked), m."""
    reached_goal: bool
    """The trajectory ends at the goal (False: it stops at the search horizon)."""
    min_clearance_m: float
    """Smallest ESDF distance along the trajectory, m (nan without one)."""
    max_velocity_mps: float
    """Largest velocity on the trajectory under ``limits.metric``, m/s (nan without one)."""
    max_acceleration_mps2: float
    """Largest acceleration under ``limits.metric``, m/s² (nan without one)."""
    optimizer_evaluations: int
    reallocation_passes: int
    timings: ReplanTimings

    @property
    def success(self) -> bool:
        """The trajectory is safe and feasible."""
        return self.status is ReplanStatus.SUCCESS


def find_free_goal(
    local_map: LocalMap,
    goal_m: ArrayLike,
    clearance_m: float,
    radius_m: float,
    prefer_near_m: ArrayLike | None = None,
) -> FloatArray | None:
    """Nearest point to ``goal_m`` with ESDF distance >= ``clearance_m`` within ``radius_m``.

    Candidates lie on spheres of radius 0.1, 0.2, … m around the goal in 26 directions; among
    those on the smallest free sphere the one closest to ``prefer_near_m`` (e.g. the drone) wins.

    Returns:
        (3,) free goal, world ENU, m, or None.
    """
    goal = np.asarray(goal_m, dtype=float)
    if local_map.distance(goal[None])[0] >= clearance_m:
        return goal
    steps = np.stack(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1], indexing="ij"), -1)
    directions = steps.reshape(-1, 3)[np.any(steps.reshape(-1, 3) != 0, axis=1)].astype(float)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    radii = np.arange(0.1, radius_m + 1e-9, 0.1)
    candidates = goal + radii[:, None, None] * directions[None]  # (R, 26, 3)
    free = local_map.distance(candidates.reshape(-1, 3)).reshape(candidates.shape[:2])
    free = free >= clearance_m
    if not np.any(free):
        return None
    ring = int(np.argmax(np.any(free, axis=1)))
    options = candidates[ring][free[ring]]
    anchor = goal if prefer_near_m is None else np.asarray(prefer_near_m, dtype=float)
    return options[int(np.argmin(np.linalg.norm(options - anchor, axis=1)))]


def replan(
    local_map: LocalMap,
    start_position_m: ArrayLike,
    start_velocity_mps: ArrayLike,
    start_acceleration_mps2: ArrayLike,
    goal_position_m: ArrayLike,
    goal_velocity_mps: ArrayLike = (0.0, 0.0, 0.0),
    start_time_s: float = 0.0,
    config: ReplanConfig | None = None,
) -> ReplanResult:
    """Plan a safe, feasible trajectory from the vehicle's state towards the goal.

    Args:
        local_map: ESDF snapshot (static map plus moving obstacles).
        start_position_m, start_velocity_mps, start_acceleration_mps2: (3,) current vehicle
            state (or the state on the current trajectory a little ahead), world ENU.
        goal_position_m: (3,) goal, m.
        goal_velocity_mps: (3,) velocity wanted at the goal (e.g. the target's), m/s.
        start_time_s: absolute time of the start state; the trajectory begins there, s.
        config: pipeline settings (defaults when None).

    Returns:
        A :class:`ReplanResult`; failures are reported in ``status``, never raised (bad argument
        shapes raise ``ValueError``).
    """
    config = config if config is not None else ReplanConfig()
    t_begin = time.perf_counter()
    p0 = np.asarray(start_position_m, dtype=float)
    v0 = np.asarray(start_velocity_mps, dtype=float)
    a0 = np.asarray(start_acceleration_mps2, dtype=float)
    goal_velocity = np.asarray(goal_velocity_mps, dtype=float)
    requested_goal = np.asarray(goal_position_m, dtype=float)
    for name, vector in (
        ("start_position_m", p0),
        ("start_velocity_mps", v0),
        ("start_acceleration_mps2", a0),
        ("goal_position_m", requested_goal),
        ("goal_velocity_mps", goal_velocity),
    ):
        if vector.shape != (3,) or not np.all(np.isfinite(vector)):
            raise ValueError(f"{name} must be 3 finite numbers, got {vector!r}")
    nan = float("nan")

    def failure(
        status: ReplanStatus, search: SearchResult | None, goal: FloatArray, timings: ReplanTimings
    ) -> ReplanResult:
        return ReplanResult(status, None, search, goal, False, nan, nan, nan, 0, 0, timings)

    goal = find_free_goal(
        local_map, requested_goal, config.search.clearance_m, config.free_goal_radius_m, p0
    )
    if goal is None:
        total = (time.perf_counter() - t_begin) * 1e3
        return failure(
            ReplanStatus.GOAL_BLOCKED, None, requested_goal, ReplanTimings(total_ms=total)
        )

    t0 = time.perf_counter()
    search = kinodynamic_search(
        local_map, p0, v0, a0, goal, goal_velocity, config.limits, config.search, True
    )
    if search.status is SearchStatus.NO_PATH and config.retry_without_start_acceleration:
        search = kinodynamic_search(
            local_map, p0, v0, a0, goal, goal_velocity, config.limits, config.search, False
        )
    t1 = time.perf_counter()
    if not search.success:
        return failure(
            ReplanStatus.SEARCH_FAILED,
            search,
            goal,
            ReplanTimings(search_ms=(t1 - t0) * 1e3, total_ms=(t1 - t_begin) * 1e3),
        )

    # Fast-Planner getSamples: at least min_segments spans of about ctrl_pt_dist / v_max.
    nominal_span = config.control_point_spacing_m / config.limits.max_velocity_mps
    segments = max(config.min_segments, int(np.floor(search.duration_s / nominal_span)))
    span = search.duration_s / segments
    positions, velocities, accelerations = search.evaluate(np.arange(segments + 1) * span)
    reached = search.status is SearchStatus.REACHED
    # At the goal the vehicle should arrive unaccelerated (Fast-Planner keeps the path's end
    # acceleration, which leaves a one-shot's deceleration in the final state).
    end_acceleration = np.zeros(3) if reached else accelerations[-1]
    spline = fit_bspline(positions, span, v0, a0, velocities[-1], end_acceleration)
    t2 = time.perf_counter()

    end_target = None if reached else positions[-1]
    optimized = optimize_bspline(
        spline,
        local_map,
        config.limits,
        config.optimizer,
        fix_end=reached,
        end_target_m=end_target,
    )
    t3 = time.perf_counter()
    end_state = (positions[-1], velocities[-1], end_acceleration) if reached else None
    reallocated = reallocate_time(
        optimized.spline,
        local_map,
        config.limits,
        (p0, v0, a0),
        end_state,
        config.reallocation,
        config.optimizer,
        end_target,
    )
    trajectory = PlannedTrajectory(float(start_time_s), reallocated.spline)
    clearance = trajectory.min_clearance(local_map, config.clearance_check_step_s)
    t4 = time.perf_counter()

    if clearance < config.min_clearance_m:
        status = ReplanStatus.UNSAFE
    elif not reallocated.feasible:
        status = ReplanStatus.INFEASIBLE
    else:
        status = ReplanStatus.SUCCESS
    return ReplanResult(
        status=status,
        trajectory=trajectory,
        search=search,
        goal_m=goal,
        reached_goal=reached,
        min_clearance_m=clearance,
        max_velocity_mps=reallocated.spline.max_velocity(config.limits.metric),
        max_acceleration_mps2=reallocated.spline.max_acceleration(config.limits.metric),
        optimizer_evaluations=optimized.evaluations + reallocated.evaluations,
        reallocation_passes=reallocated.passes,
        timings=ReplanTimings(
            search_ms=(t1 - t0) * 1e3,
            fit_ms=(t2 - t1) * 1e3,
            optimize_ms=(t3 - t2) * 1e3,
            reallocate_ms=(t4 - t3) * 1e3,
            total_ms=(t4 - t_begin) * 1e3,
        ),
    )
