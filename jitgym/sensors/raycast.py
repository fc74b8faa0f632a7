"""Exact analytic ray casting against the scene's primitives, compiled with numba.

The PyBullet scene of :mod:`jitgym.sim.world` is made of a ground plane (z = 0), boxes (box
obstacles, people's torsos and limbs), z-axis cylinders (pillars, tree trunks) and spheres (tree
canopies, heads). :class:`RayScene` holds them as flat float64 arrays and casts rays against
them in closed form (slab test for boxes, quadratic plus caps for cylinders, quadratic for
spheres), returning what ``rayTestBatch`` returns: the body id of the first hit (-1 for none)
and the hit fraction along the segment. Bullet casts rays against convex shapes iteratively in
float precision; the analytic result agrees with it to Bullet's precision (a test checks).

Culling: primitives come in groups (one obstacle, one person), each with a bounding sphere. A
ray skips a group when the ray misses the group's sphere (one dot product and a compare,
no allocation in the loop).

Layout of ``prims`` (M, 17): kind (0 box, 1 cylinder, 2 sphere), body id, centre (3), rotation
world←local row-major (9), half extents (box: x, y, z; cylinder: radius, radius, half height;
sphere: radius, radius, radius). ``groups`` (G, 6): first prim, prim count, bounding-sphere centre
(3), bounding-sphere radius.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

BOX, CYLINDER, SPHERE = 0, 1, 2
PRIM_COLS = 17
GROUP_COLS = 6


@nb.njit(cache=True, inline="always")
def _local_origin(p, ox, oy, oz, out):
    """o' = Rᵀ (o − c) of prim ``p`` (R stored row-major at p[5:14]) into ``out`` (3,)."""
    rx, ry, rz = ox - p[2], oy - p[3], oz - p[4]
    out[0] = p[5] * rx + p[8] * ry + p[11] * rz
    out[1] = p[6] * rx + p[9] * ry + p[12] * rz
    out[2] = p[7] * rx + p[10] * ry + p[13] * rz


@nb.njit(cache=True, inline="always")
def _hit_box(p, lox, loy, loz, dx, dy, dz, tmax):
    # Local frame: o' = Rᵀ (o − c) (given), d' = Rᵀ d; R stored row-major at p[5:14].
    ldx = p[5] * dx + p[8] * dy + p[11] * dz
    ldy = p[6] * dx + p[9] * dy + p[12] * dz
    ldz = p[7] * dx + p[10] * dy + p[13] * dz
    t0 = -1e300
    t1 = 1e300
    for k in range(3):
        if k == 0:
            o, d, h = lox, ldx, p[14]
        elif k == 1:
            o, d, h = loy, ldy, p[15]
        else:
            o, d, h = loz, ldz, p[16]
        if d == 0.0:
            if o < -h or o > h:
                return -1.0
        else:
            inv = 1.0 / d
            a = (-h - o) * inv
            b = (h - o) * inv
            if a > b:
                a, b = b, a
            if a > t0:
                t0 = a
            if b < t1:
                t1 = b
            if t0 > t1:
                return -1.0
    if t1 < 0.0 or t0 > tmax:
        return -1.0
    return t0 if t0 > 0.0 else 0.0


@nb.njit(cache=True, inline="always")
def _hit_sphere(cx, cy, cz, r, ox, oy, oz, dx, dy, dz, tmax):
    mx, my, mz = ox - cx, oy - cy, oz - cz
    a = dx * dx + dy * dy + dz * dz
    b = mx * dx + my * dy + mz * dz
    c = mx * mx + my * my + mz * mz - r * r
    if c <= 0.0:
        return 0.0  # the ray starts inside
    if b >= 0.0:
        return -1.0
    disc = b * b - a * c
    if disc < 0.0:
        return -1.0
    t = (-b - math.sqrt(disc)) / a
    if t > tmax:
        return -1.0
    return t


