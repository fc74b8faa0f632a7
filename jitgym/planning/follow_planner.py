"""Follow planner: keep a walking person at the follow distance with Fast-Planner-style replanning.

This is the part of the planner baseline (issue 6) that sits on top of :func:`replan`. Per
control step (:meth:`FollowPlanner.step`) it

1. **maps**: inserts the LiDAR scan (world points) into a sliding :class:`OccupancyGrid`
   (``memory_frames`` scans), keeping the target and the other tracked people out of it: their
   points are excluded and they come back as :class:`DynamicObstacle` cylinders with a safety
   margin;
2. **chooses a goal**: ``follow_distance_m`` behind the target's position predicted
   ``prediction_horizon_s`` ahead by the Kalman velocity, at ``follow_height_m``
   (:func:`follow_goal`; "behind" is opposite the target's velocity when it walks faster than
   ``moving_speed_threshold_mps``, else along the current drone–target line, low-passed with
   ``behind_time_constant_s``). A blocked goal is moved by the core's free-goal search;
3. **replans** at ``replan_period_s`` and on triggers (:class:`ReplanReason`): the goal moved by
   more than ``goal_moved_threshold_m``, the remaining trajectory passes within
   ``collision_trigger_m`` of an obstacle in the updated map, the trajectory is about to end,
   the vehicle is off the trajectory, the previous attempt failed, or the mode changed;
4. **tracks** the trajectory: world velocity = trajectory velocity at ``t + lookahead`` plus
   ``position_gain_per_s`` × position error; yaw rate = ``yaw_gain_per_s`` × the error to the
   yaw that points the body x axis at the target estimate, plus the bearing rate as
   feed-forward.

Without a valid target estimate it flies (at most ``lost_max_velocity_mps``) towards the last
estimate moved on by its velocity for up to ``lost_prediction_s``, stopping
``follow_distance_m`` short of it and looking at it; once that prediction is frozen and
reached it turns on the spot at ``search_yaw_rate_radps`` to look for the target
(:attr:`FollowMode.SEARCH`). With no estimate ever, it holds position and turns
(:attr:`FollowMode.HOLD`).

Inputs are what a real drone has (:class:`FollowInputs`: odometry, LiDAR points, the fused
estimate, other people's positions from the tracks); no ground truth. World ENU (x east,
y north, z up), metres, seconds, radians (yaw from +x towards +y). Ground at z = 0.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from enum import Enum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from jitgym.perception.fusion import lidar_points_in_box, range_clusters
from jitgym.planning.bspline import UniformBspline, fit_bspline
from jitgym.planning.bspline_optimizer import BsplineOptimizerConfig
from jitgym.planning.esdf import DynamicObstacle, LocalMap, LocalMapConfig, OccupancyGrid
from jitgym.planning.kinodynamic_search import KinodynamicSearchConfig
from jitgym.planning.limits import DynamicLimits
from jitgym.planning.trajectory import (
    PlannedTrajectory,
    ReplanConfig,
    ReplanResult,
    ReplanStatus,
    find_free_goal,
    replan,
)
from jitgym.sensors.camera import Camera
from jitgym.types import CameraPose, Track

FloatArray = NDArray[np.float64]


def _check(name: str, value: float, low: float = 0.0, strict: bool = True) -> None:
    ok = np.isfinite(value) and (value > low if strict else value >= low)
    if not ok:
        sign = ">" if strict else ">="
        raise ValueError(f"{name} must be a finite value {sign} {low}, got {value!r}")


def _vector3(value: ArrayLike, name: str) -> FloatArray:
    array = np.asarray(value, dtype=float).reshape(-1)
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    return array


def _wrap(angle_rad: float) -> float:
    """Angle wrapped to [-π, π), rad."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def default_follow_replan_config() -> ReplanConfig:
    """The core's pipeline with the follow planner's settings.

    Changes from :class:`ReplanConfig`'s defaults, and why:

    - limits: the core's (Fast-Planner's) 3 m/s and 2 m/s² per axis. (The Euclidean ``"norm"``
      metric would keep a diagonal path within the env's ±3 m/s yaw-frame velocity, but the
      search's inputs are a per-axis cube, so its paths then break the limits and time
      reallocation stretches them into slow plans; the policy scales a too-fast horizontal
      command down as a whole instead.)
    - search: no wall-clock budget (``time_budget_s=None``, capped by ``max_expansions`` = 600
      instead) so that an episode is a function of its seed, not of the machine's load;
      clearance 0.5 m (the drone's collision radius is 0.26 m; the map cell is 0.15 m);
    - optimiser: clearance d0 0.8 m; replan rejects trajectories closer than 0.4 m.
    """
    return ReplanConfig(
        limits=DynamicLimits(max_velocity_mps=3.0, max_acceleration_mps2=2.0, metric="axis"),
        search=KinodynamicSearchConfig(
            clearance_m=0.5, time_budget_s=None, max_expansions=600, max_altitude_m=3.5
        ),
        optimizer=BsplineOptimizerConfig(clearance_m=0.8),
        min_clearance_m=0.4,
    )


