"""PX4-style multicopter control cascade.

position P → velocity PID → acceleration → thrust vector (tilt limited) → quaternion attitude P
(tilt first, yaw weighted) → body-rate PID → mixer → motor rpm.

The outer loops (position, velocity, thrust vector) run every ``outer_decimation`` physics steps
(48 Hz at 240 Hz physics, PX4's multicopter position controller runs at 50 Hz); attitude and rate
loops run at the physics rate (PX4 runs them at 250 / 400-800 Hz on hardware).

Rate-loop gains are PX4's normalized gains (``MC_*RATE_P/I/D``: torque as a fraction of the
largest torque the motors can make); they are scaled to this airframe by its maximum torque, so
the angular-acceleration gain is ``K · tau_max / I``.

Frames: setpoints are world ENU (position, velocity) and radians for yaw (ENU heading,
counter-clockwise from east). Body rates are FLU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Protocol

from jitgym.airframe import GRAVITY, QuadrotorParams, QuadrotorState
from jitgym.control.mixer import Mixer


class Vehicle(Protocol):
    """What the cascade reads of the vehicle: its state (:class:`~jitgym.sim.quadrotor.Quadrotor`
    is one)."""

    state: QuadrotorState


class SetpointMode(Enum):
    POSITION = "position"
    VELOCITY = "velocity"


@dataclass(frozen=True)
class CascadeConfig:
    """Gains and limits (PX4 parameter names in comments), SI units."""

    xy_pos_p: float = 0.95  # MPC_XY_P, 1/s
    z_pos_p: float = 1.0  # MPC_Z_P, 1/s
    xy_vel_p: float = 1.8  # MPC_XY_VEL_P_ACC, (m/s²)/(m/s)
    xy_vel_i: float = 0.4  # MPC_XY_VEL_I_ACC
    xy_vel_d: float = 0.2  # MPC_XY_VEL_D_ACC
    z_vel_p: float = 4.0  # MPC_Z_VEL_P_ACC
    z_vel_i: float = 2.0  # MPC_Z_VEL_I_ACC
    z_vel_d: float = 0.0
    xy_vel_int_limit_mps2: float = 4.0
    max_xy_speed_mps: float = 12.0  # MPC_XY_VEL_MAX
    max_climb_mps: float = 3.0  # MPC_Z_VEL_MAX_UP
    max_descent_mps: float = 1.5  # MPC_Z_VEL_MAX_DN
    max_xy_acc_mps2: float = 5.0  # slew limit on velocity setpoints (MPC_ACC_HOR_MAX)
    max_tilt_deg: float = 45.0  # MPC_TILTMAX_AIR
    min_thrust_frac: float = 0.12  # MPC_THR_MIN
    max_thrust_frac: float = 1.0  # MPC_THR_MAX
    att_p: tuple[float, float, float] = (6.5, 6.5, 2.8)  # MC_ROLL_P, MC_PITCH_P, MC_YAW_P
    yaw_weight: float = 0.4  # MC_YAW_WEIGH
    max_rates_dps: tuple[float, float, float] = (220.0, 220.0, 200.0)  # MC_*RATE_MAX
    rate_p: tuple[float, float, float] = (0.15, 0.15, 0.2)  # MC_*RATE_P (normalized)
    rate_i: tuple[float, float, float] = (0.2, 0.2, 0.1)  # MC_*RATE_I
    rate_d: tuple[float, float, float] = (0.003, 0.003, 0.0)  # MC_*RATE_D
    rate_int_limit: float = 0.3  # MC_*R_INT_LIM
    outer_decimation: int = 5

    def __post_init__(self) -> None:
        if not 0.0 < self.max_tilt_deg < 90.0:
            raise ValueError(f"max_tilt_deg must be in (0, 90), got {self.max_tilt_deg!r}")
        if not 0.0 <= self.min_thrust_frac < self.max_thrust_frac <= 1.0:
            raise ValueError(
                "need 0 <= min_thrust_frac < max_thrust_frac <= 1, got "
                f"{self.min_thrust_frac!r}, {self.max_thrust_frac!r}"
            )
        for name in ("max_xy_speed_mps", "max_climb_mps", "max_descent_mps", "max_xy_acc_mps2"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not (isinstance(self.outer_decimation, int) and self.outer_decimation >= 1):
            raise ValueError(f"outer_decimation must be an int >= 1, got {self.outer_decimation!r}")


def _clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def _qmul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def _qconj(q):
    return (-q[0], -q[1], -q[2], q[3])


def _dcm_z(q):
    """Body z axis in world (third column of R(q))."""
    x, y, z, w = q
    return (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))


class PX4Cascade:
    """The controller. Call :meth:`update` once per physics step; it returns rpm commands.

    Set a target with :meth:`set_position` (position + yaw) or :meth:`set_velocity` (world velocity
    + yaw rate). :meth:`set_excitation` adds attitude offsets and a yaw-rate offset on top of the
    attitude setpoint (used to shake the airframe like agile flight does).
    """

    def __init__(
        self,
        params: QuadrotorParams,
        config: CascadeConfig | None = None,
        physics_hz: float = 240.0,
    ) -> None:
        self.params = params
        self.config = cfg = config or CascadeConfig()
        self.mixer = Mixer(params)
        self.dt = 1.0 / physics_hz
        self.outer_dt = self.dt * cfg.outer_decimation
        tau = params.max_torque_nm
        inertia = params.inertia_kgm2
        self._tau_max = [float(t) for t in tau]
        self._inertia = [float(i) for i in inertia]
        self._max_rates = [math.radians(r) for r in cfg.max_rates_dps]
        self._tan_tilt = math.tan(math.radians(cfg.max_tilt_deg))
        self._cos_tilt = math.cos(math.radians(cfg.max_tilt_deg))
        fmax_total = 4.0 * params.max_motor_thrust_n
        self._thrust_min = cfg.min_thrust_frac * fmax_total
        self._thrust_max = cfg.max_thrust_frac * fmax_total
        self.reset()

    def reset(self, yaw: float = 0.0, position=None) -> None:
        self.armed = True
        self.mode = SetpointMode.VELOCITY
        self.pos_sp = [0.0, 0.0, 0.0] if position is None else [float(v) for v in position]
        self.vel_target = [0.0, 0.0, 0.0]
        self.vel_sp = [0.0, 0.0, 0.0]
        self.yaw_sp = yaw
        self.yaw_rate_sp = 0.0
        self.excitation = (
            0.0,
            0.0,
            0.0,
        )  # roll offset, pitch offset (rad), yaw-rate offset (rad/s)
        self._vel_int = [0.0, 0.0, 0.0]
        self._prev_vel = None
        self._rate_int = [0.0, 0.0, 0.0]
        self._prev_rates = None
        self._counter = 0
        self.q_sp = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
        self.thrust_sp = self.params.mass_kg * GRAVITY
        self.acc_sp = [0.0, 0.0, 0.0]

    # ---- setpoints --------------------------------------------------------------------------
    def set_position(self, position, yaw: float) -> None:
        """Hold world ENU ``position`` (m) with heading ``yaw`` (rad)."""
        self.mode = SetpointMode.POSITION
        self.pos_sp = [float(v) for v in position]
        self.yaw_sp = float(yaw)
        self.yaw_rate_sp = 0.0

    def set_velocity(self, velocity, yaw_rate: float) -> None:
        """Track world ENU ``velocity`` (m/s) and turn at ``yaw_rate`` (rad/s, CCW positive)."""
        if self.mode is not SetpointMode.VELOCITY:
            self.vel_sp = list(self.vel_sp)
        self.mode = SetpointMode.VELOCITY
        self.vel_target = [float(v) for v in velocity]
        self.yaw_rate_sp = float(yaw_rate)

    def set_excitation(self, roll: float, pitch: float, yaw_rate: float) -> None:
        self.excitation = (float(roll), float(pitch), float(yaw_rate))

    # ---- loops ------------------------------------------------------------------------------
    def update(self, drone: Vehicle) -> list[float]:
        """One physics step of control: rpm commands for the four motors (zeros when disarmed)."""
        if not self.armed:
            return [0.0, 0.0, 0.0, 0.0]
        if self._counter % self.config.outer_decimation == 0:
            self._update_outer(drone)
        self._counter += 1
        return self._update_inner(drone)

    def _update_outer(self, drone: Vehicle) -> None:
        cfg = self.config
        dt = self.outer_dt
        s = drone.state
        pos, vel = s.position, s.velocity
        if self.mode is SetpointMode.POSITION:
            # Position P → velocity setpoint; the horizontal limit keeps the error's direction.
            vsp = [
                cfg.xy_pos_p * (self.pos_sp[0] - pos[0]),
                cfg.xy_pos_p * (self.pos_sp[1] - pos[1]),
                cfg.z_pos_p * (self.pos_sp[2] - pos[2]),
            ]
            target = vsp
        else:
            self.yaw_sp += (self.yaw_rate_sp + self.excitation[2]) * dt
            target = self.vel_target
        # Limits, then a slew on the horizontal setpoint (acceleration limit).
        hx, hy = target[0], target[1]
        hn = math.hypot(hx, hy)
        if hn > cfg.max_xy_speed_mps:
            hx, hy = hx * cfg.max_xy_speed_mps / hn, hy * cfg.max_xy_speed_mps / hn
        vz = _clamp(target[2], -cfg.max_descent_mps, cfg.max_climb_mps)
        dx, dy = hx - self.vel_sp[0], hy - self.vel_sp[1]
        dn = math.hypot(dx, dy)
        step = cfg.max_xy_acc_mps2 * dt
        if dn > step:
            dx, dy = dx * step / dn, dy * step / dn
        self.vel_sp = [self.vel_sp[0] + dx, self.vel_sp[1] + dy, vz]
        vsp = self.vel_sp

        # Velocity PID → acceleration setpoint (D on the measured velocity).
        err = [vsp[i] - vel[i] for i in range(3)]
        if self._prev_vel is None:
            vdot = [0.0, 0.0, 0.0]
        else:
            vdot = [(vel[i] - self._prev_vel[i]) / dt for i in range(3)]
        self._prev_vel = list(vel)
        kp = (cfg.xy_vel_p, cfg.xy_vel_p, cfg.z_vel_p)
        ki = (cfg.xy_vel_i, cfg.xy_vel_i, cfg.z_vel_i)
        kd = (cfg.xy_vel_d, cfg.xy_vel_d, cfg.z_vel_d)
        acc = [kp[i] * err[i] + self._vel_int[i] - kd[i] * vdot[i] for i in range(3)]

        # Thrust direction ∝ (ax, ay, g) as PX4 does, the vertical demand going into the
        # collective; the tilt limit scales the horizontal part down (vertical has priority).
        ax, ay = acc[0], acc[1]
        h = math.hypot(ax, ay)
        hmax = GRAVITY * self._tan_tilt
        ax_sat, ay_sat = (ax, ay) if h <= hmax else (ax * hmax / h, ay * hmax / h)
        zx, zy, zz = ax_sat, ay_sat, GRAVITY
        n = math.sqrt(zx * zx + zy * zy + zz * zz)
        zx, zy, zz = zx / n, zy / n, zz / n
        m = self.params.mass_kg
        thrust = m * (GRAVITY + acc[2]) / zz
        thrust_sat = _clamp(thrust, self._thrust_min, self._thrust_max)
        az_sat = thrust_sat * zz / m - GRAVITY

        # Integrators with PX4-style anti-reset windup: integrate the error reduced by the part
        # of the demand that saturation removed.
        sat = (ax - ax_sat, ay - ay_sat, acc[2] - az_sat)
        lims = (cfg.xy_vel_int_limit_mps2, cfg.xy_vel_int_limit_mps2, GRAVITY)
        for i in range(3):
            e_lim = err[i] - sat[i] / kp[i]
            self._vel_int[i] = _clamp(self._vel_int[i] + ki[i] * e_lim * dt, -lims[i], lims[i])

        self.acc_sp = [ax_sat, ay_sat, az_sat]
        self.thrust_sp = thrust_sat
        # Attitude setpoint from body z and yaw: x_c = (cos ψ, sin ψ, 0), y_b = z × x_c.
        yaw = self.yaw_sp
        xcx, xcy = math.cos(yaw), math.sin(yaw)
        ybx, yby, ybz = -zz * xcy, zz * xcx, zx * xcy - zy * xcx
        yn = math.sqrt(ybx * ybx + yby * yby + ybz * ybz)
        ybx, yby, ybz = ybx / yn, yby / yn, ybz / yn
        xbx, xby, xbz = yby * zz - ybz * zy, ybz * zx - ybx * zz, ybx * zy - yby * zx
        q = _quat_from_axes((xbx, xby, xbz), (ybx, yby, ybz), (zx, zy, zz))
        roll_off, pitch_off, _ = self.excitation
        if roll_off or pitch_off:
            # Offsets about body x / y of the setpoint (agile-flight attitude shake).
            cr, sr = math.cos(roll_off / 2), math.sin(roll_off / 2)
            cp, sp = math.cos(pitch_off / 2), math.sin(pitch_off / 2)
            q = _qmul(q, (sr * cp, cr * sp, sr * sp, cr * cp))
        self.q_sp = q

    def _update_inner(self, drone: Vehicle) -> list[float]:
        cfg = self.config
        dt = self.dt
        s = drone.state
        q = tuple(s.quaternion)
        qd = self.q_sp
        # Reduced attitude: shortest rotation of the current thrust axis onto the desired one.
        ez = _dcm_z(q)
        ezd = _dcm_z(qd)
        dot = ez[0] * ezd[0] + ez[1] * ezd[1] + ez[2] * ezd[2]
        cx = ez[1] * ezd[2] - ez[2] * ezd[1]
        cy = ez[2] * ezd[0] - ez[0] * ezd[2]
        cz = ez[0] * ezd[1] - ez[1] * ezd[0]
        qr = (cx, cy, cz, 1.0 + dot)
        nr = math.sqrt(qr[0] ** 2 + qr[1] ** 2 + qr[2] ** 2 + qr[3] ** 2)
        if nr < 1e-6:  # thrust axes opposite: use the full setpoint
            qd_red = qd
        else:
            qd_red = _qmul((qr[0] / nr, qr[1] / nr, qr[2] / nr, qr[3] / nr), q)
        # Mix in only yaw_weight of the yaw error.
        qm = _qmul(_qconj(qd_red), qd)
        if qm[3] < 0:
            qm = (-qm[0], -qm[1], -qm[2], -qm[3])
        w = _clamp(qm[3], -1.0, 1.0)
        z = _clamp(qm[2], -1.0, 1.0)
        yw = cfg.yaw_weight
        qd = _qmul(qd_red, (0.0, 0.0, math.sin(yw * math.asin(z)), math.cos(yw * math.acos(w))))
        # q_e = q⁻¹ ⊗ q_d; ω_sp = K · 2 sign(w) q_e.xyz
        qe = _qmul(_qconj(q), qd)
        sgn = 2.0 if qe[3] >= 0 else -2.0
        kp = cfg.att_p
        rsp = [kp[0] * sgn * qe[0], kp[1] * sgn * qe[1], kp[2] * sgn * qe[2]]
        # Feed-forward yaw rate, expressed in the body frame: ω_ff = R(q)ᵀ e_z · yaw_rate.
        if self.mode is SetpointMode.VELOCITY:
            yr = self.yaw_rate_sp + self.excitation[2]
            wz_b = _world_z_in_body(q)
            rsp[0] += wz_b[0] * yr
            rsp[1] += wz_b[1] * yr
            rsp[2] += wz_b[2] * yr
        mr = self._max_rates
        rsp = [_clamp(rsp[i], -mr[i], mr[i]) for i in range(3)]
        self.rate_sp = rsp

        # Body-rate PID (normalized torque), D on the measured rate.
        rates = s.body_rates
        prev = self._prev_rates if self._prev_rates is not None else rates
        self._prev_rates = list(rates)
        u = [0.0, 0.0, 0.0]
        for i in range(3):
            e = rsp[i] - rates[i]
            ui = cfg.rate_p[i] * e + self._rate_int[i] - cfg.rate_d[i] * (rates[i] - prev[i]) / dt
            u[i] = _clamp(ui, -1.0, 1.0)
            # Integrate only while the output is not saturated in the error's direction.
            if not ((ui >= 1.0 and e > 0) or (ui <= -1.0 and e < 0)):
                self._rate_int[i] = _clamp(
                    self._rate_int[i] + cfg.rate_i[i] * e * dt,
                    -cfg.rate_int_limit,
                    cfg.rate_int_limit,
                )
        tm = self._tau_max
        # ω × Iω is small for this airframe at these rates and is left to the PID.
        return self.mixer.rpm(self.thrust_sp, u[0] * tm[0], u[1] * tm[1], u[2] * tm[2])


def _world_z_in_body(q):
    """World z axis expressed in the body frame: third row of R(q)."""
    x, y, z, w = q
    return (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


def _quat_from_axes(xb, yb, zb):
    """Quaternion (x, y, z, w) of the rotation matrix with columns xb, yb, zb."""
    m00, m10, m20 = xb
    m01, m11, m21 = yb
    m02, m12, m22 = zb
    tr = m00 + m11 + m22
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        return ((m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s)
    if m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2
        return (0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s)
    if m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2
        return ((m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s)
    s = math.sqrt(1.0 + m22 - m00 - m11) * 2
    return ((m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s)
