"""Batched simulation kernels: N drones (dynamics, motors, PX4-style cascade, disturbances) and
the people of N worlds, stepped by numba-compiled loops over arrays.

The equations are those of :mod:`jitgym.sim.quadrotor`, :mod:`jitgym.control.cascade`,
:mod:`jitgym.control.mixer`, :mod:`jitgym.sim.disturbance`, :mod:`jitgym.sim.simulator` and
:mod:`jitgym.sim.people`, written operation for operation in the same order (the single env's
Python floats and these loops round the same way; numpy's small-array calls, e.g. ``np.sin``
of the excitation, may round their last bit differently).

State of drone ``i`` is row ``i`` of one float64 array (columns named below); the airframe and
controller constants are one float64 vector (:func:`pack_params`).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from jitgym.control.cascade import CascadeConfig
from jitgym.control.mixer import Mixer
from jitgym.sim.quadrotor import GRAVITY, QuadrotorParams

# ---- drone + controller state columns -------------------------------------------------------
POS, VEL, QUAT, RATES, RPM, EXT = 0, 3, 6, 10, 13, 17
ON_GROUND, LAST_IMPACT, MAX_IMPACT = 20, 21, 22
VEL_TARGET, VEL_SP, YAW_SP, YAW_RATE_SP, EXC = 23, 26, 29, 30, 31
VEL_INT, PREV_VEL, HAS_PREV_VEL, RATE_INT, PREV_RATES, HAS_PREV_RATES = 34, 37, 40, 41, 44, 47
QSP, THRUST_SP, COUNTER, TIME, FORCE, COLLIDED = 48, 52, 53, 54, 55, 58
STATE_COLS = 59

# ---- disturbance columns ----------------------------------------------------------------------
D_FREQS, D_PHASES, D_WEIGHTS, D_AMPS, D_AMPS_ANY, D_ACTIVE, D_GUST_STD, D_GUST_TAU = (
    0,
    9,
    18,
    27,
    30,
    31,
    32,
    33,
)
DIST_COLS = 34

# ---- parameter vector ---------------------------------------------------------------------------
(
    P_MASS,
    P_IXX,
    P_IYY,
    P_IZZ,
    P_KF,
    P_KM,
    P_MIN_RPM,
    P_MAX_RPM,
    P_TAU,
    P_CX,
    P_CY,
    P_CZ,
    P_CROT,
    P_BOTTOM,
    P_MX,  # 4
) = range(15)
P_MY = 18  # 4
P_YS = 22  # 4
P_INV = 26  # 16, row-major
P_FMIN, P_FMAX = 42, 43
P_XY_VEL_P, P_XY_VEL_I, P_XY_VEL_D, P_Z_VEL_P, P_Z_VEL_I, P_Z_VEL_D = 44, 45, 46, 47, 48, 49
P_XY_INT_LIM, P_MAX_XY_SPEED, P_MAX_CLIMB, P_MAX_DESCENT, P_MAX_XY_ACC = 50, 51, 52, 53, 54
P_TAN_TILT, P_THRUST_MIN, P_THRUST_MAX = 55, 56, 57
P_ATT_P = 58  # 3
P_YAW_WEIGHT = 61
P_MAX_RATES = 62  # 3
P_RATE_P, P_RATE_I, P_RATE_D = 65, 68, 71  # 3 each
P_RATE_INT_LIM = 74
P_TAU_MAX = 75  # 3
P_CRASH_SPEED, P_COS_CRASH_TILT = 78, 79
P_DRONE_BOUND = 80
PARAM_COLS = 81


def pack_params(
    quad: QuadrotorParams,
    cascade: CascadeConfig,
    crash_impact_speed_mps: float,
    crash_tilt_deg: float,
) -> np.ndarray:
    """The constants the kernels read, computed as the Python classes compute them."""
    p = np.zeros(PARAM_COLS)
    p[P_MASS] = quad.mass_kg
    p[P_IXX], p[P_IYY], p[P_IZZ] = (float(v) for v in quad.inertia_kgm2)
    p[P_KF], p[P_KM] = quad.kf, quad.km
    p[P_MIN_RPM], p[P_MAX_RPM] = quad.min_rpm, quad.max_rpm
    p[P_TAU] = quad.motor_time_constant_s
    p[P_CX], p[P_CY], p[P_CZ] = quad.drag_coeff
    p[P_CROT] = quad.rot_drag_coeff
    p[P_BOTTOM] = quad.bottom_offset_m
    pos = quad.motor_positions_body
    p[P_MX : P_MX + 4] = pos[:, 0]
    p[P_MY : P_MY + 4] = pos[:, 1]
    p[P_YS : P_YS + 4] = quad.yaw_signs
    mixer = Mixer(quad)
    p[P_INV : P_INV + 16] = np.array(mixer._inv).reshape(16)
    p[P_FMIN], p[P_FMAX] = mixer._fmin, mixer._fmax
    c = cascade
    p[P_XY_VEL_P], p[P_XY_VEL_I], p[P_XY_VEL_D] = c.xy_vel_p, c.xy_vel_i, c.xy_vel_d
    p[P_Z_VEL_P], p[P_Z_VEL_I], p[P_Z_VEL_D] = c.z_vel_p, c.z_vel_i, c.z_vel_d
    p[P_XY_INT_LIM] = c.xy_vel_int_limit_mps2
    p[P_MAX_XY_SPEED], p[P_MAX_CLIMB], p[P_MAX_DESCENT] = (
        c.max_xy_speed_mps,
        c.max_climb_mps,
        c.max_descent_mps,
    )
    p[P_MAX_XY_ACC] = c.max_xy_acc_mps2
    p[P_TAN_TILT] = math.tan(math.radians(c.max_tilt_deg))
    fmax_total = 4.0 * quad.max_motor_thrust_n
    p[P_THRUST_MIN] = c.min_thrust_frac * fmax_total
    p[P_THRUST_MAX] = c.max_thrust_frac * fmax_total
    p[P_ATT_P : P_ATT_P + 3] = c.att_p
    p[P_YAW_WEIGHT] = c.yaw_weight
    p[P_MAX_RATES : P_MAX_RATES + 3] = [math.radians(r) for r in c.max_rates_dps]
    p[P_RATE_P : P_RATE_P + 3] = c.rate_p
    p[P_RATE_I : P_RATE_I + 3] = c.rate_i
    p[P_RATE_D : P_RATE_D + 3] = c.rate_d
    p[P_RATE_INT_LIM] = c.rate_int_limit
    p[P_TAU_MAX : P_TAU_MAX + 3] = [float(t) for t in quad.max_torque_nm]
    p[P_CRASH_SPEED] = crash_impact_speed_mps
    p[P_COS_CRASH_TILT] = math.cos(math.radians(crash_tilt_deg))
    p[P_DRONE_BOUND] = math.hypot(quad.collision_radius_m, quad.collision_half_height_m)
    return p


def state_from_objects(row: np.ndarray, drone, ctrl, dist, sim) -> None:
    """Fill one state row from a :class:`~jitgym.sim.simulator.Simulator`'s objects."""
    s = drone.state
    row[POS : POS + 3] = s.position
    row[VEL : VEL + 3] = s.velocity
    row[QUAT : QUAT + 4] = s.quaternion
    row[RATES : RATES + 3] = s.body_rates
    row[RPM : RPM + 4] = s.rpm
    row[EXT : EXT + 3] = drone.external_force_world
    row[ON_GROUND] = float(drone.on_ground)
    row[LAST_IMPACT] = drone.last_impact_speed
    row[MAX_IMPACT] = drone.max_impact_speed
    row[VEL_TARGET : VEL_TARGET + 3] = ctrl.vel_target
    row[VEL_SP : VEL_SP + 3] = ctrl.vel_sp
    row[YAW_SP] = ctrl.yaw_sp
    row[YAW_RATE_SP] = ctrl.yaw_rate_sp
    row[EXC : EXC + 3] = ctrl.excitation
    row[VEL_INT : VEL_INT + 3] = ctrl._vel_int
    row[HAS_PREV_VEL] = float(ctrl._prev_vel is not None)
    row[PREV_VEL : PREV_VEL + 3] = ctrl._prev_vel if ctrl._prev_vel is not None else 0.0
    row[RATE_INT : RATE_INT + 3] = ctrl._rate_int
    row[HAS_PREV_RATES] = float(ctrl._prev_rates is not None)
    row[PREV_RATES : PREV_RATES + 3] = ctrl._prev_rates if ctrl._prev_rates is not None else 0.0
    row[QSP : QSP + 4] = ctrl.q_sp
    row[THRUST_SP] = ctrl.thrust_sp
    row[COUNTER] = ctrl._counter
    row[TIME] = sim.time
    row[FORCE : FORCE + 3] = dist.force
    row[COLLIDED] = float(sim.collision is not None)
    if sim._step_count != ctrl._counter:
        raise RuntimeError("simulator and controller step counters disagree")


