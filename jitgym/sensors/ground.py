"""The textured ground drawn by casting one ray per pixel instead of by TinyRenderer.

TinyRenderer's cost follows the pixels it fills, and from a drone the ground fills most of the
image: most of the time a 256×144 frame takes (docs/simulator.md, Speed). The
ground is a plane with one normal, and the camera renders it without shadows, so TinyRenderer
shades every ground pixel alike: the colour of the texel its interpolated texture coordinate
falls in, scaled by one light intensity and truncated, channel by channel. This module draws the
same pixels by ray casting:

- **which texel:** the ray through the pixel's centre meets z = 0 at (x, y); the texture
  coordinate is ``((x + 60) / 4, (y + 60) / 4)`` as in ``assets/ground.obj`` (120 m square, the
  texture repeated every 4 m); the texel is ``(⌊frac(v)·h⌋, ⌊frac(u)·w⌋)`` of the texture stored
  bottom row first, as TinyRenderer stores it;
- **which colour:** a table per channel from texel value to pixel value, measured by rendering
  a ramp texture with TinyRenderer itself under the same light (:func:`shading_table`), so it is
  the renderer's own arithmetic;
- **where:** where the ground is nearer than what TinyRenderer drew of the rest of the scene
  (its depth buffer), nearer than the far plane and inside the mesh's extent.

It differs from the rasterised ground only where float rounding puts a ray on the other side of
a texel's edge (``tests/sensors/test_ground.py``: at least 99.9 % of a frame's pixels and
99.99 % of its segmentation the same, on flown frames of every ground texture).
"""

from __future__ import annotations

import tempfile
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import pybullet as pb

# The ground mesh (tools/make_ground_mesh.py): a square of this half-size centred on the origin,
# its texture coordinate (x + half) / tile. test_ground_mesh_matches_constants reads the file.
GROUND_HALF_EXTENT_M = 60.0
GROUND_TILE_M = 4.0
GROUND_MODES = ("mesh", "analytic")


def check_ground_mode(value: str, name: str = "ground") -> str:
    """``value`` if it is one of :data:`GROUND_MODES`; else ValueError naming ``name``."""
    if value not in GROUND_MODES:
        raise ValueError(f"{name} must be one of {GROUND_MODES}, got {value!r}")
    return value


_RAMP_BLOCK = 8  # texels per ramp step: 16 × 16 steps of 8 × 8 texels in a 128 × 128 texture


def _texture_rgb(path: str) -> np.ndarray:
    img = cv2.imread(path, cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(f"cannot read ground texture {path!r}")
    return np.ascontiguousarray(img[:, :, ::-1])


class AnalyticGround:
    """The ground plane of one world: its texture and its segmentation id.

    ``draw`` fills the ground into a TinyRenderer frame of the scene rendered without it.
    """

    def __init__(self, texture_path: str, body_id: int) -> None:
        rgb = _texture_rgb(texture_path)
        # TinyRenderer flips textures vertically when it loads them; row 0 is the image's last.
        self.texels = np.ascontiguousarray(rgb[::-1])
        self.body_id = int(body_id)
        self._shaded_for: np.ndarray | None = None
        self._shaded_words = np.zeros(0, dtype=np.uint32)

    def hits(
        self,
        position: np.ndarray,
        rotation: np.ndarray,
        ray_x: np.ndarray,
        ray_y: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Where the pixels' rays meet the ground: mask, optical depth and world x, y (H, W).

        ``position`` (3,) and ``rotation`` (3, 3) world←optical: the camera's pose; ``ray_x``
        (W,) and ``ray_y`` (H,): the pixel centres' normalised image coordinates, so the ray
        of pixel (row, col) is ``(ray_x[col], ray_y[row], 1)`` in the optical frame and its
        parameter at the plane is the optical depth. The mask keeps rays that go down and meet
        the ground inside the mesh's extent.
        """
        p = np.asarray(position, dtype=np.float64)
        r = np.asarray(rotation, dtype=np.float64)
        a, b = ray_x[None, :], ray_y[:, None]
        dz = r[2, 0] * a + r[2, 1] * b + r[2, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -p[2] / dz
            x = p[0] + t * (r[0, 0] * a + r[0, 1] * b + r[0, 2])
            y = p[1] + t * (r[1, 0] * a + r[1, 1] * b + r[1, 2])
            half = GROUND_HALF_EXTENT_M
            mask = (dz < 0.0) & (np.abs(x) <= half) & (np.abs(y) <= half)
        if p[2] <= 0.0:
            mask[:] = False
        return mask, t, x, y

    def texels_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Flat texel index (row · width + column) of ground points ``x``, ``y`` (m)."""
        h, w = self.texels.shape[:2]
        half = GROUND_HALF_EXTENT_M
        col = np.floor((x + half) * (w / GROUND_TILE_M)).astype(np.int64) % w
        row = np.floor((y + half) * (h / GROUND_TILE_M)).astype(np.int64) % h
        return row * w + col

    def draw(
        self,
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
        """Fill the ground into ``rgba`` (H, W, 4) uint8, C-contiguous, and ``seg`` (H, W).

        ``depth_m`` (H, W): the optical depth of what the frame already shows (the far plane
        where it shows nothing); ``table`` (3, 256): :func:`shading_table` of the frame's light;
        the rest as in :meth:`hits`. Pixels are written as whole RGBA words (alpha 255, as
        TinyRenderer leaves it), about ten times faster than three bytes at a time.
        """
        mask, t, x, y = self.hits(position, rotation, ray_x, ray_y)
        with np.errstate(invalid="ignore"):
            mask &= (t <= far_m) & (t < depth_m)
        idx = np.flatnonzero(mask)
        texel = self.texels_at(x.reshape(-1).take(idx), y.reshape(-1).take(idx))
        rgba.view(np.uint32).reshape(-1)[idx] = self._shaded(table)[texel]
        if seg is not None:
            seg.reshape(-1)[idx] = self.body_id

    def _shaded(self, table: np.ndarray) -> np.ndarray:
        """(texels,) uint32: the texture under ``table``'s light as RGBA words (alpha 255),
        kept for the last table."""
        if self._shaded_for is not table:
            flat = self.texels.reshape(-1, 3)
            words = np.full((len(flat), 4), 255, dtype=np.uint8)
            for c in range(3):
                words[:, c] = table[c][flat[:, c]]
            self._shaded_words = words.view(np.uint32).reshape(-1)
            self._shaded_for = table
        return self._shaded_words


class _ShadingProbe:
    """A private DIRECT client with the ground mesh under a ramp texture, seen straight down by
    a :class:`~jitgym.sensors.camera.Camera` (so it is rendered by the env camera's own call)."""

    def __init__(self) -> None:
        from pybullet_utils.bullet_client import BulletClient

        from jitgym.sensors.camera import Camera, CameraConfig
        from jitgym.sim.world import asset_path

        self.client = c = BulletClient(connection_mode=pb.DIRECT)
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