@dataclass(frozen=True)
class FollowPlannerConfig:
    """Settings of :class:`FollowPlanner` (world ENU, m, s, rad)."""

    follow_distance_m: float = 4.0
    """Horizontal distance to keep from the target, m (the env's ``follow_distance_m``)."""
    follow_height_m: float = 3.0
    """Flight height above the ground, m (the env's ``follow_height_m``)."""
    prediction_horizon_s: float = 1.0
    """The goal is placed behind the target's position predicted this far ahead, s."""
    direct_horizons_s: tuple[float, ...] = (1.0, 1.5, 2.0, 2.5, 3.0, 4.0)
    """Durations tried for the time-consistent direct connection, s: for each ``T`` the goal is
    predicted ``T`` ahead and reached in exactly ``T`` (see :func:`direct_connection`); the first
    that is collision-free and within the limits is flown. Empty: always search."""
    moving_speed_threshold_mps: float = 0.3
    """Above this horizontal target speed "behind" is opposite its velocity, m/s; below it,
    along the current drone–target line."""
    behind_time_constant_s: float = 0.8
    """Time constant of the low-pass on the behind direction, s (0: no filtering). Without it a
    sharp turn of the target swings the goal around the follow circle in one step."""
    replan_period_s: float = 0.5
    """Fixed replanning period, s."""
    goal_moved_threshold_m: float = 1.0
    """Replan early when the goal moved this far from the one planned to, m."""
    collision_trigger_m: float = 0.4
    """Replan when the remaining trajectory passes closer than this (drone centre to obstacle
    surface) to an occupied cell or a person, m: the 0.26 m drone radius plus 0.14 m."""
    collision_check_horizon_s: float = 3.0
    """How much of the remaining trajectory the collision trigger checks, s."""
    collision_check_step_s: float = 0.1
    """Time step of the collision trigger's samples, s."""
    stale_margin_s: float = 0.3
    """Replan when less than this of the trajectory remains, s."""
    max_tracking_error_m: float = 1.0
    """Replan from the odometry state (not from the reference) when the vehicle is farther than
    this from the reference, m."""
    velocity_lookahead_s: float = 0.5
    """The velocity feed-forward is the trajectory velocity this far ahead, s. Longer than the
    0.1 s control period because the cascade's velocity loop lags its setpoint: in the
    ``aggressive`` scenario 0.5 s halved the mean distance error against 0.1 s (0.84 vs 1.59 m
    over 10 seeds); 0.7 s was worse again."""
    yaw_lookahead_s: float = 0.1
    """The yaw points at the target estimate predicted this far ahead, s (one control period)."""
    position_gain_per_s: float = 1.5
    """Position-error feedback gain, 1/s."""
    max_position_correction_mps: float = 1.0
    """Cap on the feedback term, m/s."""
    yaw_gain_per_s: float = 2.5
    """Yaw-error feedback gain, 1/s."""
    max_yaw_rate_radps: float = math.pi / 2
    """Largest commanded yaw rate, rad/s (the env's 90 °/s)."""
    search_yaw_rate_radps: float = 0.6
    """Yaw rate of the search turn (and while holding with no estimate ever seen), rad/s."""
    lost_prediction_s: float = 3.0
    """A lost target is looked for at its last estimate moved on by its velocity for at most
    this long, s; after that the prediction is frozen and the drone turns on the spot
    (``search_yaw_rate_radps``) to look for it."""
    lost_max_velocity_mps: float = 1.0
    """Speed limit while the target is lost (flying on memory, not on a fresh goal), m/s."""
    lost_max_acceleration_mps2: float = 1.0
    """Acceleration limit while the target is lost, m/s²."""
    target_radius_m: float = 0.35
    """Radius of the target's body cylinder whose LiDAR points are kept out of the static map, m
    (plus ``target_std_factor`` × its position std)."""
    target_view_radius_m: float = 1.5
    """Radius of the target's keep-out when planning (a cylinder up to the map's top), m. With
    the safety margin and the search clearance the drone stays >= 2.3 m from the target
    horizontally, where the camera (down to ≈49° below the horizon) still sees it from 3 m."""
    target_std_factor: float = 1.0
    """Inflate the target's radius by this many horizontal position standard deviations."""
    max_target_inflation_m: float = 0.5
    """Cap on that inflation, m."""
    person_height_m: float = 2.0
    """Height of the person cylinders (ground to top), m (people here are 1.55–1.9 m tall)."""
    target_safety_margin_m: float = 0.3
    """Safety margin around the target's keep-out, m."""
    person_radius_m: float = 0.35
    """Radius of the other tracked people's cylinders, m."""
    person_safety_margin_m: float = 0.3
    """Safety margin around the other people, m."""
    map: LocalMapConfig = field(default_factory=LocalMapConfig)
    """Local map window, resolution and scan memory."""
    replan: ReplanConfig = field(default_factory=default_follow_replan_config)
    """The core pipeline's settings (:func:`default_follow_replan_config`)."""

    def __post_init__(self) -> None:
        for name in (
            "follow_distance_m",
            "follow_height_m",
            "replan_period_s",
            "goal_moved_threshold_m",
            "collision_trigger_m",
            "collision_check_horizon_s",
            "collision_check_step_s",
            "max_tracking_error_m",
            "max_yaw_rate_radps",
            "lost_max_velocity_mps",
            "lost_max_acceleration_mps2",
            "target_radius_m",
            "target_view_radius_m",
            "person_height_m",
            "person_radius_m",
        ):
            _check(name, getattr(self, name))
        if not all(np.isfinite(h) and h > 0 for h in self.direct_horizons_s):
            raise ValueError(
                "direct_horizons_s must hold finite durations > 0 s, "
                f"got {self.direct_horizons_s!r}"
            )
        for name in (
            "prediction_horizon_s",
            "moving_speed_threshold_mps",
            "behind_time_constant_s",
            "stale_margin_s",
            "velocity_lookahead_s",
            "yaw_lookahead_s",
            "position_gain_per_s",
            "max_position_correction_mps",
            "yaw_gain_per_s",
            "search_yaw_rate_radps",
            "lost_prediction_s",
            "target_std_factor",
            "max_target_inflation_m",
            "target_safety_margin_m",
            "person_safety_margin_m",
        ):
            _check(name, getattr(self, name), strict=False)
        top = self.map.z_min_m + self.map.size_z_m
        if not self.map.ground_height_m < self.follow_height_m < top:
            raise ValueError(
                f"follow_height_m={self.follow_height_m} must lie inside the map's height band "
                f"({self.map.ground_height_m}, {top}) m"
            )


# ---- inputs and outputs -------------------------------------------------------------------------


