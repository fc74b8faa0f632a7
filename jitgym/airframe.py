"""The airframe: the quadrotor's physical parameters (the one place they live) and its state.

Both the dynamics (:mod:`jitgym.sim.quadrotor`) and the PX4-style cascade
(:mod:`jitgym.control`) read these numbers, so they sit below both and import nothing else from
:mod:`jitgym`. Frames: position and velocity world ENU, body rates body FLU, SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

GRAVITY = 9.81  # m/s²


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters of the airframe, SI units throughout.

    Motor order (PX4 quad-X): 0 front-right (CCW), 1 rear-left (CCW), 2 front-left (CW),
    3 rear-right (CW). A CCW propeller (seen from above) pushes the body clockwise, so its yaw
    torque sign ``s_i`` is -1.
    """

    mass_kg: float = 1.5
    inertia_kgm2: tuple[float, float, float] = (0.015, 0.015, 0.027)  # Ixx, Iyy, Izz (body FLU)
    arm_m: float = 0.175  # centre of mass to motor axis; diagonal 0.35 m
    kf: float = 7.6e-8  # thrust coefficient, N / rpm²
    km: float = 1.22e-9  # yaw-torque coefficient, N·m / rpm² (km / kf = 0.016 m)
    max_rpm: float = 11000.0  # f_max = kf · max_rpm² = 9.2 N per motor; thrust-to-weight 2.5
    min_rpm: float = 0.0
    motor_time_constant_s: float = 0.03
    drag_coeff: tuple[float, float, float] = (0.30, 0.30, 0.45)  # N per m/s, body FLU axes
    rot_drag_coeff: float = 1e-3  # N·m per rad/s
    collision_radius_m: float = 0.26  # arms + propeller tips (cylinder radius)
    collision_half_height_m: float = 0.07
    bottom_offset_m: float = 0.08  # centre of mass above the landing-gear feet

    def __post_init__(self) -> None:
        if not self.mass_kg > 0:
            raise ValueError(f"mass_kg must be > 0, got {self.mass_kg!r}")
        if len(self.inertia_kgm2) != 3 or min(self.inertia_kgm2) <= 0:
            raise ValueError(
                f"inertia_kgm2 must be three positive values, got {self.inertia_kgm2!r}"
            )
        for name in ("arm_m", "kf", "km", "max_rpm", "motor_time_constant_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0 <= self.min_rpm < self.max_rpm:
            raise ValueError(f"min_rpm must be in [0, max_rpm), got {self.min_rpm!r}")
        if self.thrust_to_weight <= 1.0:
            raise ValueError(
                f"kf·max_rpm² gives thrust-to-weight {self.thrust_to_weight:.2f}; it must be > 1"
            )

    @property
    def motor_positions_body(self) -> np.ndarray:
        """(4, 3) motor positions in body FLU, metres, in motor order."""
        a = self.arm_m / math.sqrt(2.0)
        return np.array([[a, -a, 0.0], [-a, a, 0.0], [a, a, 0.0], [-a, -a, 0.0]])

    @property
    def yaw_signs(self) -> np.ndarray:
        return np.array([-1.0, -1.0, 1.0, 1.0])

    @property
    def max_motor_thrust_n(self) -> float:
        return self.kf * self.max_rpm**2

    @property
    def hover_rpm(self) -> float:
        return math.sqrt(self.mass_kg * GRAVITY / (4.0 * self.kf))

    @property
    def thrust_to_weight(self) -> float:
        return 4.0 * self.max_motor_thrust_n / (self.mass_kg * GRAVITY)

    @property
    def max_torque_nm(self) -> np.ndarray:
        """Largest body torque per axis (one side at full thrust, the other at zero), N·m."""
        a = self.arm_m / math.sqrt(2.0)
        f = self.max_motor_thrust_n
        return np.array([2 * a * f, 2 * a * f, 2 * self.km * self.max_rpm**2])


@dataclass
class QuadrotorState:
    """Mutable state, world ENU / body FLU. Read it through :class:`Quadrotor`'s properties."""

    position: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    velocity: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    quaternion: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 1.0])  # x, y, z, w
    body_rates: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    rpm: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
