"""Uniform cubic B-splines in world ENU (metres, seconds): evaluation, derivatives and fitting.

Control points ``Q_0 … Q_{K-1}`` with knot span ``dt``; the curve is defined on
``t ∈ [0, (K - 3) dt]`` and span ``i`` (``t ∈ [i dt, (i + 1) dt)``) uses ``Q_i … Q_{i+3}``. With
``s = t / dt - i`` (matrix form, as Fast-Planner's ``NonUniformBspline`` for uniform knots):

    p(s) = [1 s s² s³] · M · [Q_i Q_{i+1} Q_{i+2} Q_{i+3}]ᵀ,
    M = 1/6 [[1, 4, 1, 0], [-3, 0, 3, 0], [3, -6, 3, 0], [-1, 3, -3, 1]]

and the k-th time derivative is the k-th s-derivative of the power basis divided by ``dt^k``.
At knot ``i``: ``p = (Q_i + 4 Q_{i+1} + Q_{i+2}) / 6``, ``v = (Q_{i+2} - Q_i) / (2 dt)``,
``a = (Q_i - 2 Q_{i+1} + Q_{i+2}) / dt²``.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from jitgym.planning.limits import DynamicLimits

FloatArray = NDArray[np.float64]

# p(s) = [1 s s² s³] · BASIS · Q (uniform cubic B-spline basis matrix).
BASIS = (
    np.array(
        [[1.0, 4.0, 1.0, 0.0], [-3.0, 0.0, 3.0, 0.0], [3.0, -6.0, 3.0, 0.0], [-1.0, 3.0, -3.0, 1.0]]
    )
    / 6.0
)

# Entry j - k of row k: j! / (j - k)!, the factor in d^k/ds^k s^j = j!/(j-k)! s^(j-k), j >= k.
_DERIVATIVE_FACTORS = (
    np.array([1.0, 1.0, 1.0, 1.0]),
    np.array([1.0, 2.0, 3.0]),
    np.array([2.0, 6.0]),
    np.array([6.0]),
)


def _as_vector3(value: ArrayLike, name: str) -> FloatArray:
    vector = np.asarray(value, dtype=float)
    if vector.shape != (3,) or not np.all(np.isfinite(vector)):
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    return vector


def boundary_control_points(
    position_m: ArrayLike,
    velocity_mps: ArrayLike,
    acceleration_mps2: ArrayLike,
    knot_span_s: float,
) -> FloatArray:
    """The three control points that give a knot the stated position, velocity and acceleration.

    Inverts ``p = (Q0 + 4 Q1 + Q2)/6``, ``v = (Q2 - Q0)/(2 dt)``, ``a = (Q0 - 2 Q1 + Q2)/dt²``:
    ``Q1 = p - a dt²/6``, ``Q0,2 = Q1 + a dt²/2 ∓ v dt``.

    Returns:
        (3, 3) control points, world ENU, m.
    """
    p = _as_vector3(position_m, "position_m")
    v = _as_vector3(velocity_mps, "velocity_mps")
    a = _as_vector3(acceleration_mps2, "acceleration_mps2")
    dt = float(knot_span_s)
    middle = p - a * dt**2 / 6.0
    return np.stack([middle + a * dt**2 / 2 - v * dt, middle, middle + a * dt**2 / 2 + v * dt])


class UniformBspline:
    """Uniform cubic B-spline trajectory, time measured from its start (seconds).

    Args:
        control_points_m: (K, 3) control points, world ENU, m, K >= 4.
        knot_span_s: knot span ``dt`` > 0, s.
    """

    degree = 3

    def __init__(self, control_points_m: ArrayLike, knot_span_s: float) -> None:
        points = np.array(control_points_m, dtype=float)
        if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] < 4:
            raise ValueError(
                f"control_points_m must have shape (K, 3) with K >= 4, got shape {points.shape}"
            )
        if not np.all(np.isfinite(points)):
            raise ValueError("control_points_m must be finite")
        if not (np.isfinite(knot_span_s) and knot_span_s > 0):
            raise ValueError(f"knot_span_s must be a finite value > 0 s, got {knot_span_s!r}")
        points.flags.writeable = False
        self._points = points
        self._dt = float(knot_span_s)

    @property
    def control_points_m(self) -> FloatArray:
        """(K, 3) read-only control points, world ENU, m."""
        return self._points

    @property
    def knot_span_s(self) -> float:
        """Knot span ``dt``, s."""
        return self._dt

    @property
    def num_segments(self) -> int:
        """Number of spans, ``K - 3``."""
        return self._points.shape[0] - 3

    @property
    def duration_s(self) -> float:
        """Length of the defined interval, ``(K - 3) dt``, s."""
        return self.num_segments * self._dt

    def with_knot_span(self, knot_span_s: float) -> UniformBspline:
        """Same control points, different knot span (time scaling by ``knot_span_s / dt``)."""
        return UniformBspline(self._points, knot_span_s)

    def with_control_points(self, control_points_m: ArrayLike) -> UniformBspline:
        """Same knot span, new control points."""
        return UniformBspline(control_points_m, self._dt)

    def evaluate(self, times_s: ArrayLike, derivative: int = 0) -> FloatArray:
        """Position or a time derivative at the given times.

        Args:
            times_s: (M,) times from the start, s; clamped to ``[0, duration_s]``.
            derivative: 0 position (m), 1 velocity (m/s), 2 acceleration (m/s²), 3 jerk (m/s³).

        Returns:
            (M, 3) values in world ENU.
        """
        if derivative not in (0, 1, 2, 3):
            raise ValueError(f"derivative must be 0, 1, 2 or 3, got {derivative!r}")
        t = np.atleast_1d(np.asarray(times_s, dtype=float))
        if t.ndim != 1:
            raise ValueError(f"times_s must be a scalar or shape (M,), got shape {t.shape}")
        u = np.clip(t / self._dt, 0.0, float(self.num_segments))
        span = np.minimum(np.floor(u).astype(np.int64), self.num_segments - 1)
        s = (u - span)[:, None]
        # d^k/ds^k of [1 s s² s³]: zeros for the first k entries, then factor * s^(j - k).
        powers = np.zeros((len(t), 4))
        factors = _DERIVATIVE_FACTORS[derivative]
        for j in range(derivative, 4):
            powers[:, j] = factors[j - derivative] * s[:, 0] ** (j - derivative)
        weights = powers @ BASIS  # (M, 4) weights of Q_span … Q_span+3
        window = self._points[span[:, None] + np.arange(4)]  # (M, 4, 3)
        return np.einsum("mk,mkd->md", weights, window) / self._dt**derivative

    def position(self, times_s: ArrayLike) -> FloatArray:
        """(M, 3) position, world ENU, m, at ``times_s`` (M,) s."""
        return self.evaluate(times_s, 0)

    def velocity(self, times_s: ArrayLike) -> FloatArray:
        """(M, 3) velocity, world ENU, m/s, at ``times_s`` (M,) s."""
        return self.evaluate(times_s, 1)

    def acceleration(self, times_s: ArrayLike) -> FloatArray:
        """(M, 3) acceleration, world ENU, m/s², at ``times_s`` (M,) s."""
        return self.evaluate(times_s, 2)

    def jerk(self, times_s: ArrayLike) -> FloatArray:
        """(M, 3) jerk, world ENU, m/s³, at ``times_s`` (M,) s."""
        return self.evaluate(times_s, 3)

    def derivative_control_points(self, order: int = 1) -> FloatArray:
        """Control points of the ``order``-th derivative (a uniform B-spline of degree 3 - order).

        ``V_i = (Q_{i+1} - Q_i) / dt`` (m/s), ``A_i = (V_{i+1} - V_i) / dt`` (m/s²),
        ``J_i = (A_{i+1} - A_i) / dt`` (m/s³).

        Returns:
            (K - order, 3) array.
        """
        if order not in (1, 2, 3):
            raise ValueError(f"order must be 1, 2 or 3, got {order!r}")
        return np.diff(self._points, n=order, axis=0) / self._dt**order

    def sample_times(self, samples_per_span: int = 8) -> FloatArray:
        """(num_segments * samples_per_span + 1,) evenly spaced times over the curve, s."""
        return np.linspace(0.0, self.duration_s, self.num_segments * samples_per_span + 1)

    def max_velocity(
        self, metric: Literal["axis", "norm"] = "axis", samples_per_span: int = 16
    ) -> float:
        """Largest velocity on the curve, m/s, by dense sampling.

        Args:
            metric: ``"axis"`` largest absolute component, ``"norm"`` largest speed.
            samples_per_span: samples per knot span.
        """
        velocity = self.velocity(self.sample_times(samples_per_span))
        return float(np.max(DynamicLimits(metric=metric).magnitude(velocity)))

    def max_acceleration(self, metric: Literal["axis", "norm"] = "axis") -> float:
        """Largest acceleration on the curve, m/s².

        Exact from the acceleration control points: a cubic B-spline's acceleration is a
        piecewise-linear curve through them, and both metrics are convex along a line.
        """
        acceleration = self.derivative_control_points(2)
        return float(np.max(DynamicLimits(metric=metric).magnitude(acceleration)))


def fit_bspline(
    positions_m: ArrayLike,
    knot_span_s: float,
    start_velocity_mps: ArrayLike,
    start_acceleration_mps2: ArrayLike,
    end_velocity_mps: ArrayLike,
    end_acceleration_mps2: ArrayLike,
) -> UniformBspline:
    """Fit a uniform cubic B-spline to positions sampled every ``knot_span_s``.

    Fast-Planner's ``parameterizeToBspline``: sample ``k`` (time ``k dt``) maps to knot ``k``,
    giving ``K + 2`` control points for ``K`` samples. Here the boundary conditions (first and last
    sample position, start and end velocity and acceleration) hold exactly through
    :func:`boundary_control_points`, and the interior control points are the least-squares fit of
    the interior samples (Fast-Planner weighs all rows equally instead, which lets the start state
    drift slightly off the vehicle's).

    Args:
        positions_m: (K, 3) samples, world ENU, m, K >= 4, at times ``0, dt, …, (K-1) dt``.
        knot_span_s: sample spacing ``dt`` = knot span, s.
        start_velocity_mps, start_acceleration_mps2: (3,) state at the first sample.
        end_velocity_mps, end_acceleration_mps2: (3,) state at the last sample.

    Returns:
        The spline, duration ``(K - 1) dt``.
    """
    samples = np.asarray(positions_m, dtype=float)
    if samples.ndim != 2 or samples.shape[1] != 3 or samples.shape[0] < 4:
        raise ValueError(f"positions_m must have shape (K, 3) with K >= 4, got {samples.shape}")
    if not (np.isfinite(knot_span_s) and knot_span_s > 0):
        raise ValueError(f"knot_span_s must be a finite value > 0 s, got {knot_span_s!r}")
    n_samples = samples.shape[0]
    n_points = n_samples + 2
    control = np.zeros((n_points, 3))
    control[:3] = boundary_control_points(
        samples[0], start_velocity_mps, start_acceleration_mps2, knot_span_s
    )
    control[-3:] = boundary_control_points(
        samples[-1], end_velocity_mps, end_acceleration_mps2, knot_span_s
    )
    n_free = n_points - 6
    if n_free > 0:
        # Interior samples k = 1 … K-2: (Q_k + 4 Q_{k+1} + Q_{k+2}) / 6 = P_k.
        rows = np.zeros((n_samples - 2, n_points))
        for row, k in enumerate(range(1, n_samples - 1)):
            rows[row, k : k + 3] = (1 / 6, 4 / 6, 1 / 6)
        known = np.r_[0:3, n_points - 3 : n_points]
        free = np.arange(3, n_points - 3)
        rhs = samples[1:-1] - rows[:, known] @ control[known]
        control[free] = np.linalg.lstsq(rows[:, free], rhs, rcond=None)[0]
    return UniformBspline(control, knot_span_s)