@dataclass(frozen=True)
class TargetState:
    """The fused target estimate as the planner uses it (world ENU)."""

    position_m: tuple[float, float, float]
    """Estimated body centre, m."""
    velocity_mps: tuple[float, float, float]
    """Estimated velocity, m/s."""
    position_std_m: float = 0.0
    """Horizontal position standard deviation (the larger of x and y), m."""

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "position_m", tuple(_vector3(self.position_m, "position_m").tolist())
        )
        object.__setattr__(
            self, "velocity_mps", tuple(_vector3(self.velocity_mps, "velocity_mps").tolist())
        )
        _check("position_std_m", self.position_std_m, strict=False)


@dataclass(frozen=True, eq=False)
class FollowInputs:
    """What the drone knows at one control step."""

    time_s: float
    """Clock of the sensors, s."""
    position_m: FloatArray
    """(3,) odometry position, world ENU, m."""
    velocity_mps: FloatArray
    """(3,) odometry velocity, world ENU, m/s."""
    yaw_rad: float
    """Odometry yaw, rad."""
    lidar_points_m: FloatArray
    """(N, 3) this scan's LiDAR hits, world ENU, m."""
    target: TargetState | None
    """The fused target estimate; None when the filter is not initialised."""
    people_m: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    """(K, 3) positions of other tracked people (e.g. :func:`people_from_tracks`), m."""

    def __post_init__(self) -> None:
        if not np.isfinite(self.time_s):
            raise ValueError(f"time_s must be finite, got {self.time_s!r}")
        object.__setattr__(self, "position_m", _vector3(self.position_m, "position_m"))
        object.__setattr__(self, "velocity_mps", _vector3(self.velocity_mps, "velocity_mps"))
        if not np.isfinite(self.yaw_rad):
            raise ValueError(f"yaw_rad must be finite, got {self.yaw_rad!r}")
        points = np.asarray(self.lidar_points_m, dtype=float).reshape(-1, 3)
        object.__setattr__(self, "lidar_points_m", points)
        people = np.asarray(self.people_m, dtype=float).reshape(-1, 3)
        object.__setattr__(self, "people_m", people)


class FollowMode(str, Enum):
    """What the planner is doing."""

    FOLLOW = "follow"
    """Following a valid target estimate."""
    SEARCH = "search"
    """The estimate is lost: flying slowly towards its last prediction and turning to look."""
    HOLD = "hold"
    """No estimate has ever been seen: holding position and turning."""
    GOTO = "goto"
    """Flying to a goal given by the caller (:meth:`FollowPlanner.step` ``goal_m``)."""


class ReplanReason(str, Enum):
    """Why a replan was started."""

    INITIAL = "initial"
    PERIOD = "period"
    GOAL_MOVED = "goal_moved"
    COLLISION_AHEAD = "collision_ahead"
    STALE = "stale"
    OFF_TRAJECTORY = "off_trajectory"
    RETRY = "retry"
    MODE_CHANGE = "mode_change"


@dataclass(frozen=True, eq=False)
class FollowCommand:
    """Output of one :meth:`FollowPlanner.step`."""

    velocity_mps: FloatArray
    """(3,) velocity setpoint, world ENU, m/s."""
    yaw_rate_radps: float
    """Yaw-rate setpoint, rad/s (counter-clockwise positive)."""
    mode: FollowMode
    goal_m: FloatArray | None
    """(3,) the goal of this step, m (None when holding)."""
    replan_reason: ReplanReason | None
    """Why a replan ran this step (None: none ran)."""
    replan_status: str | None
    """Outcome of that replan: ``"direct"`` (the time-consistent direct connection was flown) or
    the core's :class:`ReplanStatus` value (``"success"``, ``"goal_blocked"``, …)."""
    step_ms: float
    """Wall-clock time of the whole step (map update, checks, replan, tracking), ms."""
    map_ms: float
    """Of that, building the ESDF snapshot, ms (0 without a replan)."""
    replan_ms: float
    """Of that, :func:`replan` (search to trajectory), ms (0 without a replan)."""


@dataclass(frozen=True)
class StepRecord:
    """Timing and outcome of one step, kept in :attr:`FollowPlanner.records`."""

    time_s: float
    mode: str
    replan_reason: str | None
    replan_status: str | None
    step_ms: float
    map_ms: float
    replan_ms: float
    max_velocity_mps: float
    """Largest trajectory velocity (limits' metric) of a replan this step, m/s (nan: none)."""
    max_acceleration_mps2: float
    """Largest trajectory acceleration of a replan this step, m/s² (nan: none)."""
    velocity_limit_mps: float
    """The velocity limit that replan planned under (the follow or the lost-mode one), m/s."""
    acceleration_limit_mps2: float
    """The acceleration limit that replan planned under, m/s²."""
    plan_accepted: bool | None = None
    """Whether the replan's trajectory was taken (None: no replan this step)."""


# ---- geometry -----------------------------------------------------------------------------------


def behind_direction(
    target_position_m: ArrayLike,
    target_velocity_mps: ArrayLike,
    drone_position_m: ArrayLike,
    moving_speed_threshold_mps: float = 0.3,
) -> FloatArray:
    """(2,) horizontal unit vector from the target towards where the drone should be.

    Opposite the target's horizontal velocity when it is faster than the threshold, else from
    the target towards the drone (the current line of sight); +x when the drone is on top of a
    standing target.
    """
    target = _vector3(target_position_m, "target_position_m")
    velocity = _vector3(target_velocity_mps, "target_velocity_mps")
    drone = _vector3(drone_position_m, "drone_position_m")
    speed = math.hypot(velocity[0], velocity[1])
    if speed > moving_speed_threshold_mps:
        return -velocity[:2] / speed
    line = drone[:2] - target[:2]
    norm = math.hypot(line[0], line[1])
    return line / norm if norm > 1e-6 else np.array([1.0, 0.0])