def disturbance_row(row: np.ndarray, dist) -> None:
    row[D_FREQS : D_FREQS + 9] = dist._freqs.reshape(9)
    row[D_PHASES : D_PHASES + 9] = dist._phases.reshape(9)
    row[D_WEIGHTS : D_WEIGHTS + 9] = dist._weights.reshape(9)
    row[D_AMPS : D_AMPS + 3] = dist._amps
    row[D_AMPS_ANY] = float(dist._amps.any())
    row[D_ACTIVE] = float(dist.active)
    row[D_GUST_STD] = dist.config.gust_std_n
    row[D_GUST_TAU] = dist.config.gust_tau_s


def gust_ticks(counter: int, n_sub: int, outer: int) -> int:
    """Outer-loop ticks among physics steps ``counter .. counter + n_sub - 1``."""
    return -(-(counter + n_sub) // outer) - -(-counter // outer)


# ---- kernels --------------------------------------------------------------------------------


@nb.njit(cache=True, inline="always")
def _clamp(v, lo, hi):
    return lo if v < lo else hi if v > hi else v


@nb.njit(cache=True, inline="always")
def _qmul(ax, ay, az, aw, bx, by, bz, bw):
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


@nb.njit(cache=True, inline="always")
def _quat_from_axes(m00, m10, m20, m01, m11, m21, m02, m12, m22):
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


@nb.njit(cache=True)
def _outer(s, p, dt):
    """PX4Cascade._update_outer in velocity mode."""
    s[YAW_SP] += (s[YAW_RATE_SP] + s[EXC + 2]) * dt
    hx, hy = s[VEL_TARGET], s[VEL_TARGET + 1]
    hn = math.hypot(hx, hy)
    vmax = p[P_MAX_XY_SPEED]
    if hn > vmax:
        hx, hy = hx * vmax / hn, hy * vmax / hn
    vz = _clamp(s[VEL_TARGET + 2], -p[P_MAX_DESCENT], p[P_MAX_CLIMB])
    dx, dy = hx - s[VEL_SP], hy - s[VEL_SP + 1]
    dn = math.hypot(dx, dy)
    step = p[P_MAX_XY_ACC] * dt
    if dn > step:
        dx, dy = dx * step / dn, dy * step / dn
    s[VEL_SP] = s[VEL_SP] + dx
    s[VEL_SP + 1] = s[VEL_SP + 1] + dy
    s[VEL_SP + 2] = vz
    kp0, kp2 = p[P_XY_VEL_P], p[P_Z_VEL_P]
    ki0, ki2 = p[P_XY_VEL_I], p[P_Z_VEL_I]
    kd0, kd2 = p[P_XY_VEL_D], p[P_Z_VEL_D]
    e0 = s[VEL_SP] - s[VEL]
    e1 = s[VEL_SP + 1] - s[VEL + 1]
    e2 = s[VEL_SP + 2] - s[VEL + 2]
    if s[HAS_PREV_VEL] == 0.0:
        vd0 = vd1 = vd2 = 0.0
    else:
        vd0 = (s[VEL] - s[PREV_VEL]) / dt
        vd1 = (s[VEL + 1] - s[PREV_VEL + 1]) / dt
        vd2 = (s[VEL + 2] - s[PREV_VEL + 2]) / dt
    s[PREV_VEL] = s[VEL]
    s[PREV_VEL + 1] = s[VEL + 1]
    s[PREV_VEL + 2] = s[VEL + 2]
    s[HAS_PREV_VEL] = 1.0
    ax = kp0 * e0 + s[VEL_INT] - kd0 * vd0
    ay = kp0 * e1 + s[VEL_INT + 1] - kd0 * vd1
    az = kp2 * e2 + s[VEL_INT + 2] - kd2 * vd2
    h = math.hypot(ax, ay)
    hmax = GRAVITY * p[P_TAN_TILT]
    if h <= hmax:
        ax_sat, ay_sat = ax, ay
    else:
        ax_sat, ay_sat = ax * hmax / h, ay * hmax / h
    zx, zy, zz = ax_sat, ay_sat, GRAVITY
    n = math.sqrt(zx * zx + zy * zy + zz * zz)
    zx, zy, zz = zx / n, zy / n, zz / n
    m = p[P_MASS]
    thrust = m * (GRAVITY + az) / zz
    thrust_sat = _clamp(thrust, p[P_THRUST_MIN], p[P_THRUST_MAX])
    az_sat = thrust_sat * zz / m - GRAVITY
    lim_xy = p[P_XY_INT_LIM]
    e_lim = e0 - (ax - ax_sat) / kp0
    s[VEL_INT] = _clamp(s[VEL_INT] + ki0 * e_lim * dt, -lim_xy, lim_xy)
    e_lim = e1 - (ay - ay_sat) / kp0
    s[VEL_INT + 1] = _clamp(s[VEL_INT + 1] + ki0 * e_lim * dt, -lim_xy, lim_xy)
    e_lim = e2 - (az - az_sat) / kp2
    s[VEL_INT + 2] = _clamp(s[VEL_INT + 2] + ki2 * e_lim * dt, -GRAVITY, GRAVITY)
    s[THRUST_SP] = thrust_sat
    yaw = s[YAW_SP]
    xcx, xcy = math.cos(yaw), math.sin(yaw)
    ybx, yby, ybz = -zz * xcy, zz * xcx, zx * xcy - zy * xcx
    yn = math.sqrt(ybx * ybx + yby * yby + ybz * ybz)
    ybx, yby, ybz = ybx / yn, yby / yn, ybz / yn
    xbx, xby, xbz = yby * zz - ybz * zy, ybz * zx - ybx * zz, ybx * zy - yby * zx
    qx, qy, qz, qw = _quat_from_axes(xbx, xby, xbz, ybx, yby, ybz, zx, zy, zz)
    roll_off, pitch_off = s[EXC], s[EXC + 1]
    if roll_off != 0.0 or pitch_off != 0.0:
        cr, sr = math.cos(roll_off / 2), math.sin(roll_off / 2)
        cp, sp = math.cos(pitch_off / 2), math.sin(pitch_off / 2)
        qx, qy, qz, qw = _qmul(qx, qy, qz, qw, sr * cp, cr * sp, sr * sp, cr * cp)
    s[QSP], s[QSP + 1], s[QSP + 2], s[QSP + 3] = qx, qy, qz, qw


@nb.njit(cache=True)
def _inner_and_mix(s, p, dt, cmd):
    """PX4Cascade._update_inner (velocity mode) and Mixer.rpm; rpm commands into ``cmd``."""
    qx, qy, qz, qw = s[QUAT], s[QUAT + 1], s[QUAT + 2], s[QUAT + 3]
    dx, dy, dz, dw = s[QSP], s[QSP + 1], s[QSP + 2], s[QSP + 3]
    ez0, ez1, ez2 = 2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy)
    ed0, ed1, ed2 = 2 * (dx * dz + dw * dy), 2 * (dy * dz - dw * dx), 1 - 2 * (dx * dx + dy * dy)
    dot = ez0 * ed0 + ez1 * ed1 + ez2 * ed2
    cx = ez1 * ed2 - ez2 * ed1
    cy = ez2 * ed0 - ez0 * ed2
    cz = ez0 * ed1 - ez1 * ed0
    r3 = 1.0 + dot
    nr = math.sqrt(cx**2 + cy**2 + cz**2 + r3**2)
    if nr < 1e-6:
        rx, ry, rz, rw = dx, dy, dz, dw
    else:
        rx, ry, rz, rw = _qmul(cx / nr, cy / nr, cz / nr, r3 / nr, qx, qy, qz, qw)
    mx, my, mz, mw = _qmul(-rx, -ry, -rz, rw, dx, dy, dz, dw)
    if mw < 0:
        mx, my, mz, mw = -mx, -my, -mz, -mw
    w = _clamp(mw, -1.0, 1.0)
    z = _clamp(mz, -1.0, 1.0)
    yw = p[P_YAW_WEIGHT]
    fx, fy, fz, fw = _qmul(
        rx, ry, rz, rw, 0.0, 0.0, math.sin(yw * math.asin(z)), math.cos(yw * math.acos(w))
    )
    ex, ey, ez, ew = _qmul(-qx, -qy, -qz, qw, fx, fy, fz, fw)
    sgn = 2.0 if ew >= 0 else -2.0
    rsp0 = p[P_ATT_P] * sgn * ex
    rsp1 = p[P_ATT_P + 1] * sgn * ey
    rsp2 = p[P_ATT_P + 2] * sgn * ez
    yr = s[YAW_RATE_SP] + s[EXC + 2]
    wb0, wb1, wb2 = 2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)
    rsp0 += wb0 * yr
    rsp1 += wb1 * yr
    rsp2 += wb2 * yr
    rsp0 = _clamp(rsp0, -p[P_MAX_RATES], p[P_MAX_RATES])
    rsp1 = _clamp(rsp1, -p[P_MAX_RATES + 1], p[P_MAX_RATES + 1])
    rsp2 = _clamp(rsp2, -p[P_MAX_RATES + 2], p[P_MAX_RATES + 2])
    u0 = u1 = u2 = 0.0
    for i in range(3):
        rate = s[RATES + i]
        prev = s[PREV_RATES + i] if s[HAS_PREV_RATES] != 0.0 else rate
        rsp = rsp0 if i == 0 else rsp1 if i == 1 else rsp2
        e = rsp - rate
        ui = p[P_RATE_P + i] * e + s[RATE_INT + i] - p[P_RATE_D + i] * (rate - prev) / dt
        u = _clamp(ui, -1.0, 1.0)
        if not ((ui >= 1.0 and e > 0) or (ui <= -1.0 and e < 0)):
            lim = p[P_RATE_INT_LIM]
            s[RATE_INT + i] = _clamp(s[RATE_INT + i] + p[P_RATE_I + i] * e * dt, -lim, lim)
        if i == 0:
            u0 = u
        elif i == 1:
            u1 = u
        else:
            u2 = u
    for i in range(3):
        s[PREV_RATES + i] = s[RATES + i]
    s[HAS_PREV_RATES] = 1.0
    thrust = s[THRUST_SP]
    tx = u0 * p[P_TAU_MAX]
    ty = u1 * p[P_TAU_MAX + 1]
    tz = u2 * p[P_TAU_MAX + 2]
    # Mixer.thrusts
    fmin, fmax = p[P_FMIN], p[P_FMAX]
    rp0 = p[P_INV + 1] * tx + p[P_INV + 2] * ty
    rp1 = p[P_INV + 5] * tx + p[P_INV + 6] * ty
    rp2 = p[P_INV + 9] * tx + p[P_INV + 10] * ty
    rp3 = p[P_INV + 13] * tx + p[P_INV + 14] * ty
    spread = max(rp0, rp1, rp2, rp3) - min(rp0, rp1, rp2, rp3)
    if spread > fmax - fmin:
        k = (fmax - fmin) / spread
        rp0, rp1, rp2, rp3 = rp0 * k, rp1 * k, rp2 * k, rp3 * k
    f0 = p[P_INV] * thrust + rp0
    f1 = p[P_INV + 4] * thrust + rp1
    f2 = p[P_INV + 8] * thrust + rp2
    f3 = p[P_INV + 12] * thrust + rp3
    hi, lo = max(f0, f1, f2, f3), min(f0, f1, f2, f3)
    if hi > fmax:
        shift = fmax - hi
    elif lo < fmin:
        shift = fmin - lo
    else:
        shift = 0.0
    f0, f1, f2, f3 = f0 + shift, f1 + shift, f2 + shift, f3 + shift
    k = 1.0
    kf = p[P_KF]
    for i in range(4):
        yw_i = p[P_INV + 4 * i + 3] * tz
        fi = f0 if i == 0 else f1 if i == 1 else f2 if i == 2 else f3
        if yw_i > 0:
            room = fmax - fi
            if yw_i > room:
                k = min(k, max(room, 0.0) / yw_i)
        elif yw_i < 0:
            room = fi - fmin
            if -yw_i > room:
                k = min(k, max(room, 0.0) / -yw_i)
    for i in range(4):
        fi = f0 if i == 0 else f1 if i == 1 else f2 if i == 2 else f3
        cmd[i] = math.sqrt(max(fi + k * (p[P_INV + 4 * i + 3] * tz), 0.0) / kf)


