"""Synthetic obstacle scenes with LiDAR-like surface points, for tests, the benchmark and figures.

Obstacles stand on the ground (z = 0, world ENU, metres) and know their exact signed distance,
so a planned trajectory can be checked against the ground truth rather than against the map.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from jitgym.planning.esdf import DynamicObstacle

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Box:
    """Axis-aligned box between ``lower_m`` and ``upper_m`` (world ENU, m)."""

    lower_m: tuple[float, float, float]
    upper_m: tuple[float, float, float]

    def __post_init__(self) -> None:
        if not np.all(np.asarray(self.upper_m) > np.asarray(self.lower_m)):
            raise ValueError(f"upper_m {self.upper_m} must exceed lower_m {self.lower_m} per axis")

    def signed_distance(self, points_m: ArrayLike) -> FloatArray:
        """(M,) exact signed distance of ``points_m`` (M, 3) to the box, m (negative inside)."""
        points = np.atleast_2d(np.asarray(points_m, dtype=float))
        lower, upper = np.asarray(self.lower_m), np.asarray(self.upper_m)
        centre, half = (lower + upper) / 2, (upper - lower) / 2
        q = np.abs(points - centre) - half
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        inside = np.minimum(np.max(q, axis=1), 0.0)
        return outside + inside

    def volume_points(self, spacing_m: float) -> FloatArray:
        """(N, 3) points filling the box on a grid ``spacing_m`` apart (a solid volume)."""
        axes = [
            np.arange(lo, hi + 1e-9, spacing_m)
            for lo, hi in zip(self.lower_m, self.upper_m, strict=True)
        ]
        return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)

    def surface_points(self, spacing_m: float) -> FloatArray:
        """(N, 3) points on the five faces above the ground, about ``spacing_m`` apart."""
        lower, upper = np.asarray(self.lower_m), np.asarray(self.upper_m)
        faces = []
        for axis in range(3):
            others = [a for a in range(3) if a != axis]
            grids = np.meshgrid(
                *[
                    np.linspace(
                        lower[a],
                        upper[a],
                        max(2, int(np.ceil((upper[a] - lower[a]) / spacing_m)) + 1),
                    )
                    for a in others
                ],
                indexing="ij",
            )
            sides = (upper[axis],) if axis == 2 else (lower[axis], upper[axis])
            for value in sides:
                face = np.zeros((grids[0].size, 3))
                face[:, others[0]] = grids[0].ravel()
                face[:, others[1]] = grids[1].ravel()
                face[:, axis] = value
                faces.append(face)
        return np.concatenate(faces)


@dataclass(frozen=True)
class Pillar:
    """Vertical cylinder standing on the ground (world ENU, m)."""

    center_xy_m: tuple[float, float]
    radius_m: float
    height_m: float

    def signed_distance(self, points_m: ArrayLike) -> FloatArray:
        """(M,) exact signed distance of ``points_m`` (M, 3) to the cylinder, m."""
        points = np.atleast_2d(np.asarray(points_m, dtype=float))
        radial = np.hypot(points[:, 0] - self.center_xy_m[0], points[:, 1] - self.center_xy_m[1])
        d_radial = radial - self.radius_m
        d_axial = np.abs(points[:, 2] - self.height_m / 2) - self.height_m / 2
        outside = np.hypot(np.maximum(d_radial, 0.0), np.maximum(d_axial, 0.0))
        return outside + np.minimum(np.maximum(d_radial, d_axial), 0.0)

    def surface_points(self, spacing_m: float) -> FloatArray:
        """(N, 3) points on the side and top, about ``spacing_m`` apart."""
        n_around = max(8, int(np.ceil(2 * np.pi * self.radius_m / spacing_m)))
        angles = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
        heights = np.linspace(0.0, self.height_m, max(2, int(np.ceil(self.height_m / spacing_m))))
        a, h = np.meshgrid(angles, heights, indexing="ij")
        cx, cy = self.center_xy_m
        side = np.stack(
            [
                cx + self.radius_m * np.cos(a.ravel()),
                cy + self.radius_m * np.sin(a.ravel()),
                h.ravel(),
            ],
            axis=1,
        )
        rings = np.arange(0.0, self.radius_m, spacing_m)
        top = [np.array([[cx, cy, self.height_m]])]
        for ring in rings[1:]:
            n = max(6, int(np.ceil(2 * np.pi * ring / spacing_m)))
            phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
            top.append(
                np.stack(
                    [cx + ring * np.cos(phi), cy + ring * np.sin(phi), np.full(n, self.height_m)],
                    axis=1,
                )
            )
        return np.concatenate([side, *top])


Obstacle = Box | Pillar


@dataclass(frozen=True, eq=False)
class SyntheticScene:
    """Obstacles, their sampled surface points and a start/goal pair."""

    obstacles: tuple[Obstacle, ...]
    points_m: FloatArray
    """(N, 3) LiDAR-like hits on the obstacles and the ground, world ENU, m."""
    start_m: FloatArray
    """(3,) start position, m."""
    start_velocity_mps: FloatArray
    """(3,) start velocity, m/s."""
    goal_m: FloatArray
    """(3,) goal position, m."""
    people: tuple[DynamicObstacle, ...] = ()
    """Moving obstacles (their surface points are in ``points_m``, as a LiDAR sees them)."""

    def signed_distance(self, points_m: ArrayLike) -> FloatArray:
        """(M,) exact distance to the nearest obstacle or the ground (z = 0), m."""
        points = np.atleast_2d(np.asarray(points_m, dtype=float))
        distance = points[:, 2].copy()
        for obstacle in self.obstacles:
            distance = np.minimum(distance, obstacle.signed_distance(points))
        for person in self.people:
            distance = np.minimum(distance, person.shape_distance(points))
        return distance


def scene_points(
    obstacles: tuple[Obstacle, ...],
    rng: np.random.Generator,
    spacing_m: float = 0.1,
    noise_m: float = 0.02,
    ground_points: int = 3000,
    ground_radius_m: float = 8.0,
) -> FloatArray:
    """Surface points of ``obstacles`` plus random ground returns, with Gaussian range noise.

    Args:
        obstacles: shapes to sample.
        rng: random generator (noise and ground points).
        spacing_m: surface sample spacing, m.
        noise_m: standard deviation of the per-axis noise, m (MID-360 ≈ 2 cm).
        ground_points: number of ground returns within ``ground_radius_m`` of the origin.
        ground_radius_m: radius of the ground disc, m.

    Returns:
        (N, 3) world ENU points, m.
    """
    parts = [obstacle.surface_points(spacing_m) for obstacle in obstacles]
    radius = ground_radius_m * np.sqrt(rng.uniform(size=ground_points))
    angle = rng.uniform(0, 2 * np.pi, ground_points)
    parts.append(
        np.stack([radius * np.cos(angle), radius * np.sin(angle), np.zeros(ground_points)], axis=1)
    )
    points = np.concatenate(parts)
    return points + rng.normal(0.0, noise_m, points.shape)


def random_cluttered_scene(
    rng: np.random.Generator,
    n_pillars: int = 18,
    n_boxes: int = 6,
    extent_m: float = 7.0,
    goal_distance_m: tuple[float, float] = (5.0, 7.0),
    keep_free_m: float = 1.0,
    max_start_speed_mps: float = 1.5,
) -> SyntheticScene:
    """Pillars and boxes scattered over ``[-extent, extent]²`` with a start at the origin.

    The start is at 1.2–2.0 m height with a random velocity of at most ``max_start_speed_mps``
    (a replan mid-flight); the goal lies ``goal_distance_m`` away at 1.0–2.0 m height.
    Obstacles are kept ``keep_free_m`` away from the start and the goal.
    """
    start = np.array([0.0, 0.0, rng.uniform(1.2, 2.0)])
    heading = rng.uniform(0, 2 * np.pi)
    distance = rng.uniform(*goal_distance_m)
    goal = np.array([distance * np.cos(heading), distance * np.sin(heading), rng.uniform(1.0, 2.0)])
    speed = rng.uniform(0, max_start_speed_mps)
    direction = rng.normal(size=3) * np.array([1.0, 1.0, 0.2])
    velocity = speed * direction / np.linalg.norm(direction)
    obstacles: list[Obstacle] = []
    attempts = 0
    while len(obstacles) < n_pillars + n_boxes and attempts < 1000:
        attempts += 1
        centre = rng.uniform(-extent_m, extent_m, 2)
        if len(obstacles) < n_pillars:
            obstacle: Obstacle = Pillar(
                (float(centre[0]), float(centre[1])),
                float(rng.uniform(0.15, 0.4)),
                float(rng.uniform(2.0, 4.0)),
            )
        else:
            half = rng.uniform(0.25, 0.75, 2)
            obstacle = Box(
                (float(centre[0] - half[0]), float(centre[1] - half[1]), 0.0),
                (
                    float(centre[0] + half[0]),
                    float(centre[1] + half[1]),
                    float(rng.uniform(0.5, 3.0)),
                ),
            )
        if np.min(obstacle.signed_distance(np.stack([start, goal]))) < keep_free_m:
            continue
        obstacles.append(obstacle)
    points = scene_points(tuple(obstacles), rng)
    return SyntheticScene(tuple(obstacles), points, start, velocity, goal)


def person_points(person: DynamicObstacle, spacing_m: float = 0.1) -> FloatArray:
    """(N, 3) points on the side of a cylindrical ``person`` (``height_m`` must be set)."""
    if person.height_m is None:
        raise ValueError("person_points needs a cylinder (height_m set), got a sphere")
    base = np.asarray(person.position_m) - (0.0, 0.0, person.height_m / 2)
    shape = Pillar((float(base[0]), float(base[1])), person.radius_m, person.height_m)
    return shape.surface_points(spacing_m) + (0.0, 0.0, base[2])


def demo_scene(seed: int = 0) -> SyntheticScene:
    """A fixed scene for the documentation figure: a wall that forces a detour, pillars, and a
    walking person on the way (kept out of the static map, added back as a moving obstacle).

    The start is at (-3.5, 0, 1.5) m moving east at 1 m/s, the goal at (3.2, 0.4, 1.5) m.
    """
    rng = np.random.default_rng(seed)
    obstacles: tuple[Obstacle, ...] = (
        Box((-0.5, -2.4, 0.0), (0.5, 1.0, 3.0)),
        Pillar((-2.2, 1.6), 0.3, 3.5),
        Pillar((-2.5, -1.5), 0.35, 3.5),
        Pillar((1.8, 2.9), 0.3, 3.5),
        Pillar((2.5, -1.0), 0.4, 3.5),
        Pillar((-1.0, 3.6), 0.25, 3.5),
        Box((2.8, 0.9, 0.0), (3.6, 1.7, 2.5)),
        Pillar((-3.8, -3.5), 0.3, 3.0),
        Pillar((4.2, -3.0), 0.3, 3.0),
    )
    person = DynamicObstacle((1.2, 1.6, 0.9), radius_m=0.3, height_m=1.8)
    points = np.concatenate([scene_points(obstacles, rng), person_points(person)])
    return SyntheticScene(
        obstacles=obstacles,
        points_m=points,
        start_m=np.array([-3.5, 0.0, 1.5]),
        start_velocity_mps=np.array([1.0, 0.0, 0.0]),
        goal_m=np.array([3.2, 0.4, 1.5]),
        people=(person,),
    )