def follow_goal(
    target_position_m: ArrayLike,
    target_velocity_mps: ArrayLike,
    behind_xy: ArrayLike,
    follow_distance_m: float,
    follow_height_m: float,
    prediction_horizon_s: float,
) -> tuple[FloatArray, FloatArray]:
    """Goal position and velocity for following.

    ``goal = p_t + v_t,xy T + d* b`` with z = ``follow_height_m``, where ``p_t`` and ``v_t`` are
    the target's position and velocity, ``T`` the prediction horizon, ``d*`` the follow distance
    and ``b`` the unit "behind" direction (:func:`behind_direction`). The goal velocity is the
    target's horizontal velocity (the drone should arrive moving with it).

    Returns:
        (3,) goal, m, and (3,) goal velocity, m/s, world ENU.
    """
    target = _vector3(target_position_m, "target_position_m")
    velocity = _vector3(target_velocity_mps, "target_velocity_mps")
    behind = np.asarray(behind_xy, dtype=float).reshape(-1)
    if behind.shape != (2,) or not abs(float(np.linalg.norm(behind)) - 1.0) < 1e-6:
        raise ValueError(f"behind_xy must be a horizontal unit vector (2,), got {behind_xy!r}")
    _check("follow_distance_m", follow_distance_m)
    _check("follow_height_m", follow_height_m)
    _check("prediction_horizon_s", prediction_horizon_s, strict=False)
    goal_velocity = np.array([velocity[0], velocity[1], 0.0])
    goal = np.empty(3)
    goal[:2] = target[:2] + goal_velocity[:2] * prediction_horizon_s + follow_distance_m * behind
    goal[2] = follow_height_m
    return goal, goal_velocity


def people_from_tracks(
    tracks: Sequence[Track],
    exclude_id: int | None,
    camera: Camera,
    pose: CameraPose,
    lidar_points_m: ArrayLike,
    box_shrink: float = 0.15,
    ground_z_m: float = 0.15,
    cluster_gap_m: float = 0.4,
    min_points: int = 3,
    max_width_m: float = 0.9,
    max_top_m: float = 2.2,
) -> FloatArray:
    """3-D positions of tracked people from the LiDAR points inside their boxes.

    For each track but ``exclude_id`` (the locked target, which the fusion already estimates):
    the points projecting inside its box (shrunk by ``box_shrink`` per side, above
    ``ground_z_m``), clustered by range (gaps > ``cluster_gap_m``); the nearest cluster of at
    least ``min_points`` is the person when it is person-sized (horizontal spread at most
    ``max_width_m``, top at most ``max_top_m``): otherwise (an obstacle in front, or nothing)
    the track gives no position and its points stay in the static map.

    Args:
        tracks: this step's tracks (boxes in pixels).
        exclude_id: track id to skip (None: none).
        camera: camera model (intrinsics) the boxes come from.
        pose: camera pose from odometry.
        lidar_points_m: (N, 3) LiDAR hits, world ENU, m.

    Returns:
        (K, 3) cluster centroids, world ENU, m.
    """
    points = np.asarray(lidar_points_m, dtype=float).reshape(-1, 3)
    out = []
    for track in tracks:
        if track.id == exclude_id:
            continue
        inside, ranges = lidar_points_in_box(
            camera, pose, points, track.box_xywh_px, box_shrink, ground_z_m
        )
        clusters = range_clusters(ranges, cluster_gap_m, min_points)
        if not clusters:
            continue
        nearest = min(clusters, key=lambda idx: float(np.min(ranges[idx])))
        cluster = inside[nearest]
        spread = np.ptp(cluster[:, :2], axis=0)
        if float(np.max(spread)) > max_width_m or float(np.max(cluster[:, 2])) > max_top_m:
            continue
        out.append(cluster.mean(axis=0))
    return np.array(out).reshape(-1, 3)


def occupied_within(
    grid: OccupancyGrid, points_m: ArrayLike, radius_m: float, occupied: NDArray | None = None
) -> NDArray[np.bool_]:
    """(M,) whether an occupied cell of ``grid`` lies closer than ``radius_m`` to each point.

    Exact distance from each point to the nearest face of the occupied cells in a cube of
    ``ceil(radius / resolution)`` cells around it, without building an ESDF (≈1 ms for 30
    points at 0.4 m); points outside the window see only the cells inside it.

    Args:
        grid: the occupancy grid.
        points_m: (M, 3) query points, world ENU, m.
        radius_m: distance threshold, m.
        occupied: ``grid.occupied()`` when the caller has it already.
    """
    _check("radius_m", radius_m)
    points = np.asarray(points_m, dtype=float).reshape(-1, 3)
    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    occupied = grid.occupied() if occupied is None else occupied
    res = grid.resolution_m
    k = int(math.ceil(radius_m / res))
    axis = np.arange(-k, k + 1)
    offsets = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    origin = grid.origin_m
    base = np.floor((points - origin) / res).astype(np.int64)
    cells = base[:, None, :] + offsets[None]  # (M, O, 3)
    shape = np.asarray(grid.shape)
    inside = np.all((cells >= 0) & (cells < shape), axis=2)
    hit = np.zeros(inside.shape, dtype=bool)
    idx = cells[inside]
    hit[inside] = occupied[idx[:, 0], idx[:, 1], idx[:, 2]]
    centres = origin + (cells + 0.5) * res
    gap = np.maximum(np.abs(points[:, None, :] - centres) - 0.5 * res, 0.0)
    near = np.sqrt(np.sum(gap * gap, axis=2)) < radius_m
    return np.any(hit & near, axis=1)


