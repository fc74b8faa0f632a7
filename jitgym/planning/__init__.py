"""Fast-Planner-style local planning on a LiDAR ESDF (world ENU, metres, seconds).

The pipeline a follow planner calls, in order:

- :class:`LocalMap` (``esdf``): sliding occupancy grid of LiDAR hits and its signed distance
  field, with moving obstacles (people) kept out of the static map and added analytically.
- :func:`replan` (``trajectory``): kinodynamic A* (``kinodynamic_search``) → uniform cubic
  B-spline fit (``bspline``) → gradient-based optimisation and time reallocation
  (``bspline_optimizer``) → a :class:`PlannedTrajectory` to sample at control rate.
"""

from jitgym.planning.bspline import UniformBspline, fit_bspline
from jitgym.planning.bspline_optimizer import (
    BsplineOptimizerConfig,
    TimeReallocationConfig,
    optimize_bspline,
    reallocate_time,
)
from jitgym.planning.esdf import DynamicObstacle, LocalMap, LocalMapConfig, OccupancyGrid
from jitgym.planning.kinodynamic_search import (
    KinodynamicSearchConfig,
    SearchResult,
    SearchStatus,
    kinodynamic_search,
)
from jitgym.planning.limits import DynamicLimits
from jitgym.planning.trajectory import (
    PlannedTrajectory,
    ReplanConfig,
    ReplanResult,
    ReplanStatus,
    ReplanTimings,
    TrajectorySample,
    find_free_goal,
    replan,
    yaw_along_velocity,
    yaw_towards,
)

__all__ = [
    "BsplineOptimizerConfig",
    "DynamicLimits",
    "DynamicObstacle",
    "KinodynamicSearchConfig",
    "LocalMap",
    "LocalMapConfig",
    "OccupancyGrid",
    "PlannedTrajectory",
    "ReplanConfig",
    "ReplanResult",
    "ReplanStatus",
    "ReplanTimings",
    "SearchResult",
    "SearchStatus",
    "TimeReallocationConfig",
    "TrajectorySample",
    "UniformBspline",
    "find_free_goal",
    "fit_bspline",
    "kinodynamic_search",
    "optimize_bspline",
    "reallocate_time",
    "replan",
    "yaw_along_velocity",
    "yaw_towards",
]
