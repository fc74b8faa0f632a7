"""Control allocation (mixer): collective thrust + body torques → per-motor rpm commands."""

from __future__ import annotations

import math

import numpy as np

from jitgym.airframe import QuadrotorParams


class Mixer:
    """Quad-X allocation with PX4-style saturation priorities.

    ``[T, τx, τy, τz]ᵀ = B f`` where ``f`` are the motor thrusts (N). Roll and pitch have priority:
    when they would saturate a motor, the collective thrust is shifted (as PX4's airmode does) and,
    if that is not enough, roll/pitch torque is scaled down. Yaw torque then gets what headroom is
    left. Returns rpm commands ``sqrt(f / kf)``.
    """

    def __init__(self, params: QuadrotorParams) -> None:
        self.params = params
        pos = params.motor_positions_body
        b = np.vstack(
            [
                np.ones(4),
                pos[:, 1],
                -pos[:, 0],
                params.yaw_signs * params.km / params.kf,
            ]
        )
        self.allocation = b
        inv = np.linalg.inv(b)
        self._inv = [[float(inv[i, j]) for j in range(4)] for i in range(4)]
        self._fmax = params.max_motor_thrust_n
        self._fmin = params.kf * params.min_rpm**2

    def thrusts(self, thrust: float, tx: float, ty: float, tz: float) -> list[float]:
        """Motor thrusts (N) for collective ``thrust`` (N) and body torques (N·m)."""
        inv = self._inv
        fmin, fmax = self._fmin, self._fmax
        base = [inv[i][0] * thrust for i in range(4)]
        rp = [inv[i][1] * tx + inv[i][2] * ty for i in range(4)]
        # Roll/pitch with priority: scale if the spread alone exceeds the motor range.
        spread = max(rp) - min(rp)
        if spread > fmax - fmin:
            k = (fmax - fmin) / spread
            rp = [v * k for v in rp]
        f = [base[i] + rp[i] for i in range(4)]
        hi, lo = max(f), min(f)
        if hi > fmax:
            shift = fmax - hi
        elif lo < fmin:
            shift = fmin - lo
        else:
            shift = 0.0
        f = [v + shift for v in f]
        # Yaw gets the remaining headroom.
        yw = [inv[i][3] * tz for i in range(4)]
        k = 1.0
        for i in range(4):
            if yw[i] > 0:
                room = fmax - f[i]
                if yw[i] > room:
                    k = min(k, max(room, 0.0) / yw[i])
            elif yw[i] < 0:
                room = f[i] - fmin
                if -yw[i] > room:
                    k = min(k, max(room, 0.0) / -yw[i])
        return [f[i] + k * yw[i] for i in range(4)]

    def rpm(self, thrust: float, tx: float, ty: float, tz: float) -> list[float]:
        """Motor rpm commands for collective ``thrust`` (N) and body torques (N·m)."""
        kf = self.params.kf
        return [math.sqrt(max(f, 0.0) / kf) for f in self.thrusts(thrust, tx, ty, tz)]
