"""Sliding local occupancy grid and signed Euclidean distance field (ESDF) built from LiDAR hits.

Frames and units: world ENU (x east, y north, z up), metres. The grid is a box of cells of edge
``resolution_m`` aligned to the world lattice (cell boundaries at integer multiples of the
resolution), centred on the drone in x and y and spanning a fixed world height band in z
(``z_min_m`` to ``z_min_m + size_z_m``) that contains the ground plane.

Signed distance (as Fast-Planner's ``SDFMap``): ``EDT(free) - EDT(occupied)`` with
``scipy.ndimage.distance_transform_edt`` (``sampling = resolution``), shifted by half a cell so
that the zero level lies on the faces of occupied cells instead of on free cell centres:

    d = EDT_free - res/2      in free cells      (distance to the nearest occupied face)
    d = -(EDT_occ - res/2)    in occupied cells  (minus the depth below the nearest free face)

minus ``inflation_m`` (a Euclidean dilation of the occupied set, exact outside obstacles).

Lookup is trilinear between cell centres, with the analytic gradient of that interpolant.
Outside the window only the ground is known: a query outside the window returns the signed
height above the ground plane, ``z - ground_height_m`` (gradient ``(0, 0, 1)``); unknown space is
therefore treated as free, as Fast-Planner's local planning does. Between the outermost cell
centres and the window faces the lookup is clamped to the edge cells (gradient zero across).

Moving obstacles (people, known from tracking) are kept out of the static map by removing the
LiDAR points near them and are added back analytically as spheres or vertical cylinders with a
safety margin: the distance query returns ``min(static, shape distance - safety margin)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

FloatArray = NDArray[np.float64]

_CHUNK = 2048  # points per block in the distance query
# Frames since the last hit for a cell that was never hit.
_NEVER = np.iinfo(np.int64).min // 2


def _check_positive(name: str, value: float) -> None:
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite value > 0, got {value!r}")


def _check_non_negative(name: str, value: float) -> None:
    if not (np.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be a finite value >= 0, got {value!r}")


def as_points(points: ArrayLike, name: str = "points") -> FloatArray:
    """Convert to a float64 ``(N, 3)`` array, raising ``ValueError`` on any other shape."""
    array = np.asarray(points, dtype=float)
    if array.ndim == 1 and array.shape[0] == 3:
        array = array[None, :]
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3) in metres, got shape {array.shape}")
    return array


@dataclass(frozen=True)
class LocalMapConfig:
    """Local map window and occupancy settings."""

    resolution_m: float = 0.15
    """Cell edge, m. Fast-Planner uses 0.1 m; 0.15 m keeps the two EDTs near 25 ms here."""
    size_xy_m: float = 11.0
    """Window edge in x and y, m, centred on the drone (Fast-Planner local window ±5.5 m)."""
    size_z_m: float = 4.5
    """Window height, m, from ``z_min_m`` upwards."""
    z_min_m: float = -0.45
    """World height of the window's bottom face, m; must lie below the ground."""
    ground_height_m: float = 0.0
    """Height of the ground plane, m. Cells below it are occupied."""
    ground_filter_height_m: float = 0.1
    """Points lower than ``ground_height_m`` + this are ground returns and are dropped (the ground
    is modelled), m."""
    inflation_m: float = 0.0
    """Obstacle inflation, m, subtracted from the distance (Fast-Planner ``obstacles_inflation``
    0.099 on its occupancy grid). Fills gaps in sparse scans narrower than twice this."""
    memory_frames: int = 10
    """A hit keeps its cell occupied for this many updates, its own included (1: only the latest
    scan). 10 frames = 1 s at the 10 Hz LiDAR rate."""
    exclusion_margin_m: float = 0.3
    """Points closer than this to a moving obstacle's shape are removed from the static map, m."""

    def __post_init__(self) -> None:
        _check_positive("resolution_m", self.resolution_m)
        _check_positive("size_xy_m", self.size_xy_m)
        _check_positive("size_z_m", self.size_z_m)
        for name in ("ground_filter_height_m", "inflation_m", "exclusion_margin_m"):
            _check_non_negative(name, getattr(self, name))
        if self.size_xy_m < 4 * self.resolution_m or self.size_z_m < 4 * self.resolution_m:
            raise ValueError(
                f"the window ({self.size_xy_m} m x {self.size_z_m} m) must span at least 4 cells "
                f"of {self.resolution_m} m in every axis"
            )
        if not (self.z_min_m < self.ground_height_m < self.z_min_m + self.size_z_m):
            raise ValueError(
                f"ground_height_m={self.ground_height_m} must lie inside the window's height band "
                f"({self.z_min_m}, {self.z_min_m + self.size_z_m}) m"
            )
        if not (isinstance(self.memory_frames, int) and self.memory_frames >= 1):
            raise ValueError(f"memory_frames must be an int >= 1, got {self.memory_frames!r}")

    @property
    def shape(self) -> tuple[int, int, int]:
        """Cells along x, y, z."""
        n_xy = int(round(self.size_xy_m / self.resolution_m))
        n_z = int(round(self.size_z_m / self.resolution_m))
        return (n_xy, n_xy, n_z)