@nb.njit(cache=True, inline="always")
def _hit_cylinder(p, lox, loy, loz, dx, dy, dz, tmax):
    ldx = p[5] * dx + p[8] * dy + p[11] * dz
    ldy = p[6] * dx + p[9] * dy + p[12] * dz
    ldz = p[7] * dx + p[10] * dy + p[13] * dz
    r = p[14]
    hh = p[16]
    # Interval of the infinite cylinder.
    a = ldx * ldx + ldy * ldy
    c = lox * lox + loy * loy - r * r
    if a == 0.0:
        if c > 0.0:
            return -1.0
        t0, t1 = -1e300, 1e300
    else:
        b = lox * ldx + loy * ldy
        disc = b * b - a * c
        if disc < 0.0:
            return -1.0
        s = math.sqrt(disc)
        t0 = (-b - s) / a
        t1 = (-b + s) / a
    # Intersect with the slab |z| <= hh.
    if ldz == 0.0:
        if loz < -hh or loz > hh:
            return -1.0
    else:
        za = (-hh - loz) / ldz
        zb = (hh - loz) / ldz
        if za > zb:
            za, zb = zb, za
        if za > t0:
            t0 = za
        if zb < t1:
            t1 = zb
    if t0 > t1 or t1 < 0.0 or t0 > tmax:
        return -1.0
    return t0 if t0 > 0.0 else 0.0


@nb.njit(cache=True)
def cast_segments(origin, deltas, prims, groups, ground_body, out_ids, out_frac, start):
    """Cast segments ``origin → origin + deltas[k]`` (fractions in [0, 1]) against the scene.

    Writes ``out_ids[start + k]`` (body id of the first hit, -1 for none) and
    ``out_frac[start + k]`` (hit fraction; 1.0 for none), as ``rayTestBatch`` reports them.
    """
    ox, oy, oz = origin[0], origin[1], origin[2]
    n_groups = groups.shape[0]
    # Per group, once for all segments (they share the origin): the bounding sphere's centre
    # from the origin, its squared distance and radius, and whether the origin lies inside it
    # (then the group is always tested).
    gm = np.empty((n_groups, 6))
    for g in range(n_groups):
        gr = groups[g, 5]
        mx, my, mz = groups[g, 2] - ox, groups[g, 3] - oy, groups[g, 4] - oz
        m2 = mx * mx + my * my + mz * mz
        gm[g, 0], gm[g, 1], gm[g, 2] = mx, my, mz
        gm[g, 3] = m2
        gm[g, 4] = gr * gr
        gm[g, 5] = 1.0 if m2 > gr * gr else 0.0
    # Per prim of the groups, once for all segments: the origin in the prim's local frame.
    # Per prim of the groups, once for all segments: the origin in the prim's local frame and
    # the prim's bounding sphere against the origin (centre from the origin, squared distance,
    # squared radius with a margin so that rounding never culls a hit, origin outside it).
    p0, p1 = prims.shape[0], 0
    for g in range(n_groups):
        first = int(groups[g, 0])
        p0 = min(p0, first)
        p1 = max(p1, first + int(groups[g, 1]))
    lo = np.empty((max(p1 - p0, 0), 9))
    for g in range(n_groups):
        first = int(groups[g, 0])
        for j in range(first, first + int(groups[g, 1])):
            p = prims[j]
            q = lo[j - p0]
            if p[0] != 2.0:
                _local_origin(p, ox, oy, oz, q)
            if p[0] == 0.0:
                r = math.sqrt(p[14] * p[14] + p[15] * p[15] + p[16] * p[16])
            elif p[0] == 1.0:
                r = math.sqrt(p[14] * p[14] + p[16] * p[16])
            else:
                r = p[14]
            r = r * (1.0 + 1e-9) + 1e-9
            mx, my, mz = p[2] - ox, p[3] - oy, p[4] - oz
            m2 = mx * mx + my * my + mz * mz
            q[3], q[4], q[5] = mx, my, mz
            q[6] = m2
            q[7] = r * r
            q[8] = 1.0 if m2 > r * r else 0.0
    for k in range(deltas.shape[0]):
        dx, dy, dz = deltas[k, 0], deltas[k, 1], deltas[k, 2]
        best = 1.0
        best_id = -1
        # Ground plane z = 0 (hit from above).
        if dz < 0.0 and oz > 0.0:
            t = -oz / dz
            if t <= 1.0:
                best = t
                best_id = ground_body
        dd = dx * dx + dy * dy + dz * dz
        sdd = -1.0
        for g in range(n_groups):
            if gm[g, 5] != 0.0:
                proj = gm[g, 0] * dx + gm[g, 1] * dy + gm[g, 2] * dz  # |d| × along the ray
                if proj <= 0.0:
                    continue
                # Squared distance of the sphere's centre from the ray line, × |d|².
                gr2dd = gm[g, 4] * dd
                if gm[g, 3] * dd - proj * proj > gr2dd:
                    continue
                # Nearest possible hit beyond the current best.
                if sdd < 0.0:
                    sdd = math.sqrt(dd)
                if proj - groups[g, 5] * sdd > best * dd:
                    continue
            first = int(groups[g, 0])
            for j in range(first, first + int(groups[g, 1])):
                q = lo[j - p0]
                if q[8] != 0.0:  # the prim's bounding sphere: missed, or behind the origin
                    proj = q[3] * dx + q[4] * dy + q[5] * dz
                    if proj <= 0.0 or q[6] * dd - proj * proj > q[7] * dd:
                        continue
                p = prims[j]
                kind = p[0]
                if kind == 0.0:
                    t = _hit_box(p, q[0], q[1], q[2], dx, dy, dz, best)
                elif kind == 1.0:
                    t = _hit_cylinder(p, q[0], q[1], q[2], dx, dy, dz, best)
                else:
                    t = _hit_sphere(p[2], p[3], p[4], p[14], ox, oy, oz, dx, dy, dz, best)
                if t >= 0.0 and t < best:
                    best = t
                    best_id = int(p[1])
        out_ids[start + k] = best_id
        out_frac[start + k] = best


