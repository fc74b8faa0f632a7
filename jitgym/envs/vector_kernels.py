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
def roi_counts(pattern, rot, roi, counts, active):
    """Pattern directions inside each drone's region-of-interest cone (``roi[i]``: world
    direction (3), cos of the half angle, flag)."""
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
    roi,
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
        if roi[i, 4] != 0.0:
            lx = r[0, 0] * roi[i, 0] + r[1, 0] * roi[i, 1] + r[2, 0] * roi[i, 2]
            ly = r[0, 1] * roi[i, 0] + r[1, 1] * roi[i, 1] + r[2, 1] * roi[i, 2]
            lz = r[0, 2] * roi[i, 0] + r[1, 2] * roi[i, 1] + r[2, 2] * roi[i, 2]
            for q in range(m):
                if pattern[q, 0] * lx + pattern[q, 1] * ly + pattern[q, 2] * lz > roi[i, 3]:
                    for a in range(3):
                        dirs[n, a] = (
                            pattern[q, 0] * r[a, 0]
                            + pattern[q, 1] * r[a, 1]
                            + pattern[q, 2] * r[a, 2]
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