@nb.njit(cache=True)
def _dynamics(s, p, cmd, dt):
    """Quadrotor.step."""
    alpha = 1.0 - math.exp(-dt / p[P_TAU])
    lo, hi = p[P_MIN_RPM], p[P_MAX_RPM]
    for i in range(4):
        c = cmd[i]
        c = lo if c < lo else hi if c > hi else c
        s[RPM + i] += (c - s[RPM + i]) * alpha
    r0, r1, r2, r3 = s[RPM], s[RPM + 1], s[RPM + 2], s[RPM + 3]
    kf, km = p[P_KF], p[P_KM]
    f0, f1, f2, f3 = kf * r0 * r0, kf * r1 * r1, kf * r2 * r2, kf * r3 * r3
    thrust = f0 + f1 + f2 + f3
    tx = p[P_MY] * f0 + p[P_MY + 1] * f1 + p[P_MY + 2] * f2 + p[P_MY + 3] * f3
    ty = -(p[P_MX] * f0 + p[P_MX + 1] * f1 + p[P_MX + 2] * f2 + p[P_MX + 3] * f3)
    tz = km * (p[P_YS] * r0**2 + p[P_YS + 1] * r1**2 + p[P_YS + 2] * r2**2 + p[P_YS + 3] * r3**2)
    qx, qy, qz, qw = s[QUAT], s[QUAT + 1], s[QUAT + 2], s[QUAT + 3]
    r00 = 1 - 2 * (qy * qy + qz * qz)
    r01 = 2 * (qx * qy - qw * qz)
    r02 = 2 * (qx * qz + qw * qy)
    r10 = 2 * (qx * qy + qw * qz)
    r11 = 1 - 2 * (qx * qx + qz * qz)
    r12 = 2 * (qy * qz - qw * qx)
    r20 = 2 * (qx * qz - qw * qy)
    r21 = 2 * (qy * qz + qw * qx)
    r22 = 1 - 2 * (qx * qx + qy * qy)
    vx, vy, vz = s[VEL], s[VEL + 1], s[VEL + 2]
    cx, cy, cz = p[P_CX], p[P_CY], p[P_CZ]
    vbx = r00 * vx + r10 * vy + r20 * vz
    vby = r01 * vx + r11 * vy + r21 * vz
    vbz = r02 * vx + r12 * vy + r22 * vz
    fbx, fby, fbz = -cx * vbx, -cy * vby, -cz * vbz + thrust
    m = p[P_MASS]
    ax = (r00 * fbx + r01 * fby + r02 * fbz + s[EXT]) / m
    ay = (r10 * fbx + r11 * fby + r12 * fbz + s[EXT + 1]) / m
    az = (r20 * fbx + r21 * fby + r22 * fbz + s[EXT + 2]) / m - GRAVITY
    vx += ax * dt
    vy += ay * dt
    vz += az * dt
    px, py, pz = s[POS], s[POS + 1], s[POS + 2]
    px += vx * dt
    py += vy * dt
    pz += vz * dt
    wx, wy, wz = s[RATES], s[RATES + 1], s[RATES + 2]
    ixx, iyy, izz = p[P_IXX], p[P_IYY], p[P_IZZ]
    crot = p[P_CROT]
    wx += dt * (tx - (iyy - izz) * wy * wz - crot * wx) / ixx
    wy += dt * (ty - (izz - ixx) * wz * wx - crot * wy) / iyy
    wz += dt * (tz - (ixx - iyy) * wx * wy - crot * wz) / izz
    z_feet = pz - p[P_BOTTOM]
    if z_feet <= 0.0:
        if s[ON_GROUND] == 0.0:
            s[LAST_IMPACT] = -vz if vz < 0 else 0.0
            s[MAX_IMPACT] = max(s[MAX_IMPACT], s[LAST_IMPACT])
        pz = p[P_BOTTOM]
        if vz < 0.0:
            vz = 0.0
        damp = math.exp(-dt / 0.05)
        vx *= damp
        vy *= damp
        wx *= damp
        wy *= damp
        wz *= damp
        qx *= damp
        qy *= damp
        s[ON_GROUND] = 1.0
    else:
        s[ON_GROUND] = 0.0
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
    s[QUAT], s[QUAT + 1], s[QUAT + 2], s[QUAT + 3] = qx / n, qy / n, qz / n, qw / n
    s[POS], s[POS + 1], s[POS + 2] = px, py, pz
    s[VEL], s[VEL + 1], s[VEL + 2] = vx, vy, vz
    s[RATES], s[RATES + 1], s[RATES + 2] = wx, wy, wz