@dataclass(frozen=True, eq=False)
class DynamicObstacle:
    """A moving obstacle (a person) kept out of the static map and added analytically.

    A sphere when ``height_m`` is None, otherwise a vertical cylinder of that height centred on
    ``position_m``.
    """

    position_m: tuple[float, float, float]
    """Centre, world ENU, m."""
    radius_m: float
    """Sphere or cylinder radius, m."""
    height_m: float | None = None
    """Cylinder height, m (None: a sphere)."""
    safety_margin_m: float = 0.3
    """Extra distance subtracted in the distance query, m, on top of the planner's clearance."""

    def __post_init__(self) -> None:
        position = np.asarray(self.position_m, dtype=float)
        if position.shape != (3,) or not np.all(np.isfinite(position)):
            raise ValueError(
                f"position_m must be 3 finite numbers in metres, got {self.position_m!r}"
            )
        object.__setattr__(self, "position_m", tuple(float(c) for c in position))
        _check_positive("radius_m", self.radius_m)
        if self.height_m is not None:
            _check_positive("height_m", self.height_m)
        _check_non_negative("safety_margin_m", self.safety_margin_m)

    def shape_distance(self, points_m: FloatArray) -> FloatArray:
        """(M,) signed distance of ``points_m`` (M, 3) to the shape (no safety margin), m."""
        offset = points_m - np.asarray(self.position_m)
        if self.height_m is None:
            return np.sqrt(np.sum(offset * offset, axis=1)) - self.radius_m
        d_radial = np.hypot(offset[:, 0], offset[:, 1]) - self.radius_m
        d_axial = np.abs(offset[:, 2]) - 0.5 * self.height_m
        outside = np.hypot(np.maximum(d_radial, 0.0), np.maximum(d_axial, 0.0))
        return outside + np.minimum(np.maximum(d_radial, d_axial), 0.0)

    def shape_distance_and_gradient(self, points_m: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Signed distance to the shape (without the safety margin) and its gradient.

        Args:
            points_m: (M, 3) world ENU, m.

        Returns:
            (M,) signed distance, m (negative inside), and (M, 3) unit gradient.
        """
        centre = np.asarray(self.position_m)
        offset = points_m - centre
        gradient = np.zeros_like(offset)
        if self.height_m is None:
            norm = np.linalg.norm(offset, axis=1)
            safe = norm > 1e-12
            gradient[safe] = offset[safe] / norm[safe, None]
            return norm - self.radius_m, gradient
        radial = np.hypot(offset[:, 0], offset[:, 1])
        radial_dir = np.zeros((len(offset), 2))
        safe = radial > 1e-12
        radial_dir[safe] = offset[safe, :2] / radial[safe, None]
        d_radial = radial - self.radius_m
        d_axial = np.abs(offset[:, 2]) - 0.5 * self.height_m
        axial_dir = np.where(offset[:, 2] >= 0, 1.0, -1.0)
        outside_r = np.maximum(d_radial, 0.0)
        outside_z = np.maximum(d_axial, 0.0)
        outside = np.hypot(outside_r, outside_z)
        inside = (d_radial <= 0) & (d_axial <= 0)
        distance = np.where(inside, np.maximum(d_radial, d_axial), outside)
        # Outside: grad = (max(dr,0) ∇r + max(dz,0) ∇|z|) / d; inside: grad of the larger term.
        with np.errstate(invalid="ignore", divide="ignore"):
            w_r = np.where(inside, (d_radial >= d_axial).astype(float), outside_r / outside)
            w_z = np.where(inside, (d_radial < d_axial).astype(float), outside_z / outside)
        gradient[:, :2] = np.nan_to_num(w_r)[:, None] * radial_dir
        gradient[:, 2] = np.nan_to_num(w_z) * axial_dir
        return distance, gradient


class OccupancyGrid:
    """Sliding occupancy grid over the local window, fed with world-frame LiDAR hits.

    Each cell remembers the update index of its last hit; it is occupied while fewer than
    ``memory_frames`` updates have passed since. When the window moves (:meth:`recenter`), cells
    that stay inside keep their memory and new cells start as never hit.
    """

    def __init__(self, config: LocalMapConfig | None = None) -> None:
        self.config = config if config is not None else LocalMapConfig()
        self.shape = self.config.shape
        self._last_hit = np.full(self.shape, _NEVER, dtype=np.int64)
        self._frame = 0
        self._origin_index = self._origin_index_for((0.0, 0.0, 0.0))

    @property
    def resolution_m(self) -> float:
        """Cell edge, m."""
        return self.config.resolution_m

    @property
    def origin_m(self) -> FloatArray:
        """World position of the window's lower corner (x, y, z minimum), m."""
        return self._origin_index * self.config.resolution_m

    def _origin_index_for(self, center_m: ArrayLike) -> NDArray[np.int64]:
        center = np.asarray(center_m, dtype=float)
        if center.shape != (3,) or not np.all(np.isfinite(center)):
            raise ValueError(f"center_m must be 3 finite numbers in metres, got {center_m!r}")
        res = self.config.resolution_m
        xy = np.round((center[:2] - 0.5 * self.shape[0] * res) / res)
        z = np.round(self.config.z_min_m / res)
        return np.array([xy[0], xy[1], z], dtype=np.int64)

    def recenter(self, center_m: ArrayLike) -> None:
        """Move the window so that it is centred on ``center_m`` (world ENU, m) in x and y.

        Cells that remain inside keep their state; the z band does not move.
        """
        new_origin = self._origin_index_for(center_m)
        shift = new_origin - self._origin_index
        if np.any(shift != 0):
            shifted = np.full(self.shape, _NEVER, dtype=np.int64)
            src, dst = [], []
            for axis in range(3):
                n, s = self.shape[axis], int(shift[axis])
                lo, hi = max(0, s), min(n, n + s)  # old indices that stay inside
                if lo >= hi:
                    self._last_hit = shifted
                    self._origin_index = new_origin
                    return
                src.append(slice(lo, hi))
                dst.append(slice(lo - s, hi - s))
            shifted[tuple(dst)] = self._last_hit[tuple(src)]
            self._last_hit = shifted
            self._origin_index = new_origin

    def insert_points(
        self,
        points_m: ArrayLike,
        exclude: Sequence[DynamicObstacle] = (),
    ) -> int:
        """Mark the cells hit by ``points_m`` as occupied in the current update.

        Args:
            points_m: (N, 3) LiDAR hits, world ENU, m. Non-finite rows are ignored, as are points
                outside the window and ground returns (below ``ground_height_m`` +
                ``ground_filter_height_m``).
            exclude: moving obstacles; points within ``exclusion_margin_m`` of their shape are
                ignored so people do not enter the static map.

        Returns:
            Number of points that marked a cell.
        """
        points = as_points(points_m, "points_m")
        cfg = self.config
        keep = np.all(np.isfinite(points), axis=1)
        keep &= points[:, 2] >= cfg.ground_height_m + cfg.ground_filter_height_m
        points = points[keep]
        for obstacle in exclude:
            points = points[obstacle.shape_distance(points) >= cfg.exclusion_margin_m]
        index = np.floor(points / cfg.resolution_m).astype(np.int64) - self._origin_index
        inside = np.all((index >= 0) & (index < np.asarray(self.shape)), axis=1)
        index = index[inside]
        self._last_hit[index[:, 0], index[:, 1], index[:, 2]] = self._frame
        return int(len(index))

    def update(
        self,
        points_m: ArrayLike,
        center_m: ArrayLike,
        exclude: Sequence[DynamicObstacle] = (),
    ) -> None:
        """Start a new update: recentre on ``center_m``, age the memory, insert ``points_m``."""
        self.recenter(center_m)
        self._frame += 1
        self.insert_points(points_m, exclude)

    def clear(self) -> None:
        """Forget every hit."""
        self._last_hit.fill(_NEVER)

    def occupied(self) -> NDArray[np.bool_]:
        """(nx, ny, nz) occupancy: remembered hits plus every cell whose centre is below ground."""
        occupied = (self._frame - self._last_hit) < self.config.memory_frames
        z_centres = (self._origin_index[2] + np.arange(self.shape[2]) + 0.5) * self.resolution_m
        occupied[:, :, z_centres < self.config.ground_height_m] = True
        return occupied


class LocalMap:
    """Immutable signed ESDF snapshot of an :class:`OccupancyGrid` plus moving obstacles.

    Build one per LiDAR update (``LocalMap(grid, obstacles)`` or :meth:`from_points`); the
    planner only reads it, so the grid may keep updating while a plan is computed.
    """

    def __init__(
        self,
        grid: OccupancyGrid,
        dynamic_obstacles: Sequence[DynamicObstacle] = (),
    ) -> None:
        self.config = grid.config
        self.resolution_m = grid.resolution_m
        self.shape = grid.shape
        self.origin_m = grid.origin_m.copy()
        self.origin_m.flags.writeable = False
        occupied = grid.occupied()
        res = self.resolution_m
        outside = ndimage.distance_transform_edt(~occupied, sampling=res)
        inside = ndimage.distance_transform_edt(occupied, sampling=res)
        esdf = np.where(occupied, 0.5 * res - inside, outside - 0.5 * res) - self.config.inflation_m
        esdf.flags.writeable = False
        self._esdf = esdf
        self._flat = esdf.reshape(-1)
        nx, ny, nz = self.shape
        self._strides = np.array([ny * nz, nz, 1], dtype=np.int64)
        # Flat offsets of the 8 corners, bit 2 = +x, bit 1 = +y, bit 0 = +z.
        corners = np.array([[(c >> 2) & 1, (c >> 1) & 1, c & 1] for c in range(8)])
        self._corner_offsets = corners @ self._strides
        self._u_offset = (self.origin_m / self.resolution_m + 0.5)[:, None] * self.resolution_m
        self._last_centre = (np.asarray(self.shape) - 1.0)[:, None]
        self._last_base = (np.asarray(self.shape) - 2)[:, None]
        self.dynamic_obstacles: tuple[DynamicObstacle, ...] = tuple(dynamic_obstacles)

    @classmethod
    def from_points(
        cls,
        points_m: ArrayLike,
        center_m: ArrayLike,
        config: LocalMapConfig | None = None,
        dynamic_obstacles: Sequence[DynamicObstacle] = (),
    ) -> LocalMap:
        """Map of a single scan: a fresh grid centred on ``center_m`` (world ENU, m).

        Args:
            points_m: (N, 3) LiDAR hits, world ENU, m.
            center_m: (3,) window centre (the drone position), m.
            config: map settings (defaults when None).
            dynamic_obstacles: moving obstacles to exclude from the points and add back.
        """
        grid = OccupancyGrid(config)
        grid.update(points_m, center_m, exclude=dynamic_obstacles)
        return cls(grid, dynamic_obstacles)

    def with_dynamic_obstacles(self, dynamic_obstacles: Sequence[DynamicObstacle]) -> LocalMap:
        """Same static ESDF (shared, not copied) with a different set of moving obstacles."""
        clone = object.__new__(LocalMap)
        clone.__dict__.update(self.__dict__)
        clone.dynamic_obstacles = tuple(dynamic_obstacles)
        return clone

    @property
    def esdf(self) -> FloatArray:
        """(nx, ny, nz) read-only static signed distance at the cell centres, m."""
        return self._esdf

    def cell_centers(self, axis: int) -> FloatArray:
        """World coordinates of the cell centres along ``axis`` (0 x, 1 y, 2 z), m."""
        return self.origin_m[axis] + (np.arange(self.shape[axis]) + 0.5) * self.resolution_m

    def contains(self, points_m: ArrayLike) -> NDArray[np.bool_]:
        """(M,) whether each point of ``points_m`` (M, 3) lies inside the window."""
        points = as_points(points_m)
        upper = self.origin_m + np.asarray(self.shape) * self.resolution_m
        return np.all((points >= self.origin_m) & (points < upper), axis=1)

    def distance(self, points_m: ArrayLike) -> FloatArray:
        """Signed distance to the nearest obstacle (static map, ground, moving obstacles).

        Args:
            points_m: (M, 3) query points, world ENU, m.

        Returns:
            (M,) signed distance, m; negative inside obstacles.
        """
        return self._query(as_points(points_m, "points_m"), with_gradient=False)[0]

    def static_distance(self, points_m: ArrayLike) -> FloatArray:
        """(M,) signed distance to the static map and the ground only (no moving obstacles), m."""
        return self._query(as_points(points_m, "points_m"), False, include_dynamic=False)[0]

    def distance_and_gradient(self, points_m: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Signed distance and its gradient (of the trilinear interpolant).

        Args:
            points_m: (M, 3) query points, world ENU, m.

        Returns:
            (M,) signed distance, m, and (M, 3) gradient, m/m (unit length where the field is a
            true distance, shorter near the window's clamped edges).
        """
        distance, gradient = self._query(as_points(points_m, "points_m"), with_gradient=True)
        assert gradient is not None
        return distance, gradient

    def _query(
        self, points: FloatArray, with_gradient: bool, include_dynamic: bool = True
    ) -> tuple[FloatArray, FloatArray | None]:
        if len(points) > _CHUNK:
            # numpy temporaries above a few hundred kB are page-faulted in afresh on every call;
            # chunks keep them in the allocator's cache (≈2× faster for 10k points here).
            parts = [
                self._query(points[i : i + _CHUNK], with_gradient, include_dynamic)
                for i in range(0, len(points), _CHUNK)
            ]
            distance = np.concatenate([part[0] for part in parts])
            if not with_gradient:
                return distance, None
            return distance, np.concatenate([part[1] for part in parts])  # type: ignore[misc]
        res = self.resolution_m
        # Continuous index in cell-centre coordinates (u = 0 at the first cell centre), laid
        # out (3, M) so that every row operation below is contiguous.
        u = (points.T - self._u_offset) * (1.0 / res)
        clamped = np.minimum(np.maximum(u, 0.0), self._last_centre)
        base = clamped.astype(np.int64)  # floor, as clamped >= 0
        np.minimum(base, self._last_base, out=base)
        frac = clamped - base
        flat = base[0] * self._strides[0] + base[1] * self._strides[1] + base[2]
        # Corner values (8, M); corner c has offset +x if bit 2, +y if bit 1, +z if bit 0.
        values = self._flat[flat + self._corner_offsets[:, None]]
        fx, fy, fz = frac
        along_x = values[:4] + (values[4:] - values[:4]) * fx  # (4, M) indexed by (y, z) bits
        along_y = along_x[:2] + (along_x[2:] - along_x[:2]) * fy  # (2, M) indexed by z bit
        distance = along_y[0] + (along_y[1] - along_y[0]) * fz
        gradient = None
        if with_gradient:
            dx_pairs = values[4:] - values[:4]  # ∂ along_x / ∂fx
            dx_y = dx_pairs[:2] + (dx_pairs[2:] - dx_pairs[:2]) * fy
            d_dfx = dx_y[0] + (dx_y[1] - dx_y[0]) * fz
            dy_pairs = along_x[2:] - along_x[:2]
            d_dfy = dy_pairs[0] + (dy_pairs[1] - dy_pairs[0]) * fz
            d_dfz = along_y[1] - along_y[0]
            gradient = np.stack([d_dfx, d_dfy, d_dfz], axis=1) * (1.0 / res)
            # Zero across an axis where the query was clamped to the edge cells.
            gradient *= ((u >= 0.0) & (u <= self._last_centre)).T
        outside = np.any((u < -0.5) | (u >= self._last_centre + 0.5), axis=0)
        if np.any(outside):
            # Outside the window only the ground is known.
            distance = np.where(outside, points[:, 2] - self.config.ground_height_m, distance)
            if gradient is not None:
                gradient[outside] = (0.0, 0.0, 1.0)
        for obstacle in self.dynamic_obstacles if include_dynamic else ():
            if gradient is None:
                distance = np.minimum(
                    distance, obstacle.shape_distance(points) - obstacle.safety_margin_m
                )
                continue
            shape_distance, shape_gradient = obstacle.shape_distance_and_gradient(points)
            shape_distance = shape_distance - obstacle.safety_margin_m
            closer = shape_distance < distance
            distance = np.where(closer, shape_distance, distance)
            gradient[closer] = shape_gradient[closer]
        return distance, gradient