def quintic_connection(
    start_state: tuple[ArrayLike, ArrayLike, ArrayLike],
    end_state: tuple[ArrayLike, ArrayLike, ArrayLike],
    duration_s: float,
    nominal_span_s: float,
    min_segments: int = 8,
) -> UniformBspline:
    """Uniform cubic B-spline through the minimum-jerk quintic between two states in ``T``.

    Per axis ``p(t) = Σ c_k t^k`` (k = 0…5) with ``p, ṗ, p̈`` given at ``t = 0`` and ``t = T``;
    sampled every ``T / n`` (``n = max(min_segments, ⌊T / nominal_span⌋)`` spans) and fitted with
    :func:`~jitgym.planning.bspline.fit_bspline`, which meets both boundary states exactly.
    Between two states moving at the same velocity ``v`` with ``p1 = p0 + v T`` it is the
    constant-velocity line, so a follower that keeps its goal ``T`` ahead is in equilibrium.

    Args:
        start_state: (position m, velocity m/s, acceleration m/s²), each (3,), world ENU.
        end_state: the same at ``t = T``.
        duration_s: ``T``, s.
        nominal_span_s: wanted knot span, s.
        min_segments: fewest spans.
    """
    _check("duration_s", duration_s)
    _check("nominal_span_s", nominal_span_s)
    p0, v0, a0 = (_vector3(x, "start_state") for x in start_state)
    p1, v1, a1 = (_vector3(x, "end_state") for x in end_state)
    T = float(duration_s)
    c2 = 0.5 * a0
    # [T³ T⁴ T⁵; 3T² 4T³ 5T⁴; 6T 12T² 20T³] [c3 c4 c5]ᵀ = end state minus the known part.
    matrix = np.array(
        [[T**3, T**4, T**5], [3 * T**2, 4 * T**3, 5 * T**4], [6 * T, 12 * T**2, 20 * T**3]]
    )
    rhs = np.stack([p1 - (p0 + v0 * T + c2 * T**2), v1 - (v0 + 2 * c2 * T), a1 - 2 * c2])
    c3, c4, c5 = np.linalg.solve(matrix, rhs)
    segments = max(int(min_segments), int(np.floor(T / nominal_span_s)))
    t = (np.arange(segments + 1) * (T / segments))[:, None]
    samples = p0 + t * (v0 + t * (c2 + t * (c3 + t * (c4 + t * c5))))
    return fit_bspline(samples, T / segments, v0, a0, v1, a1)


@dataclass(frozen=True, eq=False)
class _GoalSpec:
    """This step's goal: the nominal one and what is needed to predict it for other horizons."""

    mode: FollowMode
    position_m: FloatArray | None
    velocity_mps: FloatArray
    look_at_m: FloatArray | None
    target_position_m: FloatArray | None = None
    target_velocity_mps: FloatArray | None = None
    behind_xy: FloatArray | None = None
    lost_for_s: float = 0.0
    """Time since the last valid estimate (search mode), s."""


@dataclass(frozen=True, eq=False)
class _PlanOutcome:
    status: str
    trajectory: PlannedTrajectory | None
    usable: bool
    total_ms: float
    max_velocity_mps: float
    max_acceleration_mps2: float
    result: ReplanResult | None


# ---- the planner --------------------------------------------------------------------------------