@nb.njit(cache=True)
def _excitation(s, d, t):
    if d[D_AMPS_ANY] == 0.0:
        s[EXC] = 0.0
        s[EXC + 1] = 0.0
        s[EXC + 2] = 0.0
        return
    two_pi = 2 * np.pi
    for c in range(3):
        acc = 0.0
        for j in range(3):
            k = 3 * c + j
            v = d[D_WEIGHTS + k] * math.sin(two_pi * d[D_FREQS + k] * t + d[D_PHASES + k])
            acc = v if j == 0 else acc + v
        s[EXC + c] = d[D_AMPS + c] * acc


@nb.njit(cache=True)
def step_drones(
    state,
    dist,
    params,
    active,
    n_sub,
    physics_dt,
    outer,
    gusts,
    cgroups,
    cgroup_start,
    cgroup_count,
    margin,
    cand,
    cand_n,
    event,
):
    """One control period (``n_sub`` physics steps) of every active drone.

    ``gusts[i]``: standard normals drawn for drone ``i``'s gust ticks of this period, in order.
    Collision checks on the outer ticks: ``cgroups`` (G, 4) bounding spheres (centre, radius) of
    the obstacles and people, drone ``i``'s at ``cgroup_start[i] : + cgroup_count[i]``; a tick
    whose drone sphere comes within ``margin`` of one is a candidate for the exact (PyBullet)
    contact query: pose and quaternion into ``cand[i, k]``, counted in ``cand_n[i]``. The impact
    or flip event of the first tick that has one goes into ``event[i]`` (1 ground, 2 flip) with
    ``event[i, 1]`` the number of candidates recorded before it; no tick is checked after it.
    """
    cmd = np.empty(4)
    outer_dt = physics_dt * outer
    tick_dt = outer * physics_dt
    bound = params[P_DRONE_BOUND]
    for i in range(state.shape[0]):
        cand_n[i] = 0
        event[i, 0] = 0
        event[i, 1] = 0
        if not active[i]:
            continue
        s = state[i]
        d = dist[i]
        g = 0
        for _ in range(n_sub):
            counter = int(s[COUNTER])
            if counter % outer == 0:
                # Simulator._outer_tick
                if d[D_ACTIVE] != 0.0:
                    _excitation(s, d, s[TIME])
                    if d[D_GUST_STD] > 0:
                        a = math.exp(-tick_dt / d[D_GUST_TAU])
                        sq = math.sqrt(1 - a * a)
                        for c in range(3):
                            std = (1.0 if c < 2 else 1.0 / 3.0) * d[D_GUST_STD]
                            s[FORCE + c] = a * s[FORCE + c] + std * sq * gusts[i, g]
                            g += 1
                    s[EXT] = s[FORCE]
                    s[EXT + 1] = s[FORCE + 1]
                    s[EXT + 2] = s[FORCE + 2]
                if s[COLLIDED] == 0.0 and event[i, 0] == 0:
                    px, py, pz = s[POS], s[POS + 1], s[POS + 2]
                    near = False
                    for k in range(cgroup_start[i], cgroup_start[i] + cgroup_count[i]):
                        ddx = px - cgroups[k, 0]
                        ddy = py - cgroups[k, 1]
                        ddz = pz - cgroups[k, 2]
                        reach = cgroups[k, 3] + bound + margin
                        if ddx * ddx + ddy * ddy + ddz * ddz < reach * reach:
                            near = True
                            break
                    if near:
                        j = cand_n[i]
                        for c in range(3):
                            cand[i, j, c] = s[POS + c]
                        for c in range(4):
                            cand[i, j, 3 + c] = s[QUAT + c]
                        cand[i, j, 7] = s[TIME]
                        cand_n[i] = j + 1
                    qx, qy = s[QUAT], s[QUAT + 1]
                    if s[LAST_IMPACT] > params[P_CRASH_SPEED]:
                        event[i, 0] = 1
                        event[i, 1] = cand_n[i]
                    elif 1 - 2 * (qx * qx + qy * qy) < params[P_COS_CRASH_TILT]:
                        event[i, 0] = 2
                        event[i, 1] = cand_n[i]
                # PX4Cascade.update → outer loop
                _outer(s, params, outer_dt)
            s[COUNTER] = counter + 1
            _inner_and_mix(s, params, physics_dt, cmd)
            _dynamics(s, params, cmd, physics_dt)
            s[TIME] += physics_dt