def _rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _prim(kind: int, body: int, center, rotation, half) -> np.ndarray:
    row = np.empty(PRIM_COLS)
    row[0] = kind
    row[1] = body
    row[2:5] = center
    row[5:14] = np.asarray(rotation, dtype=np.float64).reshape(9)
    row[14:17] = half
    return row


def _bound_radius(row: np.ndarray) -> float:
    kind = int(row[0])
    if kind == BOX:
        return float(np.linalg.norm(row[14:17]))
    if kind == CYLINDER:
        return float(math.hypot(row[14], row[16]))
    return float(row[14])


def obstacle_prims(obstacles, body_ids) -> list[np.ndarray]:
    """Prim rows per obstacle (a list of rows each), as :mod:`jitgym.sim.world` builds them."""
    out = []
    for o, body in zip(obstacles, body_ids, strict=True):
        r = _rot_z(o.yaw)
        if o.kind == "box":
            half = [o.size[0] / 2, o.size[1] / 2, o.size[2] / 2]
            out.append([_prim(BOX, body, [o.x, o.y, half[2]], r, half)])
        elif o.kind == "pillar":
            rad, h = o.size[0], o.size[1]
            out.append([_prim(CYLINDER, body, [o.x, o.y, h / 2], r, [rad, rad, h / 2])])
        else:
            rad, h, rc = o.size
            out.append(
                [
                    _prim(CYLINDER, body, [o.x, o.y, h / 2], r, [rad, rad, h / 2]),
                    _prim(SPHERE, body, [o.x, o.y, h + 0.7 * rc], r, [rc, rc, rc]),
                ]
            )
    return out


