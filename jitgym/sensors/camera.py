"""Body-fixed pinhole camera: rendering, projection, ground-truth boxes and camera shake.

The camera looks along body +x, pitched down by ``pitch_down_deg`` and offset by
``mount_offset_m`` (body FLU). Because it is rigidly fixed, every attitude change of the drone
moves the image: that is the viewpoint jitter JitTrack is built for.

Image conventions: pixel ``(u, v)`` covers ``[u, u+1) × [v, v+1)``, u to the right, v down; the
principal point is the image centre ``(W/2, H/2)``. Boxes are ``(x, y, w, h)`` in pixels with
``(x, y)`` the top-left corner.
"""

from __future__ import annotations

import math
import tempfile
import weakref
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import pybullet as pb

from jitgym.sim.frames import camera_rotation, rotation_angle_between
from jitgym.sim.ground import GROUND_TILE_M, AnalyticGround
from jitgym.sim.people import Person
from jitgym.sim.world import asset_path
from jitgym.types import CameraPose, PersonGroundTruth

# The light's diffuse and specular weights of every render (the ambient one is the scenario's).
LIGHT_DIFFUSE = 0.6
LIGHT_SPECULAR = 0.05
_SILHOUETTE_SAMPLES = 4 * 4 * 128 * 128  # supersampled raster budget of one silhouette
_UNIT_CORNERS = np.array(
    [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64
)


@dataclass(frozen=True)
class CameraConfig:
    width: int = 256
    height: int = 144
    hfov_deg: float = 90.0
    pitch_down_deg: float = 20.0
    mount_offset_m: tuple[float, float, float] = (0.15, 0.0, -0.03)  # body FLU
    near_m: float = 0.1
    far_m: float = 80.0

    def __post_init__(self) -> None:
        if not 10.0 < self.hfov_deg < 170.0:
            raise ValueError(f"hfov_deg must be in (10, 170), got {self.hfov_deg!r}")
        for name in ("width", "height"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 16 <= v <= 4096):
                raise ValueError(f"{name} must be an int in [16, 4096], got {v!r}")
        if not -90.0 <= self.pitch_down_deg <= 90.0:
            raise ValueError(f"pitch_down_deg must be in [-90, 90], got {self.pitch_down_deg!r}")
        if not 0 < self.near_m < self.far_m:
            raise ValueError(f"need 0 < near_m < far_m, got {self.near_m!r}, {self.far_m!r}")

    @property
    def fx(self) -> float:
        return (self.width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan((self.height / 2.0) / self.fx))

    @property
    def intrinsics(self) -> np.ndarray:
        """(3, 3) pinhole matrix K (square pixels, principal point at the image centre)."""
        f = self.fx
        return np.array([[f, 0.0, self.width / 2.0], [0.0, f, self.height / 2.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Shake:
    """Camera motion between consecutive frames."""

    rotation_deg: float
    displacement_px: float


class Camera:
    def __init__(self, config: CameraConfig | None = None) -> None:
        self.config = cfg = config or CameraConfig()
        self.K = cfg.intrinsics
        proj = list(
            pb.computeProjectionMatrixFOV(
                fov=cfg.vfov_deg,
                aspect=cfg.width / cfg.height,
                nearVal=cfg.near_m,
                farVal=cfg.far_m,
            )
        )
        # TinyRenderer samples pixel centres at integer window coordinates; shift the image by
        # half a pixel (column-major entries of the third column) so a pixel (u, v) covers
        # [u, u+1) × [v, v+1) as our intrinsics assume. test_render_matches_projection checks it.
        proj[8] += 1.0 / cfg.width
        proj[9] += 1.0 / cfg.height
        self._proj = proj
        self._prev_rotation: np.ndarray | None = None
        # Pixel centres in normalised image coordinates: the ray of pixel (row, col) is
        # (ray_x[col], ray_y[row], 1) in the optical frame (the analytic ground casts them).
        self.ray_x = (np.arange(cfg.width) + 0.5 - self.K[0, 2]) / self.K[0, 0]
        self.ray_y = (np.arange(cfg.height) + 0.5 - self.K[1, 2]) / self.K[1, 1]

    # ---- geometry ---------------------------------------------------------------------------
    def pose(self, position: np.ndarray, r_world_body: np.ndarray) -> CameraPose:
        """Camera pose for a drone at ``position`` (3,) with body rotation (3, 3)."""
        cfg = self.config
        lens = np.asarray(position, dtype=np.float64) + r_world_body @ np.array(cfg.mount_offset_m)
        return CameraPose(lens, camera_rotation(r_world_body, cfg.pitch_down_deg))

    def project(self, points_world: np.ndarray, pose: CameraPose) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) and depths (N,) (optical z, m) of world points (N, 3)."""
        pc = (np.asarray(points_world, dtype=np.float64) - pose.position) @ pose.rotation
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.K[0, 0] * pc[:, 0] / z + self.K[0, 2]
            v = self.K[1, 1] * pc[:, 1] / z + self.K[1, 2]
        return np.stack([u, v], axis=1), z

    def ray_directions(self, pixels: np.ndarray, pose: CameraPose) -> np.ndarray:
        """Unit world directions (N, 3) through pixel coordinates (N, 2)."""
        px = np.asarray(pixels, dtype=np.float64)
        d = np.stack(
            [
                (px[:, 0] - self.K[0, 2]) / self.K[0, 0],
                (px[:, 1] - self.K[1, 2]) / self.K[1, 1],
                np.ones(len(px)),
            ],
            axis=1,
        )
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return d @ pose.rotation.T

    # ---- rendering --------------------------------------------------------------------------
    def render(
        self,
        client,
        pose: CameraPose,
        light_direction=(0.3, 0.2, 1.0),
        light_ambient: float = 0.6,
        segmentation: bool = True,
        ground: AnalyticGround | None = None,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """RGB uint8 (H, W, 3) and body-id segmentation int32 (H, W) (-1 = background/none).

        ``ground``: the world's :class:`~jitgym.sim.ground.AnalyticGround` when it was
        built without a ground mesh (``World.analytic_ground``); it is drawn into the frame
        where it is nearer than what TinyRenderer drew (:func:`draw_ground`).
        """
        cfg = self.config
        fwd = pose.rotation[:, 2]
        up = -pose.rotation[:, 1]
        view = pb.computeViewMatrix(
            cameraEyePosition=pose.position.tolist(),
            cameraTargetPosition=(pose.position + fwd).tolist(),
            cameraUpVector=up.tolist(),
        )
        flags = 0 if segmentation else pb.ER_NO_SEGMENTATION_MASK
        _, _, rgba, depth, seg = client.getCameraImage(
            cfg.width,
            cfg.height,
            view,
            self._proj,
            renderer=pb.ER_TINY_RENDERER,
            shadow=0,
            lightDirection=list(light_direction),
            lightAmbientCoeff=light_ambient,
            lightDiffuseCoeff=LIGHT_DIFFUSE,
            lightSpecularCoeff=LIGHT_SPECULAR,
            flags=flags,
        )
        image = np.asarray(rgba, dtype=np.uint8).reshape(cfg.height, cfg.width, 4)
        mask = (
            np.asarray(seg, dtype=np.int32).reshape(cfg.height, cfg.width) if segmentation else None
        )
        if ground is not None:
            if not (image.flags.writeable and image.flags.c_contiguous):
                image = image.copy()
            if mask is not None and not mask.flags.writeable:
                mask = mask.copy()
            draw_ground(
                ground,
                image,
                mask,
                self.linear_depth(depth),
                pose.position,
                pose.rotation,
                self.ray_x,
                self.ray_y,
                cfg.far_m,
                shading_table(tuple(float(x) for x in light_direction), float(light_ambient)),
            )
        return np.ascontiguousarray(image[:, :, :3]), mask

    def linear_depth(self, depth_buffer) -> np.ndarray:
        """Optical depth (m) (H, W) from PyBullet's depth buffer (the far plane where empty)."""
        cfg = self.config
        d = np.asarray(depth_buffer, dtype=np.float64).reshape(cfg.height, cfg.width)
        n, f = cfg.near_m, cfg.far_m
        return f * n / (f - (f - n) * d)

    # ---- ground truth -----------------------------------------------------------------------
    def silhouette(self, person: Person, pose: CameraPose) -> tuple[np.ndarray | None, int]:
        """Analytic unoccluded silhouette of ``person``: bbox (x, y, w, h) and pixel count.

        Box parts are filled as the convex hull of their projected corners, the head as a disc.
        The raster covers the silhouette's own extent, so parts outside the image count too.
        """
        parts = person.parts()
        hc, hr = person.head()
        corners = [p.center + (_UNIT_CORNERS * p.half_extents) @ p.rotation.T for p in parts]
        # One projection of every corner and the head centre: row for row the same numbers as
        # one call per part (the same truth to the bit on 720 env frames).
        uv, z = self.project(np.vstack(corners + [hc[None]]), pose)
        if np.any(z <= self.config.near_m):
            return None, 0
        n = len(_UNIT_CORNERS)
        polys = [uv[n * k : n * (k + 1)] for k in range(len(parts))]
        uvh, zh = uv[-1:], z[-1:]
        rad = self.K[0, 0] * hr / zh[0]
        allpts = np.vstack(polys + [uvh + [[-rad, -rad]], uvh + [[rad, rad]]])
        x0, y0 = np.floor(allpts.min(axis=0)).astype(int)
        x1, y1 = np.ceil(allpts.max(axis=0)).astype(int)
        w, h = x1 - x0 + 1, y1 - y0 + 1
        if w * h > 4_000_000 or w <= 0 or h <= 0:
            return None, 0
        # Rasterise 4× supersampled; a pixel belongs to the silhouette when at least half of it
        # is covered, which matches the renderer's pixel-centre rule to within sampling noise.
        # Silhouettes over 128² pixels (a person at the lens, mostly outside the image) are
        # sampled more coarsely, down to once per pixel, to keep the raster near 2^18 samples:
        # their boundary pixels are a small share of their area.
        ss = int(np.clip(np.sqrt(_SILHOUETTE_SAMPLES / (w * h)), 1, 4))
        canvas = np.zeros((h * ss, w * ss), dtype=np.uint8)
        shift = 2
        scale = ss << shift
        for uv in polys:
            hull = cv2.convexHull(((uv - [x0, y0]) * scale).round().astype(np.int32))
            cv2.fillConvexPoly(canvas, hull, 1, lineType=cv2.LINE_8, shift=shift)
        c = ((uvh[0] - [x0, y0]) * scale).round().astype(int)
        cv2.circle(
            canvas, (int(c[0]), int(c[1])), int(round(rad * scale)), 1, -1, cv2.LINE_8, shift
        )
        covered = canvas.reshape(h, ss, w, ss).sum(axis=(1, 3), dtype=np.uint16)
        ys, xs = np.nonzero(2 * covered >= ss * ss)
        if len(xs) == 0:
            return None, 0
        box = np.array(
            [x0 + xs.min(), y0 + ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1],
            dtype=np.float32,
        )
        return box, int(len(xs))

    def parts_box(self, person: Person, pose: CameraPose) -> np.ndarray | None:
        """Fast silhouette bbox: extent of the projected part corners and the head disc.

        Slightly larger than :meth:`silhouette`'s box (hull corners, no rasterising); used where
        no image is rendered. None if any part is behind the camera.
        """
        corners = [
            part.center + (_UNIT_CORNERS * part.half_extents) @ part.rotation.T
            for part in person.parts()
        ]
        uv, z = self.project(np.vstack(corners), pose)
        hc, hr = person.head()
        uvh, zh = self.project(hc[None], pose)
        if np.any(z <= self.config.near_m) or zh[0] <= self.config.near_m:
            return None
        rad = self.K[0, 0] * hr / zh[0]
        lo = np.minimum(uv.min(axis=0), uvh[0] - rad)
        hi = np.maximum(uv.max(axis=0), uvh[0] + rad)
        return np.array([lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]], dtype=np.float32)

    def box3d(self, person: Person, pose: CameraPose) -> np.ndarray | None:
        return self._box3d_and_depth(person, pose)[0]

    def _box3d_and_depth(self, person: Person, pose: CameraPose) -> tuple[np.ndarray | None, float]:
        """:meth:`box3d` and the optical depth of the point 1 m above the person's feet, from one
        projection (row for row the numbers of two)."""
        above = person.position[None] + [[0, 0, 1.0]]
        uv, z = self.project(np.vstack((person.box3d_corners(), above)), pose)
        depth = float(z[-1])
        uv, z = uv[:-1], z[:-1]
        if np.any(z <= self.config.near_m):
            return None, depth
        lo, hi = uv.min(axis=0), uv.max(axis=0)
        return np.array([lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]], dtype=np.float32), depth

    def in_view(self, person: Person, pose: CameraPose) -> bool:
        """Cheap test: does the person's 3-D box overlap the image (all corners in front)?"""
        return self._overlaps_image(self.box3d(person, pose))

    def _overlaps_image(self, b: np.ndarray | None) -> bool:
        """Whether a :meth:`box3d` box (None: behind the camera) overlaps the image."""
        if b is None:
            return False
        cfg = self.config
        return b[0] < cfg.width and b[1] < cfg.height and b[0] + b[2] > 0 and b[1] + b[3] > 0

    def ground_truth(
        self, people: list[Person], pose: CameraPose, seg: np.ndarray
    ) -> list[PersonGroundTruth]:
        """Per-person truth from a rendered segmentation mask ``seg`` (H, W) of body ids."""
        out = []
        ids = np.array([p.body_id for p in people])
        # One pass over the mask: bbox and count per body id present.
        flat = seg.ravel()
        present = np.isin(flat, ids)
        idx = np.nonzero(present)[0]
        vals = flat[idx]
        rows, cols = np.divmod(idx, seg.shape[1])
        for person in people:
            sel = vals == person.body_id
            n_vis = int(sel.sum())
            box3d, depth = self._box3d_and_depth(person, pose)
            full, n_full = (
                self.silhouette(person, pose) if self._overlaps_image(box3d) else (None, 0)
            )
            vis_box = None
            if n_vis:
                r, c = rows[sel], cols[sel]
                vis_box = np.array(
                    [c.min(), r.min(), c.max() - c.min() + 1, r.max() - r.min() + 1],
                    dtype=np.float32,
                )
            visibility = min(1.0, n_vis / n_full) if n_full else 0.0
            out.append(
                PersonGroundTruth(
                    person.body_id,
                    person.role,
                    vis_box,
                    full,
                    box3d,
                    visibility,
                    depth,
                )
            )
        return out

    def geometric_ground_truth(
        self, client, people: list[Person], pose: CameraPose
    ) -> list[PersonGroundTruth]:
        """Truth without rendering: silhouette box, and visibility from ray tests.

        Visibility is the fraction of the person's sample points that are inside the image and
        whose ray from the lens reaches the person first. ``full_box`` is :meth:`parts_box` and
        the visible box is it clipped to the image when any sample point is visible. One
        ``rayTestBatch`` per frame.
        """
        cfg = self.config
        samples, owners = [np.zeros((0, 3))], [np.zeros(0, dtype=int)]
        box3d = [self.box3d(p, pose) for p in people]
        for k, person in enumerate(people):
            b = box3d[k]
            if (
                b is None
                or b[0] >= cfg.width
                or b[1] >= cfg.height
                or b[0] + b[2] <= 0
                or (b[1] + b[3] <= 0)
            ):
                continue  # outside the view: no sample can be visible
            pts = person.sample_points()
            samples.append(pts)
            owners.append(np.full(len(pts), k))
        pts = np.vstack(samples)
        owner = np.concatenate(owners)
        uv, z = self.project(pts, pose)
        inside = (
            (z > cfg.near_m)
            & (uv[:, 0] >= 0)
            & (uv[:, 0] < cfg.width)
            & (uv[:, 1] >= 0)
            & (uv[:, 1] < cfg.height)
        )
        seen = np.zeros(len(pts), dtype=bool)
        if inside.any():
            sel = np.nonzero(inside)[0]
            # Sample points lie inside the parts; run each ray 5 cm past its point so it surely
            # reaches the person's surface unless something nearer blocks it.
            d = pts[sel] - pose.position
            dist = np.linalg.norm(d, axis=1, keepdims=True)
            to = pose.position + d * (1.0 + 0.05 / dist)
            hits = client.rayTestBatch([pose.position.tolist()] * len(sel), to.tolist())
            ids = np.array([people[owner[i]].body_id for i in sel])
            seen[sel] = np.array([h[0] for h in hits]) == ids
        out = []
        for k, person in enumerate(people):
            m = owner == k
            vis = float(seen[m].mean()) if m.any() else 0.0
            full = self.parts_box(person, pose) if vis > 0 else None
            vis_box = None
            if vis > 0 and full is not None:
                vis_box = clip_box(full, cfg.width, cfg.height)
            depth = float(self.project(person.position[None] + [[0, 0, 1.0]], pose)[1][0])
            out.append(
                PersonGroundTruth(person.body_id, person.role, vis_box, full, box3d[k], vis, depth)
            )
        return out

    # ---- shake ------------------------------------------------------------------------------
    def shake(self, pose: CameraPose) -> Shake:
        """Rotation since the previous call (deg) and the image motion it implies (px).

        The displacement is the mean over the image centre and four inset corners of how far a
        point at infinity moves under the pure rotation (homography ``K R K⁻¹``).
        """
        prev, self._prev_rotation = self._prev_rotation, pose.rotation
        if prev is None:
            return Shake(0.0, 0.0)
        angle = math.degrees(rotation_angle_between(prev, pose.rotation))
        cfg = self.config
        w, h = cfg.width, cfg.height
        px = np.array(
            [
                [w / 2, h / 2],
                [w / 4, h / 4],
                [3 * w / 4, h / 4],
                [w / 4, 3 * h / 4],
                [3 * w / 4, 3 * h / 4],
            ]
        )
        rays_prev = np.linalg.solve(self.K, np.hstack([px, np.ones((5, 1))]).T)  # optical, prev
        rays_now = pose.rotation.T @ prev @ rays_prev
        with np.errstate(divide="ignore", invalid="ignore"):
            proj = self.K @ rays_now
            uv = (proj[:2] / proj[2]).T
        disp = np.linalg.norm(uv - px, axis=1)
        disp = float(np.mean(disp[np.isfinite(disp)])) if np.isfinite(disp).any() else float("inf")
        return Shake(angle, disp)

    def reset_shake(self) -> None:
        self._prev_rotation = None


def clip_box(box: np.ndarray, width: int, height: int) -> np.ndarray | None:
    """Clip an ``(x, y, w, h)`` box to the image; None if nothing is left."""
    x0, y0 = max(box[0], 0.0), max(box[1], 0.0)
    x1, y1 = min(box[0] + box[2], float(width)), min(box[1] + box[3], float(height))
    if x1 <= x0 or y1 <= y0:
        return None
    return np.array([x0, y0, x1 - x0, y1 - y0], dtype=np.float32)


# ---- the ray-cast ground ---------------------------------------------------------------------
# TinyRenderer's cost follows the pixels it fills, and from a drone the ground fills most of the
# image: most of the time a frame takes (docs/simulator.md, Speed). The ground is a plane with
# one normal, and the camera renders it without shadows, so TinyRenderer shades every ground
# pixel alike: the colour of the texel its interpolated texture coordinate falls in, scaled by
# one light intensity and truncated, channel by channel.
# draw_ground draws the same pixels by ray casting:
#
# - which texel: AnalyticGround.hits / texels_at (jitgym.sim.ground), the texture stored bottom
#   row first, as TinyRenderer stores it;
# - which colour: a table per channel from texel value to pixel value, measured by rendering a
#   ramp texture with TinyRenderer itself under the same light (shading_table), so it is the
#   renderer's own arithmetic;
# - where: where the ground is nearer than what TinyRenderer drew of the rest of the scene (its
#   depth buffer), nearer than the far plane and inside the mesh's extent.
#
# It differs from the rasterised ground only where float rounding puts a ray on the other side
# of a texel's edge (tests/sensors/test_ground.py: at least 99.9 % of a frame's pixels and
# 99.99 % of its segmentation the same, on flown frames of every ground texture).

_RAMP_BLOCK = 8  # texels per ramp step: 16 × 16 steps of 8 × 8 texels in a 128 × 128 texture
# Per ground: the last light table it was drawn under and its texture as RGBA words under it.
_SHADED: weakref.WeakKeyDictionary[AnalyticGround, tuple[np.ndarray, np.ndarray]] = (
    weakref.WeakKeyDictionary()
)


def draw_ground(
    ground: AnalyticGround,
    rgba: np.ndarray,
    seg: np.ndarray | None,
    depth_m: np.ndarray,
    position: np.ndarray,
    rotation: np.ndarray,
    ray_x: np.ndarray,
    ray_y: np.ndarray,
    far_m: float,
    table: np.ndarray,
) -> None:
    """Fill ``ground`` into ``rgba`` (H, W, 4) uint8, C-contiguous, and ``seg`` (H, W).

    ``depth_m`` (H, W): the optical depth of what the frame already shows (the far plane
    where it shows nothing); ``table`` (3, 256): :func:`shading_table` of the frame's light;
    the rest as in :meth:`~jitgym.sim.ground.AnalyticGround.hits`. Pixels are written as whole
    RGBA words (alpha 255, as TinyRenderer leaves it), about ten times faster than three bytes
    at a time.
    """
    mask, t, x, y = ground.hits(position, rotation, ray_x, ray_y)
    with np.errstate(invalid="ignore"):
        mask &= (t <= far_m) & (t < depth_m)
    idx = np.flatnonzero(mask)
    texel = ground.texels_at(x.reshape(-1).take(idx), y.reshape(-1).take(idx))
    rgba.view(np.uint32).reshape(-1)[idx] = _shaded(ground, table)[texel]
    if seg is not None:
        seg.reshape(-1)[idx] = ground.body_id


def _shaded(ground: AnalyticGround, table: np.ndarray) -> np.ndarray:
    """(texels,) uint32: ``ground``'s texture under ``table``'s light as RGBA words (alpha 255),
    kept for the last table."""
    cached = _SHADED.get(ground)
    if cached is None or cached[0] is not table:
        flat = ground.texels.reshape(-1, 3)
        words = np.full((len(flat), 4), 255, dtype=np.uint8)
        for c in range(3):
            words[:, c] = table[c][flat[:, c]]
        cached = (table, words.view(np.uint32).reshape(-1))
        _SHADED[ground] = cached
    return cached[1]


class _ShadingProbe:
    """A private DIRECT client with the ground mesh under a ramp texture, seen straight down by
    a :class:`Camera` (so it is rendered by the env camera's own call)."""

    def __init__(self) -> None:
        from jitgym.sim.bullet import direct_client

        self.client = c = direct_client()
        steps = np.arange(256, dtype=np.uint8).reshape(16, 16)
        ramp = np.kron(steps, np.ones((_RAMP_BLOCK, _RAMP_BLOCK), dtype=np.uint8))
        with tempfile.TemporaryDirectory() as tmp:
            path = str(Path(tmp) / "ramp.png")
            cv2.imwrite(path, ramp)
            vis = c.createVisualShape(pb.GEOM_MESH, fileName=asset_path("ground.obj"))
            body = c.createMultiBody(0, -1, vis, [0, 0, 0])
            tex = c.loadTexture(path)
            c.changeVisualShape(body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1])
            self.ground = AnalyticGround(path, body)
        # Straight down at the middle of one texture tile, the whole tile in view.
        self.camera = Camera(
            CameraConfig(
                width=128,
                height=128,
                hfov_deg=90.0,
                pitch_down_deg=90.0,
                mount_offset_m=(0.0, 0.0, 0.0),
                far_m=10.0,
            )
        )
        middle = GROUND_TILE_M / 2
        self.pose = self.camera.pose(np.array([middle, middle, 0.55 * GROUND_TILE_M]), np.eye(3))

    def table(self, light_direction, ambient) -> np.ndarray:
        img, _ = self.camera.render(
            self.client, self.pose, light_direction, ambient, segmentation=False
        )
        cam, pose = self.camera, self.pose
        mask, _, x, y = self.ground.hits(pose.position, pose.rotation, cam.ray_x, cam.ray_y)
        h, w = mask.shape
        grid = np.full((h, w), -1, dtype=np.int64)
        grid[mask] = self.ground.texels.reshape(-1, 3)[self.ground.texels_at(x[mask], y[mask]), 0]
        # Pixels well inside one ramp step: all 8 neighbours show the same value.
        core = grid[1:-1, 1:-1]
        same = core >= 0
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                same &= grid[1 + dy : h - 1 + dy, 1 + dx : w - 1 + dx] == core
        values = core[same]
        shown = img[1:-1, 1:-1][same]
        table = np.zeros((3, 256), dtype=np.uint8)
        for ch in range(3):
            lo = np.full(256, 256)
            hi = np.full(256, -1)
            np.minimum.at(lo, values, shown[:, ch])
            np.maximum.at(hi, values, shown[:, ch])
            if np.any(lo != hi):
                bad = np.flatnonzero(lo != hi)[:5].tolist()
                raise RuntimeError(
                    "TinyRenderer shaded one texel value in more than one way (values "
                    f"{bad}); the ground cannot be drawn analytically with this renderer"
                )
            table[ch] = lo
        return table


@lru_cache(maxsize=1)
def _probe() -> _ShadingProbe:
    return _ShadingProbe()


@lru_cache(maxsize=64)
def shading_table(light_direction: tuple[float, float, float], ambient: float) -> np.ndarray:
    """(3, 256) uint8: TinyRenderer's ground pixel value per texel value, channel by channel.

    Measured by rendering a 256-step grey ramp on the ground mesh under this light with the
    camera's own render call (one 128×128 frame in a private client, cached per light).
    """
    table = _probe().table(light_direction, ambient)
    table.setflags(write=False)
    return table
