"""Sensing kernels of the batched vector env (numba): the people's collision primitives, the
LiDAR scans and the oracle's ray-tested visibility of N worlds.

They compute what :class:`~jitgym.sensors.lidar.Lidar.scan` and
:meth:`~jitgym.sensors.camera.Camera.geometric_ground_truth` compute, with the analytic caster
of :mod:`jitgym.sensors.raycast`; small matrix products are scalar loops here and BLAS calls
there, so results agree to the last bits of float64 (the observations' float32 hide them).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from jitgym.sensors.raycast import PRIM_COLS, cast_segments
from jitgym.sim import batched as B

# Appearance table columns (per person): hip height, torso half (3), head centre height, head
# radius, height, limbs: 4 × (pivot (3), half (3)), box3d local corners (8 × 3).
A_HIP, A_TORSO, A_HEAD_Z, A_HEAD_R, A_HEIGHT, A_LIMBS, A_BOX3D = 0, 1, 4, 5, 6, 7, 31
APP_COLS = 55
PRIMS_PER_PERSON = 6  # torso, 4 limbs, head

# Per-person truth output columns: visibility, depth, full box (4), visible box (4), box3d (4),
# flags (full, visible, box3d valid).
T_VIS, T_DEPTH, T_FULL, T_VISBOX, T_BOX3D, T_HAS_FULL, T_HAS_VIS, T_HAS_BOX3D = (
    0,
    1,
    2,
    6,
    10,
    14,
    15,
    16,
)
TRUTH_COLS = 17

_UNIT = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64)


def appearance_row(ap) -> np.ndarray:
    row = np.zeros(APP_COLS)
    row[A_HIP] = ap.hip_height
    row[A_TORSO : A_TORSO + 3] = ap.torso_half
    row[A_HEAD_Z] = ap.head_center_height
    row[A_HEAD_R] = ap.head_radius
    row[A_HEIGHT] = ap.height_m
    for k, (pivot, half, _) in enumerate(ap.limbs()):
        row[A_LIMBS + 6 * k : A_LIMBS + 6 * k + 3] = pivot
        row[A_LIMBS + 6 * k + 3 : A_LIMBS + 6 * k + 6] = half
    row[A_BOX3D : A_BOX3D + 24] = ap.box3d_local.reshape(24)
    return row


@nb.njit(cache=True)
def _person_parts(pp, ap, out, body):
    """Person.parts() and head() as prim rows (torso, limbs: boxes; head: sphere) into ``out``
    (6, PRIM_COLS)."""
    h = pp[B.PP_HEADING]
    c, s = math.cos(h), math.sin(h)
    px, py, pz = pp[B.PP_POS], pp[B.PP_POS + 1], pp[B.PP_POS + 2]
    bx, by, bz = px + 0.0, py + 0.0, pz + ap[A_HIP]
    # Torso: centre base + r @ (0, 0, th_z), rotation r.
    row = out[0]
    row[0] = 0.0
    row[1] = body
    th2 = ap[A_TORSO + 2]
    row[2] = bx + (c * 0.0 + -s * 0.0 + 0.0 * th2)
    row[3] = by + (s * 0.0 + c * 0.0 + 0.0 * th2)
    row[4] = bz + (0.0 * 0.0 + 0.0 * 0.0 + 1.0 * th2)
    r = (c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
    for k in range(9):
        row[5 + k] = r[k]
    row[14], row[15], row[16] = ap[A_TORSO], ap[A_TORSO + 1], th2
    sw = pp[B.PP_SWING]
    for k in range(4):
        ang = sw if k == 0 else -sw if k == 1 else -0.8 * sw if k == 2 else 0.8 * sw
        ca, sa = math.cos(ang), math.sin(ang)
        # rot = r @ ry, ry = [[ca, 0, sa], [0, 1, 0], [-sa, 0, ca]]
        r00 = c * ca + -s * 0.0 + 0.0 * -sa
        r01 = c * 0.0 + -s * 1.0 + 0.0 * 0.0
        r02 = c * sa + -s * 0.0 + 0.0 * ca
        r10 = s * ca + c * 0.0 + 0.0 * -sa
        r11 = s * 0.0 + c * 1.0 + 0.0 * 0.0
        r12 = s * sa + c * 0.0 + 0.0 * ca
        r20 = 0.0 * ca + 0.0 * 0.0 + 1.0 * -sa
        r21 = 0.0 * 0.0 + 0.0 * 1.0 + 1.0 * 0.0
        r22 = 0.0 * sa + 0.0 * 0.0 + 1.0 * ca
        o = A_LIMBS + 6 * k
        pvx, pvy, pvz = ap[o], ap[o + 1], ap[o + 2]
        hx, hy, hz = ap[o + 3], ap[o + 4], ap[o + 5]
        row = out[1 + k]
        row[0] = 0.0
        row[1] = body
        row[2] = bx + (c * pvx + -s * pvy + 0.0 * pvz) + (r00 * 0.0 + r01 * 0.0 + r02 * -hz)
        row[3] = by + (s * pvx + c * pvy + 0.0 * pvz) + (r10 * 0.0 + r11 * 0.0 + r12 * -hz)
        row[4] = bz + (0.0 * pvx + 0.0 * pvy + 1.0 * pvz) + (r20 * 0.0 + r21 * 0.0 + r22 * -hz)
        row[5], row[6], row[7] = r00, r01, r02
        row[8], row[9], row[10] = r10, r11, r12
        row[11], row[12], row[13] = r20, r21, r22
        row[14], row[15], row[16] = hx, hy, hz
    row = out[5]
    row[0] = 2.0
    row[1] = body
    row[2], row[3], row[4] = px + 0.0, py + 0.0, pz + ap[A_HEAD_Z]
    for k in range(9):
        row[5 + k] = 1.0 if k in (0, 4, 8) else 0.0
    hr = ap[A_HEAD_R]
    row[14], row[15], row[16] = hr, hr, hr


@nb.njit(cache=True)
def update_person_prims(
    people, apps, bodies, prims, groups, prim_of_person, group_of_person, active_env, env_of_person
):
    """Pose every active world's people's primitives and bounding spheres."""
    for j in range(people.shape[0]):
        if not active_env[env_of_person[j]]:
            continue
        p0 = prim_of_person[j]
        _person_parts(people[j], apps[j], prims[p0 : p0 + PRIMS_PER_PERSON], bodies[j])
        g = groups[group_of_person[j]]
        hgt = apps[j, A_HEIGHT]
        g[0] = p0
        g[1] = PRIMS_PER_PERSON
        g[2] = people[j, B.PP_POS]
        g[3] = people[j, B.PP_POS + 1]
        g[4] = people[j, B.PP_POS + 2] + 0.5 * hgt
        g[5] = 0.75 * hgt


@nb.njit(cache=True)
def roi_counts(pattern, rot, roi, counts, active, roi_index):
    """Pattern directions inside each drone's region-of-interest cone (``roi[i]``: world
    direction (3), cos of the half angle, flag): their number ``counts[i]`` and their indices
    ``roi_index[i, :counts[i]]`` in pattern order (what :func:`lidar_scans` casts)."""
    for i in range(rot.shape[0]):
        counts[i] = 0
        if not active[i] or roi[i, 4] == 0.0:
            continue
        r = rot[i]
        lx = r[0, 0] * roi[i, 0] + r[1, 0] * roi[i, 1] + r[2, 0] * roi[i, 2]
        ly = r[0, 1] * roi[i, 0] + r[1, 1] * roi[i, 1] + r[2, 1] * roi[i, 2]
        lz = r[0, 2] * roi[i, 0] + r[1, 2] * roi[i, 1] + r[2, 2] * roi[i, 2]
        cth = roi[i, 3]
        n = 0
        for k in range(pattern.shape[0]):
            if pattern[k, 0] * lx + pattern[k, 1] * ly + pattern[k, 2] * lz > cth:
                roi_index[i, n] = k
                n += 1
        counts[i] = n


@nb.njit(cache=True)
def lidar_scans(
    pattern,
    pos,
    rot,
    mount,
    scan_start,
    rays_per_scan,
    roi_count,
    roi_index,
    noise,
    noise_start,
    max_range,
    blind,
    prims,
    groups,
    gstart,
    gcount,
    ground_body,
    points,
    npoints,
    active,
):
    """One scan per active drone into ``points[i, :npoints[i]]`` (float32 world points)."""
    m = pattern.shape[0]
    nmax = points.shape[1]
    deltas = np.empty((nmax, 3))
    dirs = np.empty((nmax, 3))
    ids = np.empty(nmax, dtype=np.int64)
    frac = np.empty(nmax)
    origin = np.empty(3)
    for i in range(pos.shape[0]):
        npoints[i] = 0
        if not active[i]:
            continue
        r = rot[i]
        for a in range(3):
            origin[a] = pos[i, a] + (r[a, 0] * mount[0] + r[a, 1] * mount[1] + r[a, 2] * mount[2])
        n = 0
        for k in range(rays_per_scan):
            q = (scan_start[i] + k) % m
            for a in range(3):
                dirs[n, a] = (
                    pattern[q, 0] * r[a, 0] + pattern[q, 1] * r[a, 1] + pattern[q, 2] * r[a, 2]
                )
            n += 1
        for c in range(roi_count[i]):  # the region of interest's directions (roi_counts)
            q = roi_index[i, c]
            for a in range(3):
                dirs[n, a] = (
                    pattern[q, 0] * r[a, 0] + pattern[q, 1] * r[a, 1] + pattern[q, 2] * r[a, 2]
                )
            n += 1
        for k in range(n):
            for a in range(3):
                deltas[k, a] = (origin[a] + dirs[k, a] * max_range) - origin[a]
        g0 = gstart[i]
        cast_segments(
            origin,
            deltas[:n],
            prims,
            groups[g0 : g0 + gcount[i]],
            ground_body[i],
            ids,
            frac,
            0,
        )
        c = 0
        ns = noise_start[i]
        for k in range(n):
            rng_k = frac[k] * max_range + noise[ns + k]
            if ids[k] >= 0 and rng_k >= blind and rng_k <= max_range:
                for a in range(3):
                    points[i, c, a] = np.float32(origin[a] + dirs[k, a] * rng_k)
                c += 1
        npoints[i] = c


@nb.njit(cache=True)
def _project(x, y, z, lens, rc, fx, fy, cx, cy):
    dx, dy, dz = x - lens[0], y - lens[1], z - lens[2]
    pcx = dx * rc[0, 0] + dy * rc[1, 0] + dz * rc[2, 0]
    pcy = dx * rc[0, 1] + dy * rc[1, 1] + dz * rc[2, 1]
    pcz = dx * rc[0, 2] + dy * rc[1, 2] + dz * rc[2, 2]
    return fx * pcx / pcz + cx, fy * pcy / pcz + cy, pcz


@nb.njit(cache=True)
def geometric_truth(
    people,
    apps,
    bodies,
    pfirst,
    pcount,
    lens,
    rcam,
    intr,
    width,
    height,
    near,
    prims,
    groups,
    gstart,
    gcount,
    ground_body,
    truth,
    active,
):
    """Camera.geometric_ground_truth for every active world into ``truth`` (person rows)."""
    fx, fy, cx, cy = intr[0], intr[1], intr[2], intr[3]
    parts = np.empty((PRIMS_PER_PERSON, PRIM_COLS))
    deltas = np.empty((19, 3))
    ids = np.empty(19, dtype=np.int64)
    frac = np.empty(19)
    sel = np.empty(19, dtype=np.bool_)
    zs = (-0.6, 0.0, 0.6)
    for i in range(pfirst.shape[0]):
        if not active[i]:
            continue
        L = lens[i]
        rc = rcam[i]
        g0 = gstart[i]
        for j in range(pfirst[i], pfirst[i] + pcount[i]):
            t = truth[j]
            for c in range(TRUTH_COLS):
                t[c] = 0.0
            pp = people[j]
            ap = apps[j]
            # box3d (heading-aligned upright box) and the depth of the point 1 m above the feet.
            h = pp[B.PP_HEADING]
            ch, sh = math.cos(h), math.sin(h)
            px, py, pz = pp[B.PP_POS], pp[B.PP_POS + 1], pp[B.PP_POS + 2]
            u0, v0, u1, v1 = 1e300, 1e300, -1e300, -1e300
            behind = False
            for k in range(8):
                lx, ly, lz = ap[A_BOX3D + 3 * k], ap[A_BOX3D + 3 * k + 1], ap[A_BOX3D + 3 * k + 2]
                wx = px + (lx * ch + ly * -sh + lz * 0.0)
                wy = py + (lx * sh + ly * ch + lz * 0.0)
                wz = pz + (lx * 0.0 + ly * 0.0 + lz * 1.0)
                u, v, z = _project(wx, wy, wz, L, rc, fx, fy, cx, cy)
                if z <= near:
                    behind = True
                u0, v0, u1, v1 = min(u0, u), min(v0, v), max(u1, u), max(v1, v)
            _, _, depth = _project(px + 0.0, py + 0.0, pz + 1.0, L, rc, fx, fy, cx, cy)
            t[T_DEPTH] = depth
            if behind:
                continue
            bu, bv = np.float32(u0), np.float32(v0)
            bw, bh = np.float32(u1 - u0), np.float32(v1 - v0)
            t[T_BOX3D], t[T_BOX3D + 1], t[T_BOX3D + 2], t[T_BOX3D + 3] = bu, bv, bw, bh
            t[T_HAS_BOX3D] = 1.0
            if bu >= width or bv >= height or bu + bw <= 0 or bv + bh <= 0:
                continue
            # Sample points: the head centre, then three along each part's axis.
            _person_parts(pp, ap, parts, bodies[j])
            ns = 0
            for q in range(1 + 3 * 5):
                if q == 0:
                    wx, wy, wz = parts[5, 2], parts[5, 3], parts[5, 4]
                else:
                    prt = parts[(q - 1) // 3]
                    zz = zs[(q - 1) % 3]
                    a0, a1, a2 = prt[14] * 0.0, prt[15] * 0.0, prt[16] * zz
                    wx = prt[2] + (prt[5] * a0 + prt[6] * a1 + prt[7] * a2)
                    wy = prt[3] + (prt[8] * a0 + prt[9] * a1 + prt[10] * a2)
                    wz = prt[4] + (prt[11] * a0 + prt[12] * a1 + prt[13] * a2)
                u, v, z = _project(wx, wy, wz, L, rc, fx, fy, cx, cy)
                inside = z > near and u >= 0 and u < width and v >= 0 and v < height
                sel[q] = inside
                if inside:
                    dx, dy, dz = wx - L[0], wy - L[1], wz - L[2]
                    dist = math.sqrt(dx * dx + dy * dy + dz * dz)
                    f = 1.0 + 0.05 / dist
                    deltas[ns, 0] = (L[0] + dx * f) - L[0]
                    deltas[ns, 1] = (L[1] + dy * f) - L[1]
                    deltas[ns, 2] = (L[2] + dz * f) - L[2]
                    ns += 1
            seen = 0
            if ns:
                cast_segments(
                    L, deltas[:ns], prims, groups[g0 : g0 + gcount[i]], ground_body[i], ids, frac, 0
                )
                for k in range(ns):
                    if ids[k] == bodies[j]:
                        seen += 1
            vis = seen / 16.0
            t[T_VIS] = vis
            if vis <= 0:
                continue
            # parts_box: the projected part corners and the head disc.
            lo_u, lo_v, hi_u, hi_v = 1e300, 1e300, -1e300, -1e300
            bad = False
            for k in range(5):
                prt = parts[k]
                for cc in range(8):
                    ex = _UNIT[cc, 0] * prt[14]
                    ey = _UNIT[cc, 1] * prt[15]
                    ez = _UNIT[cc, 2] * prt[16]
                    wx = prt[2] + (ex * prt[5] + ey * prt[6] + ez * prt[7])
                    wy = prt[3] + (ex * prt[8] + ey * prt[9] + ez * prt[10])
                    wz = prt[4] + (ex * prt[11] + ey * prt[12] + ez * prt[13])
                    u, v, z = _project(wx, wy, wz, L, rc, fx, fy, cx, cy)
                    if z <= near:
                        bad = True
                    lo_u, lo_v = min(lo_u, u), min(lo_v, v)
                    hi_u, hi_v = max(hi_u, u), max(hi_v, v)
            uh, vh, zh = _project(parts[5, 2], parts[5, 3], parts[5, 4], L, rc, fx, fy, cx, cy)
            if bad or zh <= near:
                continue
            rad = fx * parts[5, 14] / zh
            lo_u, lo_v = min(lo_u, uh - rad), min(lo_v, vh - rad)
            hi_u, hi_v = max(hi_u, uh + rad), max(hi_v, vh + rad)
            f0, f1 = np.float32(lo_u), np.float32(lo_v)
            f2, f3 = np.float32(hi_u - lo_u), np.float32(hi_v - lo_v)
            t[T_FULL], t[T_FULL + 1], t[T_FULL + 2], t[T_FULL + 3] = f0, f1, f2, f3
            t[T_HAS_FULL] = 1.0
            # clip_box in float32
            x0 = max(f0, np.float32(0.0))
            y0 = max(f1, np.float32(0.0))
            x1 = min(np.float32(f0 + f2), np.float32(width))
            y1 = min(np.float32(f1 + f3), np.float32(height))
            if x1 <= x0 or y1 <= y0:
                continue
            t[T_VISBOX], t[T_VISBOX + 1] = x0, y0
            t[T_VISBOX + 2], t[T_VISBOX + 3] = np.float32(x1 - x0), np.float32(y1 - y0)
            t[T_HAS_VIS] = 1.0


# ---- target fusion ---------------------------------------------------------------------------
# Fusion constants (``fusion_consts``): box shrink (float32 and 1 - shrink in float32, as numpy
# casts the python floats against the float32 box), ground z (float32, as against the float32
# points), cluster gap, min cluster points, LiDAR σ², surface offset, person height, box pixel σ,
# box range relative σ, gate χ², max speed, coast timeout, initial velocity σ.
(
    FC_SHRINK32,
    FC_OMS32,
    FC_GROUND32,
    FC_GAP,
    FC_MIN_PTS,
    FC_LIDAR_VAR,
    FC_SURFACE,
    FC_PERSON_H,
    FC_PIX_STD,
    FC_RANGE_REL,
    FC_GATE,
    FC_MAX_SPEED,
    FC_COAST,
    FC_INIT_VEL,
) = range(14)
FUSION_CONSTS = 14
# Sources written to ``source``: 0 unchanged, 1 "lidar", 2 "box", 3 reset ("none").
SRC_KEEP, SRC_LIDAR, SRC_BOX, SRC_NONE = 0, 1, 2, 3


def fusion_consts(cfg) -> np.ndarray:
    """The :class:`~jitgym.perception.fusion.FusionConfig` numbers the kernel reads."""
    out = np.zeros(FUSION_CONSTS)
    out[FC_SHRINK32] = np.float32(cfg.box_shrink)
    out[FC_OMS32] = np.float32(1 - cfg.box_shrink)
    out[FC_GROUND32] = np.float32(cfg.ground_z_m)
    out[FC_GAP] = cfg.cluster_gap_m
    out[FC_MIN_PTS] = cfg.min_cluster_points
    out[FC_LIDAR_VAR] = cfg.lidar_pos_std_m**2
    out[FC_SURFACE] = cfg.surface_offset_m
    out[FC_PERSON_H] = cfg.person_height_m
    out[FC_PIX_STD] = cfg.box_pixel_std
    out[FC_RANGE_REL] = cfg.box_range_rel_std
    out[FC_GATE] = cfg.gate_chi2
    out[FC_MAX_SPEED] = cfg.max_speed_mps
    out[FC_COAST] = cfg.coast_timeout_s
    out[FC_INIT_VEL] = cfg.init_vel_std_mps
    return out


@nb.njit(cache=True)
def _mahalanobis2(x, P, m, cov):
    """y · solve(P[:3, :3] + R, y) with y = m − x[:3] (TargetFusion.mahalanobis2)."""
    s = np.empty((3, 3))
    y = np.empty(3)
    for a in range(3):
        y[a] = m[a] - x[a]
        for b in range(3):
            s[a, b] = P[a, b] + cov[a, b]
    sol = np.linalg.solve(s, y)
    return y[0] * sol[0] + y[1] * sol[1] + y[2] * sol[2]


@nb.njit(cache=True)
def fusion_step(
    state, x, P, F, Q, alpha_sq, dt, has_box, box, lens, rcam, intr, points, npts, c, scratch
):
    """TargetFusion.step for one env, in place: ``state`` = [initialised, time since update,
    applied (out), source (out)], ``x`` (6,), ``P`` (6, 6); the prediction with ``F`` and
    ``Q``; for a box (float32 (4,)), its LiDAR measurements (points (n, 3) float32 in the
    box, clustered along the ray) or its box-range one, the chosen candidate, the gate and the
    Kalman update as filterpy computes it. ``scratch`` (n, 4) holds the points in the box."""
    state[2] = 0.0
    state[3] = SRC_KEEP
    state[1] += dt
    if state[0] != 0.0:
        if state[1] > c[FC_COAST]:  # TargetFusion.reset
            state[0] = 0.0
            state[1] = 0.0
            state[3] = SRC_NONE
            for a in range(6):
                x[a] = 0.0
                for b in range(6):
                    P[a, b] = 100.0 if a == b else 0.0
        else:
            xn = F @ x
            Pn = alpha_sq * ((F @ P) @ F.T) + Q
            x[:] = xn
            P[:, :] = Pn
    if not has_box:
        return
    fx, fy, cx, cy = intr[0], intr[1], intr[2], intr[3]
    bx, by, bw, bh = box[0], box[1], box[2], box[3]
    sh, oms = np.float32(c[FC_SHRINK32]), np.float32(c[FC_OMS32])
    u_lo, u_hi = np.float64(bx + sh * bw), np.float64(bx + oms * bw)
    v_lo, v_hi = np.float64(by + sh * bh), np.float64(by + oms * bh)
    gz = np.float32(c[FC_GROUND32])
    m = 0
    for k in range(npts):
        if not points[k, 2] > gz:
            continue
        px, py, pz = np.float64(points[k, 0]), np.float64(points[k, 1]), np.float64(points[k, 2])
        dx, dy, dz = px - lens[0], py - lens[1], pz - lens[2]
        pcx = dx * rcam[0, 0] + dy * rcam[1, 0] + dz * rcam[2, 0]
        pcy = dx * rcam[0, 1] + dy * rcam[1, 1] + dz * rcam[2, 1]
        pcz = dx * rcam[0, 2] + dy * rcam[1, 2] + dz * rcam[2, 2]
        if not pcz > 0.1:
            continue
        u = fx * pcx / pcz + cx
        v = fy * pcy / pcz + cy
        if u >= u_lo and u <= u_hi and v >= v_lo and v <= v_hi:
            scratch[m, 0], scratch[m, 1], scratch[m, 2] = px, py, pz
            scratch[m, 3] = math.sqrt(dx * dx + dy * dy + dz * dz)
            m += 1
    # Candidates: (position (3), covariance (3, 3), points) per cluster, or the box-range one.
    cand = np.empty((m + 1, 3))
    cand_cov = np.empty((m + 1, 3, 3))
    cand_n = np.zeros(m + 1, dtype=np.int64)
    nc = 0
    if m:
        order = np.argsort(scratch[:m, 3])
        start = 0
        for q in range(1, m + 1):
            if q == m or scratch[order[q], 3] - scratch[order[q - 1], 3] > c[FC_GAP]:
                cnt = q - start
                if cnt >= c[FC_MIN_PTS]:
                    s0, s1, s2 = np.float32(0.0), np.float32(0.0), np.float32(0.0)
                    for r in range(start, q):
                        s0 += np.float32(scratch[order[r], 0])
                        s1 += np.float32(scratch[order[r], 1])
                        s2 += np.float32(scratch[order[r], 2])
                    c0 = np.float64(s0 / np.float32(cnt))
                    c1 = np.float64(s1 / np.float32(cnt))
                    c2 = np.float64(s2 / np.float32(cnt))
                    r0, r1, r2 = c0 - lens[0], c1 - lens[1], c2 - lens[2]
                    nr = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
                    r0, r1, r2 = r0 / nr, r1 / nr, r2 / nr
                    cand[nc, 0] = c0 + c[FC_SURFACE] * r0
                    cand[nc, 1] = c1 + c[FC_SURFACE] * r1
                    cand[nc, 2] = c2 + c[FC_SURFACE] * r2
                    for a in range(3):
                        for b in range(3):
                            cand_cov[nc, a, b] = c[FC_LIDAR_VAR] if a == b else 0.0
                    cand_n[nc] = cnt
                    nc += 1
                start = q
    source = SRC_LIDAR
    if nc == 0:
        h = np.float64(bh)
        if h < 2.0:
            return
        w = np.float64(bw)
        depth = fy * c[FC_PERSON_H] / h
        rc0 = (np.float64(bx) + w / 2 - cx) / fx * depth
        rc1 = (np.float64(by) + h / 2 - cy) / fy * depth
        rc2 = 1.0 * depth
        for a in range(3):
            cand[0, a] = lens[a] + (rcam[a, 0] * rc0 + rcam[a, 1] * rc1 + rcam[a, 2] * rc2)
        lat = depth * c[FC_PIX_STD] / fx
        diag = np.array([lat**2, lat**2, (c[FC_RANGE_REL] * depth) ** 2])
        cov = (rcam * diag) @ rcam.T
        cand_cov[0] = cov
        nc = 1
        source = SRC_BOX
    # Choose.
    best = 0
    if state[0] != 0.0:
        best_d = np.inf
        for q in range(nc):
            d2 = _mahalanobis2(x, P, cand[q], cand_cov[q])
            if d2 < best_d:
                best, best_d = q, d2
    else:
        best_d = np.inf
        for q in range(nc):
            e0, e1, e2 = cand[q, 0] - lens[0], cand[q, 1] - lens[1], cand[q, 2] - lens[2]
            d = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2) - 0.05 * cand_n[q]
            if d < best_d:
                best, best_d = q, d
    z = cand[best]
    R = cand_cov[best]
    if state[0] == 0.0:
        for a in range(6):
            x[a] = z[a] if a < 3 else 0.0
            for b in range(6):
                P[a, b] = 0.0
        for a in range(3):
            for b in range(3):
                P[a, b] = R[a, b]
            P[3 + a, 3 + a] = c[FC_INIT_VEL] ** 2
        P[5, 5] = 0.3**2
        state[0] = 1.0
    else:
        if _mahalanobis2(x, P, z, R) > c[FC_GATE]:
            return
        j0, j1 = z[0] - x[0], z[1] - x[1]
        if math.sqrt(j0 * j0 + j1 * j1) > max(0.5, c[FC_MAX_SPEED] * state[1]):
            return
        # filterpy: y = z − Hx; S = H P Hᵀ + R; K = P Hᵀ S⁻¹; x += K y;
        # P = (I − K H) P (I − K H)ᵀ + K R Kᵀ.
        pht = P[:, :3].copy()
        S = pht[:3, :] + R
        Kg = pht @ np.linalg.inv(S)
        y = z - x[:3]
        x[:] = x + Kg @ y
        ikh = np.eye(6)
        ikh[:, :3] -= Kg
        P[:, :] = (ikh @ P) @ ikh.T + (Kg @ R) @ Kg.T
    state[1] = 0.0
    state[2] = 1.0
    state[3] = source


# ---- observation -----------------------------------------------------------------------------
OBS_FIELDS = (
    "box",
    "box_score",
    "box_visible",
    "track_age",
    "time_since_seen",
    "target_rel_pos",
    "target_vel",
    "target_pos_std",
    "estimate_valid",
    "drone_vel",
    "roll_pitch",
    "yaw_rate",
    "altitude",
    "lidar_sectors",
    "prev_action",
)
"""The layout :func:`observation_row` writes (the default fields, in order)."""


@nb.njit(cache=True)
def observation_row(
    out,
    low,
    high,
    box,
    has_box,
    score,
    track_age,
    since_seen,
    est_init,
    x,
    P,
    odo_pos,
    odo_vel,
    odo_quat,
    rates,
    points,
    npts,
    action,
    n_sec,
    sec_range,
    band,
    width,
    height,
):
    """FollowEnv._observation into ``out`` (float32, the default layout): the locked box in
    image fractions (float32 arithmetic, as numpy does it on the float32 box), the fused
    estimate in the yaw frame, odometry, :func:`~jitgym.envs.follow_env.lidar_sectors` of the
    scan, the previous action; non-finite values to 0, clipped to the bounds."""
    vals = np.empty(out.shape[0])
    if has_box:
        bx, by, bw, bh = box[0], box[1], box[2], box[3]
        two, fw, fh = np.float32(2.0), np.float32(width), np.float32(height)
        vals[0] = (bx + bw / two) / fw
        vals[1] = (by + bh / two) / fh
        vals[2] = bw / fw
        vals[3] = bh / fh
    else:
        vals[0] = vals[1] = vals[2] = vals[3] = 0.0
    vals[4] = score
    vals[5] = 1.0 if has_box else 0.0
    vals[6] = track_age / 10.0
    vals[7] = since_seen / 5.0
    qx, qy, qz, qw = odo_quat[0], odo_quat[1], odo_quat[2], odo_quat[3]
    roll = math.atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (qw * qy - qz * qx))))
    yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    cy_, sy_ = math.cos(yaw), math.sin(yaw)
    if est_init:
        e0, e1, e2 = x[0] - odo_pos[0], x[1] - odo_pos[1], x[2] - odo_pos[2]
        vals[8] = cy_ * e0 + sy_ * e1 + 0.0 * e2
        vals[9] = -sy_ * e0 + cy_ * e1 + 0.0 * e2
        vals[10] = 0.0 * e0 + 0.0 * e1 + 1.0 * e2
        vals[11] = cy_ * x[3] + sy_ * x[4] + 0.0 * x[5]
        vals[12] = -sy_ * x[3] + cy_ * x[4] + 0.0 * x[5]
        vals[13] = 0.0 * x[3] + 0.0 * x[4] + 1.0 * x[5]
        for a in range(3):
            vals[14 + a] = math.sqrt(max(P[a, a], 0.0))
    else:
        for a in range(6):
            vals[8 + a] = 0.0
        for a in range(3):
            vals[14 + a] = 10.0
    vals[17] = 1.0 if est_init else 0.0
    vals[18] = cy_ * odo_vel[0] + sy_ * odo_vel[1] + 0.0 * odo_vel[2]
    vals[19] = -sy_ * odo_vel[0] + cy_ * odo_vel[1] + 0.0 * odo_vel[2]
    vals[20] = 0.0 * odo_vel[0] + 0.0 * odo_vel[1] + 1.0 * odo_vel[2]
    vals[21] = roll
    vals[22] = pitch
    vals[23] = rates[2]
    vals[24] = odo_pos[2]
    s0 = 25
    for k in range(n_sec):
        vals[s0 + k] = 1.0
    two_pi = 2 * np.pi
    half = np.pi / n_sec
    width_s = two_pi / n_sec
    for k in range(npts):
        dx = np.float64(points[k, 0]) - odo_pos[0]
        dy = np.float64(points[k, 1]) - odo_pos[1]
        dz = np.float64(points[k, 2]) - odo_pos[2]
        if not abs(dz) <= band:
            continue
        rng = math.hypot(dx, dy)
        ang = (math.atan2(dy, dx) - yaw + half) % two_pi
        idx = min(int(ang / width_s), n_sec - 1)
        r = min(rng / sec_range, 1.0)
        if r < vals[s0 + idx]:
            vals[s0 + idx] = r
    a0 = s0 + n_sec
    for k in range(4):
        vals[a0 + k] = action[k]
    for k in range(out.shape[0]):
        v = np.float32(vals[k])
        if not math.isfinite(v):
            v = np.float32(0.0)
        if v < low[k]:
            v = low[k]
        if v > high[k]:
            v = high[k]
        out[k] = v
