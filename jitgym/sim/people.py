"""Walking people: appearance, kinematic paths and the articulated figure's geometry.

A person is moved kinematically along a path (world ENU, metres, seconds). The figure is a
torso box, a spherical head, two legs and two arms swinging about the hip / shoulder (body-left
axis). :meth:`Person.parts` gives every part's world pose; the PyBullet body in
:mod:`jitgym.sim.world` is posed from the same numbers, and the camera's analytic silhouette
rasteriser uses them too, so geometry is defined once.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Appearance:
    """Figure size and colours (RGBA in [0, 1])."""

    height_m: float = 1.75
    shirt_rgba: tuple[float, float, float, float] = (0.8, 0.1, 0.1, 1.0)
    pants_rgba: tuple[float, float, float, float] = (0.15, 0.15, 0.35, 1.0)
    skin_rgba: tuple[float, float, float, float] = (0.85, 0.65, 0.5, 1.0)

    def __post_init__(self) -> None:
        if not 1.0 <= self.height_m <= 2.2:
            raise ValueError(f"height_m must be in [1.0, 2.2], got {self.height_m!r}")

    # Body proportions (fractions of height), one place.
    @property
    def hip_height(self) -> float:
        return 0.52 * self.height_m

    @property
    def leg_length(self) -> float:
        return 0.52 * self.height_m

    @property
    def torso_half(self) -> tuple[float, float, float]:
        s = self.height_m / 1.75
        return (0.11 * s, 0.18 * s, 0.15 * self.height_m)  # depth, width, height halves

    @property
    def head_radius(self) -> float:
        return 0.07 * self.height_m

    @property
    def head_center_height(self) -> float:
        return 0.91 * self.height_m

    @property
    def leg_half(self) -> tuple[float, float, float]:
        s = self.height_m / 1.75
        return (0.065 * s, 0.065 * s, 0.5 * self.leg_length)

    @property
    def arm_half(self) -> tuple[float, float, float]:
        s = self.height_m / 1.75
        return (0.045 * s, 0.045 * s, 0.17 * self.height_m)

    @property
    def shoulder_height(self) -> float:
        return self.hip_height + 2 * self.torso_half[2] - 0.02 * self.height_m

    def limbs(self) -> list[tuple[np.ndarray, tuple[float, float, float], tuple]]:
        """Left leg, right leg, left arm, right arm: (pivot relative to the pelvis in the
        person's frame (3,), box half extents, RGBA). Each box hangs below its pivot."""
        th, lh, ah = self.torso_half, self.leg_half, self.arm_half
        hip_y = th[1] - lh[1]
        sh_y = th[1] + ah[1]
        sh_z = self.shoulder_height - self.hip_height
        return [
            (np.array([0.0, hip_y, 0.0]), lh, self.pants_rgba),
            (np.array([0.0, -hip_y, 0.0]), lh, self.pants_rgba),
            (np.array([0.0, sh_y, sh_z]), ah, self.shirt_rgba),
            (np.array([0.0, -sh_y, sh_z]), ah, self.shirt_rgba),
        ]

    @property
    def footprint_half(self) -> tuple[float, float]:
        """Half extents (forward, lateral) of the person's bounding box on the ground."""
        return (0.3 * self.height_m / 1.75, self.torso_half[1] + 2 * self.arm_half[1])

    @functools.cached_property
    def box3d_local(self) -> np.ndarray:
        """(8, 3) corners of the upright bounding box in the person's frame (read-only)."""
        fx, fy = self.footprint_half
        local = np.array(
            [
                [sx * fx, sy * fy, z]
                for sx in (-1, 1)
                for sy in (-1, 1)
                for z in (0.0, self.height_m)
            ]
        )
        local.flags.writeable = False
        return local


class Path:
    """A walking path: position and heading as functions of time."""

    def position(self, t: float) -> np.ndarray:  # (3,) world ENU, z = 0
        raise NotImplementedError

    def velocity(self, t: float, dt: float = 0.05) -> np.ndarray:
        return (self.position(t + dt) - self.position(t - dt)) / (2 * dt)

    def heading(self, t: float) -> float:
        v = self.velocity(t)
        return math.atan2(v[1], v[0])


class PolylinePath(Path):
    """Constant-speed walk along waypoints ``(K, 2)``; stands still at the last one."""

    def __init__(self, waypoints: np.ndarray, speed_mps: float) -> None:
        w = np.asarray(waypoints, dtype=np.float64)
        if w.ndim != 2 or w.shape[1] != 2 or len(w) < 2:
            raise ValueError(f"waypoints must be (K>=2, 2), got shape {w.shape}")
        if not speed_mps > 0:
            raise ValueError(f"speed_mps must be > 0, got {speed_mps!r}")
        self.waypoints = w
        self.speed = float(speed_mps)
        seg = np.linalg.norm(np.diff(w, axis=0), axis=1)
        self._cum = np.concatenate([[0.0], np.cumsum(seg)])
        self.length = float(self._cum[-1])
        self._last_heading = math.atan2(w[-1, 1] - w[-2, 1], w[-1, 0] - w[-2, 0])

    def position(self, t: float) -> np.ndarray:
        s = min(max(t, 0.0) * self.speed, self.length)
        i = int(np.searchsorted(self._cum, s, side="right")) - 1
        i = min(max(i, 0), len(self.waypoints) - 2)
        seg = self._cum[i + 1] - self._cum[i]
        a = 0.0 if seg <= 0 else (s - self._cum[i]) / seg
        xy = self.waypoints[i] * (1 - a) + self.waypoints[i + 1] * a
        return np.array([xy[0], xy[1], 0.0])

    def velocity(self, t: float, dt: float = 0.05) -> np.ndarray:
        if t * self.speed >= self.length:
            return np.zeros(3)
        return super().velocity(t, dt)

    def heading(self, t: float) -> float:
        if t * self.speed >= self.length - 1e-6:
            return self._last_heading
        return super().heading(t)


class CrossingPath(Path):
    """A person who walks with ``base`` but sweeps back and forth across it.

    ``p(t) = b(t) + along · h(t) + lateral(t) · n(t)`` where ``h`` is the base heading, ``n`` its
    left normal and ``lateral`` a triangle wave of amplitude ``amplitude_m`` moving at
    ``lateral_speed_mps``.
    With ``along < 0`` the crossings happen between the base person and a follower behind them.
    """

    def __init__(
        self, base: Path, along_m: float, amplitude_m: float, lateral_speed_mps: float, phase: float
    ) -> None:
        if not amplitude_m > 0 or not lateral_speed_mps > 0:
            raise ValueError("amplitude_m and lateral_speed_mps must be > 0")
        self.base = base
        self.along = float(along_m)
        self.amplitude = float(amplitude_m)
        self.lateral_speed = float(lateral_speed_mps)
        self.phase = float(phase)

    def _lateral(self, t: float) -> float:
        period = 4.0 * self.amplitude / self.lateral_speed
        u = ((t / period + self.phase) % 1.0) * 4.0  # 0..4
        return self.amplitude * (u if u < 1 else 2 - u if u < 3 else u - 4)

    def position(self, t: float) -> np.ndarray:
        b = self.base.position(t)
        h = self.base.heading(t)
        c, s = math.cos(h), math.sin(h)
        lat = self._lateral(t)
        return np.array([b[0] + self.along * c - lat * s, b[1] + self.along * s + lat * c, 0.0])


@dataclass(frozen=True)
class PartPose:
    """A box part's pose: centre (3,), rotation (3, 3) world←part, half extents (3,)."""

    center: np.ndarray
    rotation: np.ndarray
    half_extents: np.ndarray
    rgba: tuple[float, float, float, float]


class Person:
    """A kinematic walker: path, appearance and role (``target``, ``distractor``, ``bystander``)."""

    def __init__(self, path: Path, appearance: Appearance, role: str, gait_phase: float = 0.0):
        if role not in ("target", "distractor", "bystander"):
            raise ValueError(f"role must be target, distractor or bystander, got {role!r}")
        self.path = path
        self.appearance = appearance
        self.role = role
        self.gait_phase = gait_phase
        self.body_id = -1  # set by the world
        self.update(0.0)

    def update(self, t: float) -> None:
        """Move to time ``t`` (s): position, heading, velocity and leg-swing angle."""
        self.position = self.path.position(t)
        self.velocity = self.path.velocity(t)
        speed = float(np.hypot(self.velocity[0], self.velocity[1]))
        self.heading = self.path.heading(t) if speed > 1e-3 else getattr(self, "heading", 0.0)
        # Stride ≈ 0.8 leg lengths per step; swing amplitude grows with speed up to 30°.
        step_hz = speed / (0.8 * self.appearance.leg_length) / 2.0
        self.gait_phase_now = self.gait_phase + 2 * math.pi * step_hz * t
        self.swing = math.radians(min(30.0, 20.0 * speed)) * math.sin(self.gait_phase_now)
        self._parts: list[PartPose] | None = None  # computed on demand, once per update

    @property
    def yaw_matrix(self) -> np.ndarray:
        c, s = math.cos(self.heading), math.sin(self.heading)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def joint_angles(self) -> tuple[float, float, float, float]:
        """Left leg, right leg, left arm, right arm swing about body-left (rad)."""
        a = self.swing
        return (a, -a, -0.8 * a, 0.8 * a)

    def parts(self) -> list[PartPose]:
        """World poses of the torso, legs, arms (boxes); the head is :meth:`head`."""
        if self._parts is None:
            self._parts = self._compute_parts()
        return self._parts

    def _compute_parts(self) -> list[PartPose]:
        ap = self.appearance
        r = self.yaw_matrix
        base = self.position + np.array([0.0, 0.0, ap.hip_height])
        th = np.array(ap.torso_half)
        out = [PartPose(base + r @ np.array([0.0, 0.0, th[2]]), r, th, ap.shirt_rgba)]
        for (pivot, half, rgba), ang in zip(ap.limbs(), self.joint_angles(), strict=True):
            half = np.array(half)
            c, s = math.cos(ang), math.sin(ang)
            ry = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
            rot = r @ ry
            center = base + r @ pivot + rot @ np.array([0.0, 0.0, -half[2]])
            out.append(PartPose(center, rot, half, rgba))
        return out

    def head(self) -> tuple[np.ndarray, float]:
        """Head centre (3,) world and radius (m)."""
        ap = self.appearance
        return self.position + np.array([0.0, 0.0, ap.head_center_height]), ap.head_radius

    def box3d_corners(self) -> np.ndarray:
        """(8, 3) corners of the person's upright bounding box (heading-aligned), world."""
        ap = self.appearance
        return self.position + ap.box3d_local @ self.yaw_matrix.T

    def sample_points(self) -> np.ndarray:
        """(K, 3) world points on the figure used for geometric visibility (ray tests)."""
        pts = [self.head()[0]]
        for part in self.parts():
            for z in (-0.6, 0.0, 0.6):
                pts.append(part.center + part.rotation @ (part.half_extents * np.array([0, 0, z])))
        return np.array(pts)