@nb.njit(cache=True)
def command_velocity_body(state, active, cmd):
    """Simulator.command_velocity_body for every active drone: ``cmd`` (N, 4) forward, left,
    up (m/s) and yaw rate (rad/s) in the yaw frame → world velocity target and yaw rate."""
    for i in range(state.shape[0]):
        if not active[i]:
            continue
        s = state[i]
        x, y, z, w = s[QUAT], s[QUAT + 1], s[QUAT + 2], s[QUAT + 3]
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        c, sn = math.cos(yaw), math.sin(yaw)
        f, lft, up = cmd[i, 0], cmd[i, 1], cmd[i, 2]
        s[VEL_TARGET] = c * f + -sn * lft + 0.0 * up
        s[VEL_TARGET + 1] = sn * f + c * lft + 0.0 * up
        s[VEL_TARGET + 2] = 0.0 * f + 0.0 * lft + 1.0 * up
        s[YAW_RATE_SP] = cmd[i, 3]


# ---- people ---------------------------------------------------------------------------------
# Person table columns: path kind (0 polyline, 1 crossing), polyline index, crossing along,
# amplitude, lateral speed, phase, gait phase, leg length; then the outputs: position (3),
# velocity (3), heading, swing.
PP_KIND, PP_POLY, PP_ALONG, PP_AMP, PP_LAT, PP_PHASE, PP_GAIT, PP_LEG = range(8)
PP_POS, PP_VEL, PP_HEADING, PP_SWING = 8, 11, 14, 15
PERSON_COLS = 16
# Polyline table: waypoint offset, count, speed, length, last heading.
PL_OFF, PL_N, PL_SPEED, PL_LEN, PL_LAST = range(5)
POLY_COLS = 5


