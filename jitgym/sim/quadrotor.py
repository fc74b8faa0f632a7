"""The quadrotor's rigid-body dynamics (its parameters: :mod:`jitgym.airframe`).

The airframe is a LiDAR-carrying X quadrotor of the paper's class (≈1.5 kg, 0.35 m motor-to-motor
diagonal, 7-inch propellers, an onboard computer and a MID-360-like LiDAR on top).

Model, integrated in closed form per physics step ``dt`` (semi-implicit Euler for translation,
exponential map for attitude):

* motor lag        ``rpm += (rpm_cmd - rpm) (1 - exp(-dt / tau_motor))``
* per-motor thrust ``f_i = kf rpm_i²`` along body +z at the motor position ``r_i``
* yaw torque       ``tau_z = Σ s_i km rpm_i²`` with ``s_i = ±1`` from the spin direction
* roll / pitch     ``tau = Σ r_i × f_i``
* linear drag      ``F_d = -R diag(c) Rᵀ v`` (body-frame coefficients, N per m/s)
* rotation         ``I ω̇ = tau - ω × I ω - c_rot ω``

Frames (see :mod:`jitgym.sim.frames`): position and velocity in world ENU, body rates in body FLU.

The hot loop is written with Python floats rather than small numpy arrays: at 240 Hz a numpy
call costs about as much as the whole step, and the budget is ≥ 100× real time.
"""

from __future__ import annotations

import math

import numpy as np

from jitgym.airframe import GRAVITY, QuadrotorParams, QuadrotorState

__all__ = ["GRAVITY", "Quadrotor", "QuadrotorParams", "QuadrotorState"]


