"""Kinodynamic A* over a double integrator (Fast-Planner ``path_searching/kinodynamic_astar``).

State ``x = [p, v]`` (world ENU, m and m/s), input a constant acceleration ``u`` held for a
duration ``τ``:

    p(t) = p + v t + u t²/2,   v(t) = v + u t,   edge cost (‖u‖² + w_time) τ.

Each axis of ``u`` takes ``acceleration_levels`` values in ``[-a_max, a_max]`` (5 levels:
``{-a, -a/2, 0, a/2, a}``, 125 inputs), all expanded at once with numpy. The first expansion holds
the current acceleration for several durations up to ``initial_max_tau_s`` (Fast-Planner's
``init_search``), so the path starts continuous in acceleration.

Heuristic: the cost of the optimal unconstrained two-point boundary problem between a state and
the goal (minimum ``∫‖u‖² + w_time T``), whose optimal duration is a positive root of the quartic

    w T⁴ - 4 (v0·v0 + v0·v1 + v1·v1) T² + 24 (v0 + v1)·Δp T - 36 Δp·Δp = 0,

solved in closed form (Ferrari) for all children at once; ``T`` is bounded below by
``‖Δp‖∞ / (v_max / 2)`` as in Fast-Planner. Two additions to Fast-Planner, both switchable:
``geodesic_heuristic`` stretches ``Δp`` to an obstacle-aware path length
(:mod:`~jitgym.planning.geodesic`), which removes the local minimum in front of walls, and the
one-shot cubic connection near the goal is tried with the heuristic's optimal duration and
longer ones (``shot_time_scales``); it is accepted when collision-free and within the limits.

A primitive is in collision when a sample along it is closer than ``clearance_m`` to an obstacle
in the ESDF or above ``max_altitude_m``. Samples are checked coarse first: the ESDF is
1-Lipschitz, so an arc between two samples whose margins exceed half its length is free; only
undecided primitives are sampled every ``collision_check_step_m``. Nodes are hashed on a position
grid and a velocity grid; the closed set and the "keep the better child in a cell" rule follow
Fast-Planner.

Vectorisation: the open set lives in numpy arrays (the lowest-f nodes are taken with a partial
sort), and once a search has needed more than a few dozen expansions several nodes are expanded
per numpy step (``expansion_batch``), so that a hard search costs ≈0.2–0.3 ms per expansion.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from jitgym.planning.esdf import LocalMap
from jitgym.planning.geodesic import GeodesicField
from jitgym.planning.limits import DynamicLimits

FloatArray = NDArray[np.float64]

_TIE_BREAKER = 1.0 + 1.0 / 10000  # Fast-Planner tie_breaker_
_ESCAPE_SLOPE = 0.5  # clearance regained per metre travelled when starting inside the clearance
_MIN_SHOT_S = 0.3  # shortest one-shot, s (a start at the goal gets a short hold, not no path)
_COARSE_SAMPLES = 3  # first-level collision samples per primitive
_BATCH_RAMP = 16  # expansions before the batch grows by one node
_POSITION_BITS = 12
_VELOCITY_BITS = 8


class SearchStatus(str, Enum):
    """How a search ended."""

    REACHED = "reached"
    """The path ends at the goal (one-shot connection, or within the goal's position and
    velocity tolerance)."""
    HORIZON = "horizon"
    """The path stops ``horizon_m`` from the start, heading towards the goal."""
    NO_PATH = "no_path"
    """Every reachable state was expanded without reaching the goal or the horizon."""
    START_IN_COLLISION = "start_in_collision"
    """The start lies inside an obstacle (signed distance <= 0); no path."""
    BUDGET_EXHAUSTED = "budget_exhausted"
    """``max_expansions`` or ``time_budget_s`` ran out; the path leads to the expanded state
    closest to the goal by the heuristic (may be used at the caller's risk)."""


@dataclass(frozen=True)
class KinodynamicSearchConfig:
    """Kinodynamic A* parameters (Fast-Planner ``kino_algorithm.xml`` where noted)."""

    tau_s: float = 0.6
    """Primitive duration, s (Fast-Planner ``max_tau`` 0.6)."""
    initial_max_tau_s: float = 0.8
    """Longest duration of the first expansion, s (Fast-Planner ``init_max_tau`` 0.8)."""
    initial_durations: int = 20
    """Durations of the first expansion, evenly spaced up to ``initial_max_tau_s`` (Fast-Planner
    20)."""
    acceleration_levels: int = 5
    """Odd number of input levels per axis in ``[-a_max, a_max]`` (Fast-Planner 5, resolution
    a_max/2)."""
    time_weight: float = 10.0
    """w_time in the edge cost and heuristic, in units of (m/s²)² (Fast-Planner ``w_time`` 10)."""
    heuristic_weight: float = 5.0
    """λ_heu multiplying the heuristic (Fast-Planner ``lambda_heu`` 5; > 1 is greedy)."""
    geodesic_heuristic: bool = True
    """Replace the heuristic's straight ``Δp`` by the obstacle-aware path
    (:mod:`~jitgym.planning.geodesic`) where that is longer (Fast-Planner: straight line only).
    Costs ≈5 ms per search and removes the local minimum in front of walls."""
    position_resolution_m: float = 0.15
    """Closed-set grid cell in position, m (Fast-Planner ``resolution_astar`` 0.1)."""
    velocity_resolution_mps: float | None = 1.0
    """Closed-set grid cell in velocity, m/s, so a cell reached at another velocity stays open;
    None hashes position only (Fast-Planner; as good on the benchmark with the geodesic
    heuristic, worse without it)."""
    horizon_m: float = 7.0
    """Stop once a node is this far from the start, m (Fast-Planner ``horizon`` 7)."""
    clearance_m: float = 0.35
    """Smallest allowed ESDF distance along the path, m."""
    collision_check_step_m: float = 0.2
    """Collision samples along a primitive at most this far apart where the coarse
    Lipschitz test is undecided (Fast-Planner checks 5 per primitive), m."""
    max_altitude_m: float | None = 3.5
    """States above this height are rejected, m (keeps the path inside the map window, whose
    default top is 4.05 m; None: no ceiling)."""
    shot_distance_m: float = 2.0
    """Try the one-shot connection from nodes closer than this to the goal, m (Fast-Planner
    tries it within 1 m per axis)."""
    shot_time_scales: tuple[float, ...] = (1.0, 1.5, 2.0)
    """Durations tried for the one-shot, as multiples of the heuristic's optimal time
    (Fast-Planner tries only 1.0; longer ones pass the limits where the optimum is too
    aggressive)."""
    shot_sample_step_s: float = 0.05
    """Time step of the one-shot feasibility and collision check, s."""
    goal_tolerance_m: float = 0.2
    """A node this close to the goal ends the search as reached, m (Fast-Planner: 1 m per
    axis), provided its velocity is within ``goal_velocity_tolerance_mps`` of the goal's."""
    goal_velocity_tolerance_mps: float = 0.5
    """Velocity tolerance of the goal-tolerance termination, m/s."""
    max_expansions: int = 1000
    """Cap on expanded nodes."""
    expansion_batch: int = 8
    """Most nodes popped from the open set and expanded together in one vectorised step. The
    batch starts at 1 (strict best-first, as Fast-Planner) and grows by one every 16 expansions,
    so easy searches stay minimal and hard ones amortise numpy's per-call overhead."""
    time_budget_s: float | None = 0.05
    """Wall-clock cap on the search, s (None: only ``max_expansions``)."""
    path_sample_step_s: float = 0.05
    """Time step of the sampled path in the result, s."""

    def __post_init__(self) -> None:
        positive = (
            "tau_s",
            "initial_max_tau_s",
            "time_weight",
            "heuristic_weight",
            "position_resolution_m",
            "horizon_m",
            "collision_check_step_m",
            "shot_sample_step_s",
            "path_sample_step_s",
        )
        for name in positive:
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite value > 0, got {value!r}")
        for name in (
            "clearance_m",
            "shot_distance_m",
            "goal_tolerance_m",
            "goal_velocity_tolerance_mps",
        ):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite value >= 0, got {value!r}")
        for name, value in (
            ("velocity_resolution_mps", self.velocity_resolution_mps),
            ("time_budget_s", self.time_budget_s),
            ("max_altitude_m", self.max_altitude_m),
        ):
            if value is not None and not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be None or a finite value > 0, got {value!r}")
        if not self.shot_time_scales or not all(
            np.isfinite(scale) and scale > 0 for scale in self.shot_time_scales
        ):
            raise ValueError(
                f"shot_time_scales must be a non-empty tuple of values > 0, "
                f"got {self.shot_time_scales!r}"
            )
        if not (
            isinstance(self.acceleration_levels, int)
            and self.acceleration_levels >= 3
            and self.acceleration_levels % 2 == 1
        ):
            raise ValueError(
                f"acceleration_levels must be an odd int >= 3, got {self.acceleration_levels!r}"
            )
        for name in ("initial_durations", "max_expansions", "expansion_batch"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")


@dataclass(frozen=True, eq=False)
class SearchResult:
    """Outcome of :func:`kinodynamic_search`. The path is piecewise polynomial in time."""

    status: SearchStatus
    times_s: FloatArray
    """(N,) sample times from the start, s (every ``path_sample_step_s`` plus the end)."""
    positions_m: FloatArray
    """(N, 3) sampled path positions, world ENU, m (empty without a path)."""
    velocities_mps: FloatArray
    """(N, 3) sampled velocities, m/s."""
    duration_s: float
    """Total path time, s (0 without a path)."""
    iterations: int
    """Expanded nodes."""
    nodes: int
    """Nodes created."""
    elapsed_ms: float
    """Wall-clock time of the search, ms."""
    segment_coefficients: FloatArray = field(repr=False)
    """(S, 4, 3) per segment p(t) = c0 + c1 t + c2 t² + c3 t³ in local time."""
    segment_durations_s: FloatArray = field(repr=False)
    """(S,) segment durations, s."""

    @property
    def success(self) -> bool:
        """A usable path to the goal or to the horizon was found."""
        return self.status in (SearchStatus.REACHED, SearchStatus.HORIZON)

    @property
    def has_path(self) -> bool:
        """There is a path (also for a partial ``budget_exhausted`` result)."""
        return len(self.segment_durations_s) > 0

    def evaluate(self, times_s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Position (m), velocity (m/s) and acceleration (m/s²), each (M, 3), at ``times_s``.

        Times are clamped to ``[0, duration_s]``. Raises ``ValueError`` when there is no path.
        """
        if not self.has_path:
            raise ValueError(f"the search ended with status {self.status.value!r} and no path")
        t = np.clip(np.atleast_1d(np.asarray(times_s, dtype=float)), 0.0, self.duration_s)
        starts = np.concatenate([[0.0], np.cumsum(self.segment_durations_s)[:-1]])
        segment = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1)
        local = (t - starts[segment])[:, None]
        c = self.segment_coefficients[segment]  # (M, 4, 3)
        position = c[:, 0] + local * (c[:, 1] + local * (c[:, 2] + local * c[:, 3]))
        velocity = c[:, 1] + local * (2 * c[:, 2] + 3 * local * c[:, 3])
        acceleration = 2 * c[:, 2] + 6 * local * c[:, 3]
        return position, velocity, acceleration


def depressed_quartic_real_roots(p: FloatArray, q: FloatArray, r: FloatArray) -> FloatArray:
    """Real roots of ``T⁴ + p T² + q T + r = 0`` for arrays of coefficients (Ferrari).

    Returns:
        (M, 4) roots, NaN where a root is complex.
    """
    # Resolvent cubic 8m³ + 8p m² + (2p² - 8r) m - q² = 0; its largest real root is >= 0.
    a2, a1, a0 = p, p**2 / 4 - r, -(q**2) / 8
    shift = a2 / 3
    pp = a1 - a2**2 / 3
    qq = 2 * a2**3 / 27 - a2 * a1 / 3 + a0
    disc = qq**2 / 4 + pp**3 / 27
    with np.errstate(invalid="ignore", divide="ignore"):
        sq = np.sqrt(np.maximum(disc, 0.0))
        one_real = np.cbrt(-qq / 2 + sq) + np.cbrt(-qq / 2 - sq)
        radius = np.sqrt(np.maximum(-pp / 3, 0.0))
        cos_arg = np.clip(np.where(radius > 0, -qq / 2 / radius**3, 0.0), -1.0, 1.0)
        three_real = 2 * radius * np.cos(np.arccos(cos_arg) / 3)
    m = np.where(disc > 0, one_real, three_real) - shift
    for _ in range(2):  # Newton polish of the cubic root
        value = ((m + a2) * m + a1) * m + a0
        slope = (3 * m + 2 * a2) * m + a1
        m = np.where(np.abs(slope) > 1e-12, m - value / np.where(slope == 0, 1, slope), m)
    m = np.maximum(m, 0.0)
    s = np.sqrt(2 * m)
    roots = np.full((len(p), 4), np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        # (T² + p/2 + m)² = (s T - q/(2s))²  ->  T² ∓ s T + p/2 + m ± q/(2s) = 0.
        general = s > 1e-9 * (1 + np.abs(p))
        safe_s = np.where(general, s, 1.0)
        c_plus = p / 2 + m + q / (2 * safe_s)
        c_minus = p / 2 + m - q / (2 * safe_s)
        d_plus = s**2 - 4 * c_plus
        d_minus = s**2 - 4 * c_minus
        roots[:, 0] = np.where(d_plus >= 0, (s + np.sqrt(d_plus)) / 2, np.nan)
        roots[:, 1] = np.where(d_plus >= 0, (s - np.sqrt(d_plus)) / 2, np.nan)
        roots[:, 2] = np.where(d_minus >= 0, (-s + np.sqrt(d_minus)) / 2, np.nan)
        roots[:, 3] = np.where(d_minus >= 0, (-s - np.sqrt(d_minus)) / 2, np.nan)
        # q = 0: biquadratic T² = (-p ± √(p² - 4r)) / 2.
        bi_disc = p**2 - 4 * r
        z1 = np.where(bi_disc >= 0, (-p + np.sqrt(bi_disc)) / 2, np.nan)
        z2 = np.where(bi_disc >= 0, (-p - np.sqrt(bi_disc)) / 2, np.nan)
        biquadratic = np.stack([np.sqrt(z1), -np.sqrt(z1), np.sqrt(z2), -np.sqrt(z2)], axis=1)
    roots = np.where(general[:, None], roots, biquadratic)
    for _ in range(2):  # Newton polish of the quartic roots
        value = ((roots**2 + p[:, None]) * roots + q[:, None]) * roots + r[:, None]
        slope = (4 * roots**2 + 2 * p[:, None]) * roots + q[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            step = np.where(np.abs(slope) > 1e-12, value / slope, 0.0)
        roots = roots - step
    return roots


def boundary_value_heuristic(
    positions_m: ArrayLike,
    velocities_mps: ArrayLike,
    goal_position_m: ArrayLike,
    goal_velocity_mps: ArrayLike,
    time_weight: float,
    max_velocity_mps: float,
    path_displacement_m: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Closed-form minimum of ``∫‖u‖² dt + w T`` from each state to the goal state.

    For a double integrator from (p0, v0) to (p1, v1) in time T the minimum input energy is
    ``J(T) = 12‖Δp‖²/T³ - 12 (v0+v1)·Δp/T² + 4 (v0·v0 + v0·v1 + v1·v1)/T + w T`` with
    ``Δp = p1 - p0``; its stationary points are the positive roots of the quartic in the module
    docstring. ``T`` is at least ``‖Δp‖∞ / (v_max/2)`` (Fast-Planner's ``t_bar``).

    Args:
        positions_m: (M, 3) state positions, world ENU, m.
        velocities_mps: (M, 3) state velocities, m/s.
        goal_position_m: (3,) goal position, m.
        goal_velocity_mps: (3,) goal velocity, m/s.
        time_weight: w > 0.
        max_velocity_mps: v_max > 0.
        path_displacement_m: (M, 3) optional obstacle-aware displacement
            (:meth:`~jitgym.planning.geodesic.GeodesicField.displacement_m`), m; where it is
            longer than ``Δp`` it replaces it, so a detour costs what a longer flight in the
            detour's direction would (NaN rows: unknown, no change).

    Returns:
        (M,) heuristic cost (with Fast-Planner's tie breaker 1 + 1e-4) and (M,) optimal T, s.
    """
    p0 = np.atleast_2d(np.asarray(positions_m, dtype=float))
    v0 = np.atleast_2d(np.asarray(velocities_mps, dtype=float))
    p1 = np.asarray(goal_position_m, dtype=float)
    v1 = np.asarray(goal_velocity_mps, dtype=float)
    dp = p1 - p0
    if path_displacement_m is not None:
        # Where the obstacle-aware path is longer than the straight line, its length along the
        # direction it leaves in stands in for Δp.
        straight = np.sum(dp * dp, axis=1)
        detour = np.sum(path_displacement_m * path_displacement_m, axis=1)
        use = np.isfinite(detour) & (detour > straight)
        dp = np.where(use[:, None], path_displacement_m, dp)
    dp2 = np.sum(dp * dp, axis=1)
    b = np.sum((v0 + v1) * dp, axis=1)
    c = np.sum(v0 * v0 + v0 * v1, axis=1) + float(v1 @ v1)
    # w T⁴ + c3 T² + c2 T + c1 = 0 with c3 = -4c, c2 = 24b, c1 = -36‖Δp‖².
    roots = depressed_quartic_real_roots(
        -4 * c / time_weight, 24 * b / time_weight, -36 * dp2 / time_weight
    )
    t_bar = np.max(np.abs(dp), axis=1) / (0.5 * max_velocity_mps)
    lower = np.maximum(t_bar, 1e-6)
    candidates = np.concatenate([roots, lower[:, None]], axis=1)
    candidates = np.where(candidates >= lower[:, None], candidates, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = candidates
        cost = (
            12 * dp2[:, None] / t**3 - 12 * b[:, None] / t**2 + 4 * c[:, None] / t + time_weight * t
        )
    cost = np.where(np.isnan(cost), np.inf, cost)
    best = np.argmin(cost, axis=1)
    rows = np.arange(len(p0))
    return _TIE_BREAKER * cost[rows, best], candidates[rows, best]


class _Tree:
    """Search nodes in growable arrays."""

    _FIELDS = (
        "state",
        "g",
        "f",
        "h",
        "time_to_goal",
        "parent",
        "input",
        "duration",
        "closed",
        "open",
        "key",
        "margin",
    )

    def __init__(self, capacity: int) -> None:
        self.size = 0
        self.state = np.empty((capacity, 6))
        self.g = np.empty(capacity)
        self.f = np.empty(capacity)
        self.h = np.empty(capacity)
        self.time_to_goal = np.empty(capacity)
        self.parent = np.empty(capacity, dtype=np.int64)
        self.input = np.empty((capacity, 3))
        self.duration = np.empty(capacity)
        self.closed = np.zeros(capacity, dtype=bool)
        self.open = np.zeros(capacity, dtype=bool)
        self.key = np.empty(capacity, dtype=np.int64)
        self.margin = np.empty(capacity)

    def reserve(self, extra: int) -> None:
        needed = self.size + extra
        if needed <= len(self.g):
            return
        capacity = max(needed, 2 * len(self.g))
        for name in self._FIELDS:
            old = getattr(self, name)
            new = np.zeros((capacity,) + old.shape[1:], dtype=old.dtype)
            new[: self.size] = old[: self.size]
            setattr(self, name, new)


class _Search:
    """One search; :func:`kinodynamic_search` is the public entry point."""

    def __init__(
        self,
        local_map: LocalMap,
        start: FloatArray,
        start_acceleration: FloatArray,
        goal: FloatArray,
        limits: DynamicLimits,
        config: KinodynamicSearchConfig,
    ) -> None:
        self.map = local_map
        self.start = start
        a_max = limits.max_acceleration_mps2
        self.start_acceleration = np.minimum(np.maximum(start_acceleration, -a_max), a_max)
        self.goal = goal
        self.limits = limits
        self.cfg = config
        levels = np.linspace(-a_max, a_max, config.acceleration_levels)
        self.inputs = np.stack(np.meshgrid(levels, levels, levels, indexing="ij"), -1).reshape(
            -1, 3
        )
        self.initial_durations = (
            np.arange(1, config.initial_durations + 1)
            * config.initial_max_tau_s
            / config.initial_durations
        )
        self.start_index = np.floor(start / config.position_resolution_m).astype(np.int64)
        self.start_clearance = float("inf")
        self.index: dict[int, int] = {}
        self.geodesic: GeodesicField | None = None
        # A vehicle already above the ceiling may stay at its height.
        self.ceiling_m = (
            None if config.max_altitude_m is None else max(config.max_altitude_m, float(start[2]))
        )

    def path_displacement(self, positions: FloatArray) -> FloatArray | None:
        """Obstacle-aware displacement to the goal (M, 3), m, or None when not configured."""
        return None if self.geodesic is None else self.geodesic.displacement_m(positions)

    def keys(self, states: FloatArray) -> NDArray[np.int64]:
        """(M,) integer hash of states (M, 6): position cell relative to the start (12 bits per
        axis) and, when configured, velocity cell (8 bits per axis)."""
        cfg = self.cfg
        top = (1 << _POSITION_BITS) - 1
        index = np.floor(states[:, :3] / cfg.position_resolution_m).astype(np.int64)
        index = np.minimum(np.maximum(index - self.start_index + (top + 1) // 2, 0), top)
        key = (index[:, 0] << (2 * _POSITION_BITS)) | (index[:, 1] << _POSITION_BITS) | index[:, 2]
        if cfg.velocity_resolution_mps is not None:
            top_v = (1 << _VELOCITY_BITS) - 1
            vel = np.floor(states[:, 3:] / cfg.velocity_resolution_mps).astype(np.int64)
            vel = np.minimum(np.maximum(vel + (top_v + 1) // 2, 0), top_v)
            key = (
                (key << (3 * _VELOCITY_BITS))
                | (vel[:, 0] << (2 * _VELOCITY_BITS))
                | (vel[:, 1] << _VELOCITY_BITS)
                | vel[:, 2]
            )
        return key

    def margins(self, points: FloatArray) -> FloatArray:
        """(M, S) ESDF distance minus the required clearance at ``points`` (M, S, 3), m.

        Near a start that is already closer than ``clearance_m`` the requirement is relaxed to
        ``d_start + 0.5 * (distance travelled from the start)`` so the vehicle may move away.
        """
        m, s, _ = points.shape
        distance = self.map.distance(points.reshape(-1, 3)).reshape(m, s)
        if self.ceiling_m is not None:
            distance = np.where(points[..., 2] > self.ceiling_m, -np.inf, distance)
        if self.start_clearance >= self.cfg.clearance_m:
            return distance - self.cfg.clearance_m
        offset = points - self.start
        travelled = np.sqrt(np.sum(offset * offset, axis=-1))
        required = np.minimum(
            self.cfg.clearance_m, self.start_clearance + _ESCAPE_SLOPE * travelled
        )
        return distance - required

    def collision_free(self, points: FloatArray) -> NDArray[np.bool_]:
        """(M,) whether all samples of each row of ``points`` (M, S, 3) keep the clearance."""
        return np.all(self.margins(points) >= 0, axis=1)

    def primitives_free(
        self,
        parent_state: FloatArray,
        parent_margin: FloatArray,
        inputs: FloatArray,
        durations: FloatArray,
        end_velocity: FloatArray,
    ) -> tuple[NDArray[np.bool_], FloatArray]:
        """Collision check of M primitives, coarse first, fine only where undecided.

        The ESDF is 1-Lipschitz, so an arc between two samples whose margins both exceed half the
        arc length is free. Coarse samples at thirds of each primitive (plus the parent, whose
        margin is known) decide most primitives; the rest are sampled every
        ``collision_check_step_m``.

        Returns:
            (M,) free flags and (M,) margin at each primitive's end, m.
        """

        def sample(fractions: FloatArray, rows: slice | NDArray[np.bool_]) -> FloatArray:
            ts = (durations[rows, None] * fractions)[..., None]
            state = parent_state[rows]
            return state[:, None, :3] + state[:, None, 3:] * ts + 0.5 * inputs[rows, None] * ts**2

        everything = slice(None)
        margin = self.margins(
            sample(np.arange(1, _COARSE_SAMPLES + 1) / _COARSE_SAMPLES, everything)
        )
        # Speed along a constant-acceleration primitive is convex in time: ends bound it.
        speed = np.maximum(
            np.linalg.norm(parent_state[:, 3:], axis=1), np.linalg.norm(end_velocity, axis=1)
        )
        length = speed * durations
        relax = 1.0 if self.start_clearance >= self.cfg.clearance_m else 1.0 + _ESCAPE_SLOPE
        half_gap = relax * length / (2 * _COARSE_SAMPLES)
        chain = np.concatenate([parent_margin[:, None], margin], axis=1)
        hit = np.any(margin < 0, axis=1)
        safe = np.all(np.minimum(chain[:, :-1], chain[:, 1:]) >= half_gap[:, None], axis=1)
        free = ~hit & safe
        undecided = ~hit & ~safe
        if np.any(undecided):
            n_fine = int(
                np.clip(np.ceil(np.max(length[undecided]) / self.cfg.collision_check_step_m), 2, 40)
            )
            fine = self.margins(sample(np.arange(1, n_fine + 1) / n_fine, undecided))
            free[undecided] = np.all(fine >= 0, axis=1)
        return free, margin[:, -1]

    def one_shot(
        self, state: FloatArray, goal_velocity: FloatArray, duration: float
    ) -> FloatArray | None:
        """(4, 3) cubic coefficients to the goal state, or None if infeasible or in collision."""
        if not (np.isfinite(duration) and duration > 1e-3):
            return None
        p0, v0, v1 = state[:3], state[3:], goal_velocity
        dp = self.goal - p0
        t = duration
        # p(t) = p0 + v0 t + c2 t² + c3 t³ with p(T) = p1, v(T) = v1.
        c3 = (-2 * dp + (v0 + v1) * t) / t**3
        c2 = (3 * dp - (2 * v0 + v1) * t) / t**2
        n = max(10, int(np.ceil(t / self.cfg.shot_sample_step_s)) + 1)
        ts = np.linspace(0.0, t, n)[:, None]
        velocity = v0 + 2 * c2 * ts + 3 * c3 * ts**2
        acceleration = 2 * c2 + 6 * c3 * ts
        limits = self.limits
        if np.any(limits.magnitude(velocity) > limits.max_velocity_mps * (1 + 1e-6)):
            return None
        if np.any(limits.magnitude(acceleration) > limits.max_acceleration_mps2 * (1 + 1e-6)):
            return None
        position = p0 + v0 * ts + c2 * ts**2 + c3 * ts**3
        if not self.collision_free(position[None])[0]:
            return None
        return np.stack([p0, v0, c2, c3])

    def expand(
        self, tree: _Tree, nodes: NDArray[np.int64], first: bool, goal_velocity: FloatArray
    ) -> int:
        """Expand ``nodes`` together; returns the number of children inserted or improved."""
        cfg, limits = self.cfg, self.limits
        if first:
            inputs = np.repeat(self.start_acceleration[None], len(self.initial_durations), 0)
            durations = self.initial_durations
        else:
            inputs = self.inputs
            durations = np.full(len(inputs), cfg.tau_s)
        n_inputs = len(inputs)
        states = tree.state[nodes]  # (B, 6)
        tau = durations[:, None]
        position = states[:, None, :3] + states[:, None, 3:] * tau + 0.5 * inputs * tau**2
        velocity = states[:, None, 3:] + inputs * tau
        children = np.concatenate([position, velocity], axis=2).reshape(-1, 6)
        parent = np.repeat(nodes, n_inputs)
        which = np.tile(np.arange(n_inputs), len(nodes))
        # Velocity limit (the velocity is linear along a primitive: its ends bound it).
        keep = limits.magnitude(children[:, 3:]) <= limits.max_velocity_mps * (1 + 1e-9)
        keys = self.keys(children)
        keep &= keys != tree.key[parent]  # a child must leave its parent's cell
        if not np.any(keep):
            return 0
        children, keys, parent, which = children[keep], keys[keep], parent[keep], which[keep]
        existing = np.fromiter(
            (self.index.get(k, -1) for k in keys.tolist()), dtype=np.int64, count=len(keys)
        )
        keep = (existing < 0) | ~tree.closed[np.maximum(existing, 0)]
        if not np.any(keep):
            return 0
        children, keys, parent, which, existing = (
            children[keep],
            keys[keep],
            parent[keep],
            which[keep],
            existing[keep],
        )
        tau = durations[which]
        free, end_margin = self.primitives_free(
            tree.state[parent], tree.margin[parent], inputs[which], tau, children[:, 3:]
        )
        if not np.any(free):
            return 0
        children, keys, parent, which, existing, tau, end_margin = (
            children[free],
            keys[free],
            parent[free],
            which[free],
            existing[free],
            tau[free],
            end_margin[free],
        )
        h, time_to_goal = boundary_value_heuristic(
            children[:, :3],
            children[:, 3:],
            self.goal,
            goal_velocity,
            cfg.time_weight,
            limits.max_velocity_mps,
            self.path_displacement(children[:, :3]),
        )
        u = inputs[which]
        g = tree.g[parent] + (np.sum(u * u, axis=1) + cfg.time_weight) * tau
        f = g + cfg.heuristic_weight * h
        # Several children in one cell: keep the lowest f (Fast-Planner, per parent).
        order = np.lexsort((f, keys))
        sorted_keys = keys[order]
        pick = order[np.r_[True, sorted_keys[1:] != sorted_keys[:-1]]]
        is_new = existing[pick] < 0
        better = ~is_new & (g[pick] < tree.g[np.maximum(existing[pick], 0)])
        new = pick[is_new]
        updated = pick[better]
        tree.reserve(len(new))
        ids = np.arange(tree.size, tree.size + len(new))
        tree.size += len(new)
        targets = np.concatenate([ids, existing[updated]])
        rows = np.concatenate([new, updated])
        tree.state[targets] = children[rows]
        tree.g[targets] = g[rows]
        tree.f[targets] = f[rows]
        tree.h[targets] = h[rows]
        tree.time_to_goal[targets] = time_to_goal[rows]
        tree.parent[targets] = parent[rows]
        tree.input[targets] = u[rows]
        tree.duration[targets] = tau[rows]
        tree.key[targets] = keys[rows]
        tree.margin[targets] = end_margin[rows]
        tree.open[targets] = True
        self.index.update(zip(keys[new].tolist(), ids.tolist(), strict=True))
        return len(rows)

    def run(
        self, start_velocity: FloatArray, goal_velocity: FloatArray, use_start_acceleration: bool
    ) -> SearchResult:
        cfg = self.cfg
        t_begin = time.perf_counter()
        deadline = t_begin + cfg.time_budget_s if cfg.time_budget_s is not None else np.inf
        start_state = np.concatenate([self.start, start_velocity])
        distance = float(self.map.distance(self.start[None])[0])
        if distance <= 0:
            return _result(SearchStatus.START_IN_COLLISION, None, 0, 0, t_begin, cfg)
        self.start_clearance = distance
        tree = _Tree(4096)
        if cfg.geodesic_heuristic:
            self.geodesic = GeodesicField(self.map, self.goal, cfg.clearance_m, self.ceiling_m)
        h0, t0 = boundary_value_heuristic(
            self.start[None],
            start_velocity[None],
            self.goal,
            goal_velocity,
            cfg.time_weight,
            self.limits.max_velocity_mps,
            self.path_displacement(self.start[None]),
        )
        tree.size = 1
        tree.state[0] = start_state
        tree.g[0], tree.h[0], tree.time_to_goal[0] = 0.0, h0[0], t0[0]
        tree.f[0] = cfg.heuristic_weight * h0[0]
        tree.parent[0] = -1
        tree.key[0] = self.keys(start_state[None])[0]
        tree.margin[0] = max(distance - self.cfg.clearance_m, 0.0)
        self.index = {int(tree.key[0]): 0}
        tree.open[0] = True
        best_node, iterations = 0, 0
        first = True
        while True:
            # Open set: the lowest-f open nodes, found with a partial sort (numpy; cheaper than
            # a heap push per child when hundreds of children arrive per batch).
            open_nodes = np.flatnonzero(tree.open[: tree.size])
            if len(open_nodes) == 0:
                break
            # Strict best-first while the search is easy; batches once it has to explore.
            batch_size = min(cfg.expansion_batch, 1 + iterations // _BATCH_RAMP, len(open_nodes))
            scores = tree.f[open_nodes]
            if batch_size < len(open_nodes):
                pick = np.argpartition(scores, batch_size - 1)[:batch_size]
                open_nodes, scores = open_nodes[pick], scores[pick]
            batch = open_nodes[np.argsort(scores, kind="stable")][:batch_size]
            for node in batch.tolist():
                position = tree.state[node, :3]
                to_goal = float(np.linalg.norm(position - self.goal))
                status = None
                shot, shot_time = None, 0.0
                if to_goal <= cfg.shot_distance_m:
                    for scale in cfg.shot_time_scales:
                        shot_time = max(float(tree.time_to_goal[node]) * scale, _MIN_SHOT_S)
                        shot = self.one_shot(tree.state[node], goal_velocity, shot_time)
                        if shot is not None:
                            status = SearchStatus.REACHED
                            break
                if (
                    status is None
                    and node > 0
                    and to_goal <= cfg.goal_tolerance_m
                    and np.linalg.norm(tree.state[node, 3:] - goal_velocity)
                    <= cfg.goal_velocity_tolerance_mps
                ):
                    status = SearchStatus.REACHED
                if status is None and np.linalg.norm(position - self.start) >= cfg.horizon_m:
                    status = SearchStatus.HORIZON
                if status is not None:
                    path = _extract(tree, node, shot, shot_time)
                    return _result(status, path, iterations, tree.size, t_begin, cfg)
                if tree.h[node] < tree.h[best_node]:
                    best_node = node
            tree.open[batch] = False
            tree.closed[batch] = True
            if iterations >= cfg.max_expansions or time.perf_counter() > deadline:
                path = _extract(tree, best_node, None, 0.0) if best_node > 0 else None
                return _result(
                    SearchStatus.BUDGET_EXHAUSTED, path, iterations, tree.size, t_begin, cfg
                )
            iterations += len(batch)
            inserted = 0
            if first and use_start_acceleration:
                inserted = self.expand(tree, batch, True, goal_velocity)
            if inserted == 0 and first:
                # Also when holding the start acceleration leads nowhere (e.g. hovering).
                self.expand(tree, batch, False, goal_velocity)
            elif not first:
                self.expand(tree, batch, False, goal_velocity)
            first = False
        path = _extract(tree, best_node, None, 0.0) if best_node > 0 else None
        return _result(SearchStatus.NO_PATH, path, iterations, tree.size, t_begin, cfg)


def _extract(
    tree: _Tree, node: int, shot: FloatArray | None, shot_duration: float
) -> tuple[FloatArray, FloatArray]:
    """Segment coefficients (S, 4, 3) and durations (S,) from the root to ``node`` (+ shot)."""
    chain = []
    while tree.parent[node] >= 0:
        chain.append(node)
        node = int(tree.parent[node])
    chain.reverse()
    coefficients = np.zeros((len(chain) + (shot is not None), 4, 3))
    durations = np.zeros(len(coefficients))
    for i, child in enumerate(chain):
        parent_state = tree.state[tree.parent[child]]
        coefficients[i, 0] = parent_state[:3]
        coefficients[i, 1] = parent_state[3:]
        coefficients[i, 2] = 0.5 * tree.input[child]
        durations[i] = tree.duration[child]
    if shot is not None:
        coefficients[-1] = shot
        durations[-1] = shot_duration
    return coefficients, durations


def _result(
    status: SearchStatus,
    path: tuple[FloatArray, FloatArray] | None,
    iterations: int,
    nodes: int,
    t_begin: float,
    config: KinodynamicSearchConfig,
) -> SearchResult:
    if path is None or len(path[1]) == 0:
        coefficients, durations = np.zeros((0, 4, 3)), np.zeros(0)
    else:
        coefficients, durations = path
    duration = float(np.sum(durations))
    empty = SearchResult(
        status=status,
        times_s=np.zeros(0),
        positions_m=np.zeros((0, 3)),
        velocities_mps=np.zeros((0, 3)),
        duration_s=duration,
        iterations=iterations,
        nodes=nodes,
        elapsed_ms=(time.perf_counter() - t_begin) * 1e3,
        segment_coefficients=coefficients,
        segment_durations_s=durations,
    )
    if not empty.has_path:
        return empty
    times = np.append(np.arange(0.0, duration, config.path_sample_step_s), duration)
    positions, velocities, _ = empty.evaluate(times)
    return SearchResult(
        status=status,
        times_s=times,
        positions_m=positions,
        velocities_mps=velocities,
        duration_s=duration,
        iterations=iterations,
        nodes=nodes,
        elapsed_ms=empty.elapsed_ms,
        segment_coefficients=coefficients,
        segment_durations_s=durations,
    )


def _vector3(value: ArrayLike, name: str) -> FloatArray:
    vector = np.asarray(value, dtype=float)
    if vector.shape != (3,) or not np.all(np.isfinite(vector)):
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    return vector


def kinodynamic_search(
    local_map: LocalMap,
    start_position_m: ArrayLike,
    start_velocity_mps: ArrayLike,
    start_acceleration_mps2: ArrayLike,
    goal_position_m: ArrayLike,
    goal_velocity_mps: ArrayLike = (0.0, 0.0, 0.0),
    limits: DynamicLimits | None = None,
    config: KinodynamicSearchConfig | None = None,
    use_start_acceleration: bool = True,
) -> SearchResult:
    """Search a dynamically feasible, collision-free path from the start state to the goal.

    Args:
        local_map: ESDF to check collisions against.
        start_position_m, start_velocity_mps, start_acceleration_mps2: (3,) vehicle state,
            world ENU, m, m/s, m/s².
        goal_position_m, goal_velocity_mps: (3,) goal state, m and m/s.
        limits: velocity and acceleration limits (defaults when None).
        config: search parameters (defaults when None).
        use_start_acceleration: first expansion holds the start acceleration (Fast-Planner's
            ``init`` search); otherwise all inputs are expanded from the start.

    Returns:
        A :class:`SearchResult`; failure is reported in ``status``, never raised. Bad argument
        shapes raise ``ValueError``.
    """
    limits = limits if limits is not None else DynamicLimits()
    config = config if config is not None else KinodynamicSearchConfig()
    start = _vector3(start_position_m, "start_position_m")
    velocity = _vector3(start_velocity_mps, "start_velocity_mps")
    acceleration = _vector3(start_acceleration_mps2, "start_acceleration_mps2")
    goal = _vector3(goal_position_m, "goal_position_m")
    goal_velocity = _vector3(goal_velocity_mps, "goal_velocity_mps")
    search = _Search(local_map, start, acceleration, goal, limits, config)
    return search.run(velocity, goal_velocity, use_start_acceleration)