@nb.njit(cache=True)
def _poly_pos(pl, wp, cum, t):
    off, k = int(pl[PL_OFF]), int(pl[PL_N])
    s = min(max(t, 0.0) * pl[PL_SPEED], pl[PL_LEN])
    # np.searchsorted(cum, s, side="right") - 1
    i = 0
    while i < k and cum[off + i] <= s:
        i += 1
    i -= 1
    i = min(max(i, 0), k - 2)
    seg = cum[off + i + 1] - cum[off + i]
    a = 0.0 if seg <= 0 else (s - cum[off + i]) / seg
    x = wp[off + i, 0] * (1 - a) + wp[off + i + 1, 0] * a
    y = wp[off + i, 1] * (1 - a) + wp[off + i + 1, 1] * a
    return x, y


@nb.njit(cache=True)
def _poly_vel(pl, wp, cum, t):
    if t * pl[PL_SPEED] >= pl[PL_LEN]:
        return 0.0, 0.0
    dt = 0.05
    x1, y1 = _poly_pos(pl, wp, cum, t + dt)
    x0, y0 = _poly_pos(pl, wp, cum, t - dt)
    return (x1 - x0) / (2 * dt), (y1 - y0) / (2 * dt)


@nb.njit(cache=True)
def _poly_heading(pl, wp, cum, t):
    if t * pl[PL_SPEED] >= pl[PL_LEN] - 1e-6:
        return pl[PL_LAST]
    vx, vy = _poly_vel(pl, wp, cum, t)
    return math.atan2(vy, vx)


