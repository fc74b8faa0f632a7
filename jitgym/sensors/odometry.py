"""Odometry standing in for FAST-LIO: the drone's pose and velocity with small noise.

Noise is white Gaussian per reading (position m, velocity m/s, attitude rad as a small rotation
about a random axis), drawn from the generator passed in, so readings are reproducible.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jitgym.sim.frames import matrix_to_quat, quat_to_matrix
from jitgym.sim.quadrotor import Quadrotor


@dataclass(frozen=True)
class OdometryConfig:
    position_std_m: float = 0.02
    velocity_std_mps: float = 0.03
    attitude_std_deg: float = 0.3

    def __post_init__(self) -> None:
        for name in ("position_std_m", "velocity_std_mps", "attitude_std_deg"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class OdometryReading:
    """World ENU position (3,), velocity (3,), body→world quaternion (x, y, z, w), FLU rates."""

    position: np.ndarray
    velocity: np.ndarray
    quaternion: np.ndarray
    body_rates: np.ndarray

    @property
    def rotation(self) -> np.ndarray:
        return quat_to_matrix(self.quaternion)


class Odometry:
    def __init__(self, config: OdometryConfig | None = None) -> None:
        self.config = config or OdometryConfig()

    def read(self, drone: Quadrotor, rng: np.random.Generator) -> OdometryReading:
        cfg = self.config
        pos = drone.position + rng.normal(0.0, cfg.position_std_m, 3)
        vel = drone.velocity + rng.normal(0.0, cfg.velocity_std_mps, 3)
        rot = drone.rotation
        if cfg.attitude_std_deg > 0:
            # Small random rotation: R_noise ≈ exp([δ]×) with δ ~ N(0, σ²) per axis.
            d = rng.normal(0.0, np.radians(cfg.attitude_std_deg), 3)
            theta = float(np.linalg.norm(d))
            if theta > 0:
                k = d / theta
                kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
                rot = (np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx) @ rot
        return OdometryReading(pos, vel, matrix_to_quat(rot), drone.body_rates)
