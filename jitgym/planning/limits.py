"""Dynamic limits shared by the kinodynamic search, the B-spline optimiser and time reallocation.

One object so the three stages cannot disagree about what "feasible" means.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

LimitMetric = Literal["axis", "norm"]
_METRICS = ("axis", "norm")


@dataclass(frozen=True)
class DynamicLimits:
    """Velocity and acceleration limits of the vehicle (world ENU frame).

    Fast-Planner (``kino_algorithm.xml``) uses 3.0 m/s and 2.0 m/s² and checks them per axis.
    """

    max_velocity_mps: float = 3.0
    """Largest allowed velocity, m/s (Fast-Planner ``max_vel`` 3.0)."""
    max_acceleration_mps2: float = 2.0
    """Largest allowed acceleration, m/s² (Fast-Planner ``max_acc`` 2.0)."""
    metric: LimitMetric = "axis"
    """``"axis"``: each of x, y, z is limited separately (Fast-Planner); ``"norm"``: the
    Euclidean magnitude is limited (stricter: the speed never exceeds the limit)."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.max_velocity_mps) and self.max_velocity_mps > 0):
            raise ValueError(
                f"max_velocity_mps must be a finite value > 0, got {self.max_velocity_mps!r}"
            )
        if not (np.isfinite(self.max_acceleration_mps2) and self.max_acceleration_mps2 > 0):
            raise ValueError(
                "max_acceleration_mps2 must be a finite value > 0, "
                f"got {self.max_acceleration_mps2!r}"
            )
        if self.metric not in _METRICS:
            raise ValueError(f"metric must be one of {_METRICS}, got {self.metric!r}")

    def magnitude(self, vectors: NDArray[np.float64]) -> NDArray[np.float64]:
        """Size of each vector under :attr:`metric`.

        Args:
            vectors: (..., 3) velocities or accelerations.

        Returns:
            (...) max-abs component (``"axis"``) or Euclidean norm (``"norm"``).
        """
        vectors = np.asarray(vectors, dtype=float)
        if self.metric == "axis":
            return np.max(np.abs(vectors), axis=-1)
        return np.linalg.norm(vectors, axis=-1)