@nb.njit(cache=True)
def _cross_pos(pp, pl, wp, cum, t):
    bx, by = _poly_pos(pl, wp, cum, t)
    h = _poly_heading(pl, wp, cum, t)
    c, s = math.cos(h), math.sin(h)
    period = 4.0 * pp[PP_AMP] / pp[PP_LAT]
    u = ((t / period + pp[PP_PHASE]) % 1.0) * 4.0
    amp = pp[PP_AMP]
    lat = amp * (u if u < 1 else 2 - u if u < 3 else u - 4)
    along = pp[PP_ALONG]
    return bx + along * c - lat * s, by + along * s + lat * c


@nb.njit(cache=True)
def _person_pos(pp, pl, wp, cum, t):
    if pp[PP_KIND] == 0.0:
        return _poly_pos(pl, wp, cum, t)
    return _cross_pos(pp, pl, wp, cum, t)


@nb.njit(cache=True)
def _person_vel(pp, pl, wp, cum, t):
    if pp[PP_KIND] == 0.0:
        return _poly_vel(pl, wp, cum, t)
    dt = 0.05
    x1, y1 = _cross_pos(pp, pl, wp, cum, t + dt)
    x0, y0 = _cross_pos(pp, pl, wp, cum, t - dt)
    return (x1 - x0) / (2 * dt), (y1 - y0) / (2 * dt)