class Quadrotor:
    """Rigid-body quadrotor with first-order motors, drag and a flat-ground contact.

    Ground contact: the ground is z = 0; when the feet (``bottom_offset_m`` below the centre of
    mass) reach it, the downward velocity is removed, horizontal velocity and body rates are damped
    and the attitude is levelled. ``last_impact_speed`` holds the vertical speed at the last
    touchdown (m/s), so a task can tell a landing from a crash.
    """

    def __init__(self, params: QuadrotorParams | None = None) -> None:
        self.params = params or QuadrotorParams()
        p = self.params
        self.state = QuadrotorState()
        self.external_force_world = [0.0, 0.0, 0.0]  # N, set by disturbances
        self.on_ground = False
        self.last_impact_speed = 0.0
        self.max_impact_speed = 0.0
        pos = p.motor_positions_body
        self._mx = [float(v) for v in pos[:, 0]]
        self._my = [float(v) for v in pos[:, 1]]
        self._ys = [float(v) for v in p.yaw_signs]
        self._ixx, self._iyy, self._izz = (float(v) for v in p.inertia_kgm2)

    # ---- named reads (copies, numpy) -------------------------------------------------------
    @property
    def position(self) -> np.ndarray:
        """(3,) world ENU position of the centre of mass, metres."""
        return np.array(self.state.position)

    @property
    def velocity(self) -> np.ndarray:
        """(3,) world ENU velocity, m/s."""
        return np.array(self.state.velocity)

    @property
    def quaternion(self) -> np.ndarray:
        """(4,) body-to-world quaternion (x, y, z, w)."""
        return np.array(self.state.quaternion)

    @property
    def body_rates(self) -> np.ndarray:
        """(3,) angular velocity in body FLU, rad/s."""
        return np.array(self.state.body_rates)

    @property
    def rotation(self) -> np.ndarray:
        from jitgym.sim.frames import quat_to_matrix

        return quat_to_matrix(self.state.quaternion)

    @property
    def rpm(self) -> np.ndarray:
        return np.array(self.state.rpm)

    def reset(
        self,
        position: np.ndarray,
        yaw: float = 0.0,
        velocity: np.ndarray | None = None,
        hover: bool = True,
    ) -> None:
        """Place the drone level at ``position`` with heading ``yaw`` (rad)."""
        s = self.state
        s.position = [float(v) for v in position]
        s.velocity = [0.0, 0.0, 0.0] if velocity is None else [float(v) for v in velocity]
        s.quaternion = [0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)]
        s.body_rates = [0.0, 0.0, 0.0]
        s.rpm = [self.params.hover_rpm if hover else 0.0] * 4
        self.external_force_world = [0.0, 0.0, 0.0]
        self.on_ground = s.position[2] <= self.params.bottom_offset_m + 1e-9
        self.last_impact_speed = 0.0
        self.max_impact_speed = 0.0

    def step(self, rpm_cmd: list[float], dt: float) -> None:
        """Advance the dynamics by ``dt`` seconds with motor commands ``rpm_cmd`` (4 values)."""
        p = self.params
        s = self.state
        # Motor lag, exact for a first-order system over dt.
        alpha = 1.0 - math.exp(-dt / p.motor_time_constant_s)
        rpm = s.rpm
        lo, hi = p.min_rpm, p.max_rpm
        for i in range(4):
            c = rpm_cmd[i]
            c = lo if c < lo else hi if c > hi else c
            rpm[i] += (c - rpm[i]) * alpha
        kf, km = p.kf, p.km
        f0, f1, f2, f3 = (kf * r * r for r in rpm)
        thrust = f0 + f1 + f2 + f3
        mx, my, ys = self._mx, self._my, self._ys
        tx = my[0] * f0 + my[1] * f1 + my[2] * f2 + my[3] * f3
        ty = -(mx[0] * f0 + mx[1] * f1 + mx[2] * f2 + mx[3] * f3)
        tz = km * (
            ys[0] * rpm[0] ** 2 + ys[1] * rpm[1] ** 2 + ys[2] * rpm[2] ** 2 + ys[3] * rpm[3] ** 2
        )

        qx, qy, qz, qw = s.quaternion
        # Rotation matrix columns (body axes in world).
        r00 = 1 - 2 * (qy * qy + qz * qz)
        r01 = 2 * (qx * qy - qw * qz)
        r02 = 2 * (qx * qz + qw * qy)
        r10 = 2 * (qx * qy + qw * qz)
        r11 = 1 - 2 * (qx * qx + qz * qz)
        r12 = 2 * (qy * qz - qw * qx)
        r20 = 2 * (qx * qz - qw * qy)
        r21 = 2 * (qy * qz + qw * qx)
        r22 = 1 - 2 * (qx * qx + qy * qy)

        vx, vy, vz = s.velocity
        # Drag in the body frame: v_b = Rᵀ v, F_b = -c ⊙ v_b, F_w = R F_b.
        cx, cy, cz = p.drag_coeff
        vbx = r00 * vx + r10 * vy + r20 * vz
        vby = r01 * vx + r11 * vy + r21 * vz
        vbz = r02 * vx + r12 * vy + r22 * vz
        fbx, fby, fbz = -cx * vbx, -cy * vby, -cz * vbz + thrust
        ext = self.external_force_world
        m = p.mass_kg
        ax = (r00 * fbx + r01 * fby + r02 * fbz + ext[0]) / m
        ay = (r10 * fbx + r11 * fby + r12 * fbz + ext[1]) / m
        az = (r20 * fbx + r21 * fby + r22 * fbz + ext[2]) / m - GRAVITY
        vx += ax * dt
        vy += ay * dt
        vz += az * dt
        px, py, pz = s.position
        px += vx * dt
        py += vy * dt
        pz += vz * dt

        # I ω̇ = τ - ω × Iω - c_rot ω  (diagonal inertia)
        wx, wy, wz = s.body_rates
        ixx, iyy, izz = self._ixx, self._iyy, self._izz
        crot = p.rot_drag_coeff
        wx += dt * (tx - (iyy - izz) * wy * wz - crot * wx) / ixx
        wy += dt * (ty - (izz - ixx) * wz * wx - crot * wy) / iyy
        wz += dt * (tz - (ixx - iyy) * wx * wy - crot * wz) / izz

        # Ground contact at the feet.
        z_feet = pz - p.bottom_offset_m
        if z_feet <= 0.0:
            if not self.on_ground:
                self.last_impact_speed = -vz if vz < 0 else 0.0
                self.max_impact_speed = max(self.max_impact_speed, self.last_impact_speed)
            pz = p.bottom_offset_m
            if vz < 0.0:
                vz = 0.0
            damp = math.exp(-dt / 0.05)  # friction stops sliding within ~0.1 s
            vx *= damp
            vy *= damp
            wx *= damp
            wy *= damp
            wz *= damp
            # Level the airframe on its legs: pull roll and pitch towards zero.
            qx *= damp
            qy *= damp
            self.on_ground = True
        else:
            self.on_ground = False

        # q ← q ⊗ exp(ω dt / 2)
        wn = math.sqrt(wx * wx + wy * wy + wz * wz)
        if wn > 1e-12:
            half = 0.5 * wn * dt
            sn = math.sin(half) / wn
            dx, dy, dz, dw = wx * sn, wy * sn, wz * sn, math.cos(half)
            qx, qy, qz, qw = (
                qw * dx + qx * dw + qy * dz - qz * dy,
                qw * dy - qx * dz + qy * dw + qz * dx,
                qw * dz + qx * dy - qy * dx + qz * dw,
                qw * dw - qx * dx - qy * dy - qz * dz,
            )
        n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        s.quaternion = [qx / n, qy / n, qz / n, qw / n]
        s.position = [px, py, pz]
        s.velocity = [vx, vy, vz]
        s.body_rates = [wx, wy, wz]