class FollowPlanner:
    """Follow a target with the kinodynamic replanning core; see the module docstring.

    Call :meth:`reset` at the start of an episode and :meth:`step` once per control step with
    the latest sensor data; it returns a world-frame velocity and yaw-rate setpoint.
    """

    def __init__(self, config: FollowPlannerConfig | None = None) -> None:
        self.config = config if config is not None else FollowPlannerConfig()
        cfg = self.config
        lost_limits = DynamicLimits(
            max_velocity_mps=min(cfg.lost_max_velocity_mps, cfg.replan.limits.max_velocity_mps),
            max_acceleration_mps2=min(
                cfg.lost_max_acceleration_mps2, cfg.replan.limits.max_acceleration_mps2
            ),
            metric=cfg.replan.limits.metric,
        )
        self._lost_replan = replace(cfg.replan, limits=lost_limits)
        self.reset()

    def reset(self) -> None:
        """Forget the map, the trajectory and the target history."""
        self.grid = OccupancyGrid(self.config.map)
        self.trajectory: PlannedTrajectory | None = None
        self.local_map: LocalMap | None = None
        """The ESDF snapshot of the last replan (for inspection and figures)."""
        self.last_result: ReplanResult | None = None
        """The core's result of the last replan that called it."""
        self.records: list[StepRecord] = []
        self._plan_time = -math.inf
        self._plan_goal: FloatArray | None = None
        self._plan_mode: FollowMode | None = None
        self._retry = False
        self._behind: FloatArray | None = None
        self._last_time: float | None = None
        self._last_target: TargetState | None = None
        self._last_target_time = -math.inf
        self._keep_out: DynamicObstacle | None = None
        self._keep_out_velocity: FloatArray | None = None
        self._keep_out_time = 0.0
        self._people: list[DynamicObstacle] = []

    # ---- one control step ---------------------------------------------------------------------
    def step(self, inputs: FollowInputs, goal_m: ArrayLike | None = None) -> FollowCommand:
        """Update the map, replan when due, and return the setpoint for the next period.

        Args:
            inputs: this step's sensor data.
            goal_m: (3,) fly to this fixed point (world ENU, m; :attr:`FollowMode.GOTO`, yaw
                towards it) instead of following the target; None: follow.
        """
        t_begin = time.perf_counter()
        t = float(inputs.time_s)
        dt = 0.0 if self._last_time is None else max(t - self._last_time, 0.0)
        self._last_time = t
        excluded, people, keep_out = self._dynamic_obstacles(inputs)
        self.grid.update(inputs.lidar_points_m, inputs.position_m, exclude=excluded)
        self._keep_out = keep_out
        self._keep_out_time = t
        self._keep_out_velocity = (
            None if inputs.target is None else np.asarray(inputs.target.velocity_mps)[:2]
        )
        obstacles = people if keep_out is None else [keep_out, *people]
        self._people = people

        if goal_m is not None:
            fixed = _vector3(goal_m, "goal_m")
            goal = _GoalSpec(FollowMode.GOTO, fixed, np.zeros(3), fixed)
        else:
            goal = self._goal(inputs, dt)
        reason = self._replan_reason(inputs, goal)
        status = None
        map_ms = replan_ms = 0.0
        max_v = max_a = float("nan")
        accepted = None
        limits = self._replan_config(goal.mode).limits
        previous_mode = self._plan_mode
        if reason is not None and goal.position_m is not None:
            t0 = time.perf_counter()
            self.local_map = LocalMap(self.grid, obstacles)
            map_ms = (time.perf_counter() - t0) * 1e3
            outcome = self._plan(inputs, goal)
            replan_ms = outcome.total_ms
            status = outcome.status
            max_v, max_a = outcome.max_velocity_mps, outcome.max_acceleration_mps2
            self._plan_goal = goal.position_m
            accepted = outcome.usable
            if outcome.usable:
                self.trajectory = outcome.trajectory
                self._plan_time = t
                self._retry = False
            else:
                # Keep the previous trajectory unless it is unsafe or belongs to another mode.
                self._retry = True
                if reason is ReplanReason.COLLISION_AHEAD or goal.mode is not previous_mode:
                    self.trajectory = None
        elif goal.position_m is None:
            self.trajectory = None
        self._plan_mode = goal.mode

        velocity = self._track(inputs)
        yaw_rate = self._yaw_rate(inputs, goal)
        step_ms = (time.perf_counter() - t_begin) * 1e3
        self.records.append(
            StepRecord(
                t,
                goal.mode.value,
                None if reason is None else reason.value,
                status,
                step_ms,
                map_ms,
                replan_ms,
                max_v,
                max_a,
                limits.max_velocity_mps,
                limits.max_acceleration_mps2,
                accepted,
            )
        )
        return FollowCommand(
            velocity,
            yaw_rate,
            goal.mode,
            goal.position_m,
            reason,
            status,
            step_ms,
            map_ms,
            replan_ms,
        )

    # ---- map ----------------------------------------------------------------------------------
    def _dynamic_obstacles(
        self, inputs: FollowInputs
    ) -> tuple[list[DynamicObstacle], list[DynamicObstacle], DynamicObstacle | None]:
        """People as (kept out of the static map, the other people, the target's keep-out).

        The target's LiDAR points are excluded with its body cylinder, but it is planned around
        as the taller, wider view keep-out, shrunk when the drone is already inside it so that
        the start is never in collision and a plan leaves it.
        """
        cfg = self.config
        centre_z = cfg.map.ground_height_m + 0.5 * cfg.person_height_m
        people = [
            DynamicObstacle(
                (float(x), float(y), centre_z),
                cfg.person_radius_m,
                cfg.person_height_m,
                cfg.person_safety_margin_m,
            )
            for x, y, _ in inputs.people_m
        ]
        target = inputs.target
        if target is None:
            return people, people, None
        x, y, _ = target.position_m
        inflation = min(cfg.target_std_factor * target.position_std_m, cfg.max_target_inflation_m)
        body = DynamicObstacle(
            (x, y, centre_z), cfg.target_radius_m + inflation, cfg.person_height_m, 0.0
        )
        clearance = cfg.replan.search.clearance_m
        distance = float(np.hypot(inputs.position_m[0] - x, inputs.position_m[1] - y))
        radius = min(
            cfg.target_view_radius_m + inflation,
            distance - cfg.target_safety_margin_m - clearance - 0.05,
        )
        top = cfg.map.z_min_m + cfg.map.size_z_m
        keep_out = DynamicObstacle(
            (x, y, cfg.map.ground_height_m),
            max(radius, body.radius_m),
            2.0 * (top - cfg.map.ground_height_m),
            cfg.target_safety_margin_m,
        )
        return [body, *people], people, keep_out

    def _keep_out_gap(self, times_s: FloatArray, points_m: FloatArray) -> FloatArray:
        """(M,) horizontal distance from ``points_m`` (M, 3) at absolute ``times_s`` (M,) to the
        target's keep-out moved on with the target's velocity, minus its safety margin, m
        (inf without a target). The core treats moving obstacles as static within a plan; the
        direct connection and the collision trigger know when each point is flown."""
        keep_out = self._keep_out
        if keep_out is None or self._keep_out_velocity is None:
            return np.full(len(points_m), np.inf)
        elapsed = np.asarray(times_s, dtype=float) - self._keep_out_time
        centre = np.asarray(keep_out.position_m)[:2] + elapsed[:, None] * self._keep_out_velocity
        offset = np.asarray(points_m)[:, :2] - centre
        gap = np.hypot(offset[:, 0], offset[:, 1]) - keep_out.radius_m
        return gap - keep_out.safety_margin_m

    # ---- goal ---------------------------------------------------------------------------------
    def _goal(self, inputs: FollowInputs, dt: float) -> _GoalSpec:
        cfg = self.config
        target = inputs.target
        if target is not None:
            self._last_target = target
            self._last_target_time = inputs.time_s
            position = np.asarray(target.position_m)
            velocity = np.asarray(target.velocity_mps)
            desired = behind_direction(
                position, velocity, inputs.position_m, cfg.moving_speed_threshold_mps
            )
            behind = self._filter_behind(desired, dt)
            goal, goal_velocity = follow_goal(
                position,
                velocity,
                behind,
                cfg.follow_distance_m,
                cfg.follow_height_m,
                cfg.prediction_horizon_s,
            )
            look_at = position + velocity * cfg.yaw_lookahead_s
            return _GoalSpec(
                FollowMode.FOLLOW, goal, goal_velocity, look_at, position, velocity, behind
            )
        self._behind = None
        last = self._last_target
        if last is None:
            return _GoalSpec(FollowMode.HOLD, None, np.zeros(3), None)
        lost_for = inputs.time_s - self._last_target_time
        since = min(lost_for, cfg.lost_prediction_s)
        predicted = np.asarray(last.position_m) + np.asarray(last.velocity_mps) * since
        line = predicted[:2] - inputs.position_m[:2]
        distance = float(np.hypot(line[0], line[1]))
        goal = inputs.position_m.copy()
        if distance > cfg.follow_distance_m:
            goal[:2] = predicted[:2] - line / distance * cfg.follow_distance_m
        goal[2] = cfg.follow_height_m
        return _GoalSpec(FollowMode.SEARCH, goal, np.zeros(3), predicted, lost_for_s=lost_for)

    def _filter_behind(self, desired: FloatArray, dt: float) -> FloatArray:
        """First-order low-pass of the behind direction, renormalised."""
        tau = self.config.behind_time_constant_s
        if self._behind is None or tau <= 0.0:
            self._behind = desired
            return desired
        alpha = 1.0 - math.exp(-dt / tau) if dt > 0 else 0.0
        mixed = self._behind + alpha * (desired - self._behind)
        norm = float(np.hypot(mixed[0], mixed[1]))
        self._behind = mixed / norm if norm > 1e-3 else desired
        return self._behind

    # ---- triggers -----------------------------------------------------------------------------
    def _replan_reason(self, inputs: FollowInputs, goal: _GoalSpec) -> ReplanReason | None:
        cfg = self.config
        if goal.position_m is None:
            return None
        t = inputs.time_s
        trajectory = self.trajectory
        if trajectory is None:
            return ReplanReason.RETRY if self._retry else ReplanReason.INITIAL
        if self._plan_mode is not goal.mode:
            return ReplanReason.MODE_CHANGE
        if self._collision_ahead(t):
            return ReplanReason.COLLISION_AHEAD
        reference = trajectory.sample(t).position_m
        if np.linalg.norm(reference - inputs.position_m) > cfg.max_tracking_error_m:
            return ReplanReason.OFF_TRAJECTORY
        if self._plan_goal is not None and (
            np.linalg.norm(goal.position_m - self._plan_goal) > cfg.goal_moved_threshold_m
        ):
            return ReplanReason.GOAL_MOVED
        if self._retry:
            return ReplanReason.RETRY
        if t - self._plan_time >= cfg.replan_period_s - 1e-9:
            return ReplanReason.PERIOD
        if trajectory.end_time_s - t < cfg.stale_margin_s:
            return ReplanReason.STALE
        return None

    def _collision_ahead(self, time_s: float) -> bool:
        """Whether the remaining trajectory comes within ``collision_trigger_m`` of an occupied
        cell, a person, or the target's keep-out where the target will be."""
        cfg = self.config
        trajectory = self.trajectory
        if trajectory is None:
            return False
        end = min(trajectory.end_time_s, time_s + cfg.collision_check_horizon_s)
        times = np.append(np.arange(time_s, end, cfg.collision_check_step_s), end)
        points = trajectory.sample(times).position_m
        if np.any(occupied_within(self.grid, points, cfg.collision_trigger_m)):
            return True
        if np.any(self._keep_out_gap(times, points) < cfg.collision_trigger_m):
            return True
        return any(
            np.any(person.shape_distance(points) - person.safety_margin_m < cfg.collision_trigger_m)
            for person in self._people
        )

    # ---- planning -----------------------------------------------------------------------------
    def _start_state(self, inputs: FollowInputs) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Reference state at now when the vehicle is on the trajectory, else the odometry."""
        cfg = self.config
        trajectory = self.trajectory
        if trajectory is not None and inputs.time_s <= trajectory.end_time_s:
            reference = trajectory.sample(inputs.time_s)
            error = float(np.linalg.norm(reference.position_m - inputs.position_m))
            if error <= cfg.max_tracking_error_m:
                return reference.position_m, reference.velocity_mps, reference.acceleration_mps2
        return inputs.position_m.copy(), inputs.velocity_mps.copy(), np.zeros(3)

    def _replan_config(self, mode: FollowMode) -> ReplanConfig:
        """The lost-mode (slow) settings while searching, the normal ones otherwise."""
        return self._lost_replan if mode is FollowMode.SEARCH else self.config.replan

    def _plan(self, inputs: FollowInputs, goal: _GoalSpec) -> _PlanOutcome:
        """Direct connection when it is free and feasible, else the core's search pipeline."""
        assert self.local_map is not None and goal.position_m is not None
        t0 = time.perf_counter()
        config = self._replan_config(goal.mode)
        start = self._start_state(inputs)
        if goal.mode is FollowMode.FOLLOW:
            direct = self._direct(inputs.time_s, start, goal, config)
            if direct is not None:
                spline = direct.spline
                return _PlanOutcome(
                    "direct",
                    direct,
                    True,
                    (time.perf_counter() - t0) * 1e3,
                    spline.max_velocity(config.limits.metric),
                    spline.max_acceleration(config.limits.metric),
                    None,
                )
        target_goal = goal.position_m
        free_goal = find_free_goal(
            self.local_map,
            target_goal,
            config.search.clearance_m,
            config.free_goal_radius_m,
            prefer_near_m=start[0],
        )
        if free_goal is None:
            free_goal = self._goal_on_follow_circle(target_goal, config.search.clearance_m)
        result = replan(
            self.local_map,
            *start,
            target_goal if free_goal is None else free_goal,
            goal.velocity_mps,
            start_time_s=inputs.time_s,
            config=config,
        )
        self.last_result = result
        return _PlanOutcome(
            result.status.value,
            result.trajectory,
            self._usable(result, config),
            (time.perf_counter() - t0) * 1e3,
            result.max_velocity_mps,
            result.max_acceleration_mps2,
            result,
        )

    def _direct(
        self,
        time_s: float,
        start: tuple[FloatArray, FloatArray, FloatArray],
        goal: _GoalSpec,
        config: ReplanConfig,
    ) -> PlannedTrajectory | None:
        """The first horizon whose direct connection is clear and within the limits."""
        assert self.local_map is not None
        cfg = self.config
        target_position, target_velocity = goal.target_position_m, goal.target_velocity_mps
        if target_position is None or target_velocity is None or goal.behind_xy is None:
            return None
        limits = config.limits
        tolerance = 1.0 + config.reallocation.tolerance
        ceiling = config.search.max_altitude_m
        clearance = config.search.clearance_m
        nominal_span = config.control_point_spacing_m / limits.max_velocity_mps
        # The static map and the other people here; the target's keep-out moves with it.
        static = self.local_map.with_dynamic_obstacles(self._people)
        for horizon in cfg.direct_horizons_s:
            position, velocity = follow_goal(
                target_position,
                target_velocity,
                goal.behind_xy,
                cfg.follow_distance_m,
                cfg.follow_height_m,
                horizon,
            )
            if static.distance(position[None])[0] < clearance:
                continue
            spline = quintic_connection(
                start, (position, velocity, np.zeros(3)), horizon, nominal_span, config.min_segments
            )
            if spline.max_velocity(limits.metric) > tolerance * limits.max_velocity_mps:
                continue
            if spline.max_acceleration(limits.metric) > tolerance * limits.max_acceleration_mps2:
                continue
            times = np.append(
                np.arange(0.0, spline.duration_s, config.clearance_check_step_s),
                spline.duration_s,
            )
            points = spline.position(times)
            if ceiling is not None and float(np.max(points[:, 2])) > ceiling:
                continue
            if float(np.min(static.distance(points))) < clearance:
                continue
            if float(np.min(self._keep_out_gap(time_s + times, points))) < clearance:
                continue
            return PlannedTrajectory(float(time_s), spline)
        return None

    def _goal_on_follow_circle(self, goal: FloatArray, clearance_m: float) -> FloatArray | None:
        """A free point on the circle through ``goal`` around the target, nearest ``goal``."""
        assert self.local_map is not None
        last = self._last_target
        if last is None:
            return None
        centre = np.asarray(last.position_m)
        offset = goal[:2] - centre[:2]
        base = math.atan2(offset[1], offset[0])
        radius = float(np.hypot(offset[0], offset[1]))
        steps = np.repeat(np.arange(15, 181, 15), 2) * np.tile([1, -1], 12)
        angles = base + np.radians(steps)
        candidates = np.stack(
            [
                centre[0] + radius * np.cos(angles),
                centre[1] + radius * np.sin(angles),
                np.full(len(angles), goal[2]),
            ],
            axis=1,
        )
        free = self.local_map.distance(candidates) >= clearance_m
        return candidates[int(np.argmax(free))] if np.any(free) else None

    @staticmethod
    def _usable(result: ReplanResult, config: ReplanConfig) -> bool:
        """Success, or safe but over the limits by at most 10 % (the issue's tolerance; e.g. a
        start already faster than the lost-mode limit, which reallocation cannot stretch)."""
        if result.success:
            return True
        if result.status is not ReplanStatus.INFEASIBLE or result.trajectory is None:
            return False
        limits = config.limits
        return (
            result.max_velocity_mps <= 1.1 * limits.max_velocity_mps
            and result.max_acceleration_mps2 <= 1.1 * limits.max_acceleration_mps2
        )

    # ---- execution ----------------------------------------------------------------------------
    def _track(self, inputs: FollowInputs) -> FloatArray:
        """Velocity setpoint: feed-forward at t + lookahead plus position-error feedback."""
        cfg = self.config
        trajectory = self.trajectory
        if trajectory is None:
            # Nothing safe to follow: brake to a hover (the cascade decelerates).
            return np.zeros(3)
        t = inputs.time_s
        ahead = trajectory.sample(t + cfg.velocity_lookahead_s)
        now = trajectory.sample(t)
        correction = cfg.position_gain_per_s * (now.position_m - inputs.position_m)
        norm = float(np.linalg.norm(correction))
        if norm > cfg.max_position_correction_mps:
            correction *= cfg.max_position_correction_mps / norm
        return ahead.velocity_mps + correction

    def _yaw_rate(self, inputs: FollowInputs, goal: _GoalSpec) -> float:
        """Point the body x axis at the target: ω = k (ψ* − ψ) + dψ*/dt, clipped.

        Searching: towards the moving prediction while it is fresh, then a constant turn once
        it is frozen (``lost_prediction_s``) and the drone has reached its goal.
        """
        cfg = self.config
        limit = cfg.max_yaw_rate_radps
        search_rate = min(cfg.search_yaw_rate_radps, limit)
        look_at = goal.look_at_m
        if look_at is None:
            return search_rate
        if goal.mode is FollowMode.SEARCH and goal.lost_for_s > cfg.lost_prediction_s:
            assert goal.position_m is not None
            if float(np.hypot(*(goal.position_m[:2] - inputs.position_m[:2]))) < 1.0:
                return search_rate
        line = look_at[:2] - inputs.position_m[:2]
        distance_sq = float(line @ line)
        if distance_sq < 0.25:
            return 0.0
        desired = math.atan2(line[1], line[0])
        feed_forward = 0.0
        if goal.mode is FollowMode.FOLLOW and inputs.target is not None:
            relative = np.asarray(inputs.target.velocity_mps)[:2] - inputs.velocity_mps[:2]
            # dψ*/dt = (r × ṙ)_z / |r|² for the line of sight r.
            feed_forward = float(line[0] * relative[1] - line[1] * relative[0]) / distance_sq
        rate = cfg.yaw_gain_per_s * _wrap(desired - inputs.yaw_rad) + feed_forward
        return float(np.clip(rate, -limit, limit))