def person_prims(person) -> list[np.ndarray]:
    """Rows of the person's collision shapes: torso and limbs (boxes), head (sphere)."""
    body = person.body_id
    rows = [_prim(BOX, body, p.center, p.rotation, p.half_extents) for p in person.parts()]
    hc, hr = person.head()
    rows.append(_prim(SPHERE, person.body_id, hc, np.eye(3), [hr, hr, hr]))
    return rows


def pack_groups(group_rows: list[list[np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """(prims, groups) arrays from a list of groups of prim rows; a group's bounding sphere is
    centred on the mean of its prims' centres and contains every prim's bounding sphere."""
    prims = [row for g in group_rows for row in g]
    prim_arr = np.array(prims, dtype=np.float64).reshape(-1, PRIM_COLS)
    groups = np.empty((len(group_rows), GROUP_COLS))
    k = 0
    for g, rows in enumerate(group_rows):
        centers = np.array([r[2:5] for r in rows])
        c = centers.mean(axis=0)
        rad = max(float(np.linalg.norm(r[2:5] - c)) + _bound_radius(r) for r in rows)
        groups[g, 0] = k
        groups[g, 1] = len(rows)
        groups[g, 2:5] = c
        groups[g, 5] = rad * (1 + 1e-9) + 1e-9
        k += len(rows)
    return prim_arr, groups


class RayScene:
    """The analytic stand-in for a PyBullet client's ``rayTestBatch`` over a simulator's world.

    :meth:`update` reads the world's obstacles and the people's current poses (call it after
    the people moved); :meth:`rayTestBatch` takes the same arguments as PyBullet's and returns
    ``(body id, -1, hit fraction, hit position, (0, 0, 0))`` per ray.
    """

    def __init__(self) -> None:
        self.prims = np.zeros((0, PRIM_COLS))
        self.groups = np.zeros((0, GROUP_COLS))
        self.ground_body = -1
        self._obstacles: list[list[np.ndarray]] = []

    def build(self, world, obstacles) -> None:
        """Static part from the world's obstacles (after :meth:`World.build`)."""
        self.ground_body = int(world.ground_id)
        self._obstacles = obstacle_prims(obstacles, world.obstacle_ids)

    def update(self, people) -> RayScene:
        self.prims, self.groups = pack_groups(self._obstacles + [person_prims(p) for p in people])
        return self

    def cast(self, origin: np.ndarray, deltas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ids, fractions) of segments from one ``origin`` (3,) along ``deltas`` (n, 3)."""
        n = len(deltas)
        ids = np.empty(n, dtype=np.int64)
        frac = np.empty(n)
        cast_segments(
            np.ascontiguousarray(origin, dtype=np.float64),
            np.ascontiguousarray(deltas, dtype=np.float64),
            self.prims,
            self.groups,
            self.ground_body,
            ids,
            frac,
            0,
        )
        return ids, frac

    def rayTestBatch(self, rayFromPositions, rayToPositions, numThreads: int = 0, **_):  # noqa: N802, N803
        frm = np.asarray(rayFromPositions, dtype=np.float64).reshape(-1, 3)
        to = np.asarray(rayToPositions, dtype=np.float64).reshape(-1, 3)
        if len(frm) == 0:
            return []
        ids = np.empty(len(frm), dtype=np.int64)
        frac = np.empty(len(frm))
        # Group rays by origin (the env's calls have one origin per batch).
        same = np.all(frm == frm[0], axis=1)
        if same.all():
            ids, frac = self.cast(frm[0], to - frm[0])
        else:
            for k in range(len(frm)):
                i, f = self.cast(frm[k], (to[k] - frm[k])[None])
                ids[k], frac[k] = i[0], f[0]
        hit = frm + (to - frm) * frac[:, None]
        return [
            (int(ids[k]), -1, float(frac[k]), tuple(hit[k]), (0.0, 0.0, 0.0))
            for k in range(len(frm))
        ]