@nb.njit(cache=True)
def update_people(people, polys, wp, cum, first, count, times, active):
    """Person.update(t) for the people of every active world (``times[i]`` for world ``i``)."""
    for i in range(first.shape[0]):
        if not active[i]:
            continue
        t = times[i]
        for j in range(first[i], first[i] + count[i]):
            pp = people[j]
            pl = polys[int(pp[PP_POLY])]
            x, y = _person_pos(pp, pl, wp, cum, t)
            vx, vy = _person_vel(pp, pl, wp, cum, t)
            pp[PP_POS], pp[PP_POS + 1], pp[PP_POS + 2] = x, y, 0.0
            pp[PP_VEL], pp[PP_VEL + 1], pp[PP_VEL + 2] = vx, vy, 0.0
            speed = math.hypot(vx, vy)
            if speed > 1e-3:
                if pp[PP_KIND] == 0.0:
                    pp[PP_HEADING] = _poly_heading(pl, wp, cum, t)
                else:
                    pp[PP_HEADING] = math.atan2(vy, vx)
            step_hz = speed / (0.8 * pp[PP_LEG]) / 2.0
            phase = pp[PP_GAIT] + 2 * math.pi * step_hz * t
            pp[PP_SWING] = math.radians(min(30.0, 20.0 * speed)) * math.sin(phase)
