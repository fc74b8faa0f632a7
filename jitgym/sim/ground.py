"""The ground the world is built with when the camera ray-casts it instead of TinyRenderer.

The ground is a plane with one normal (z = 0), a 120 m square mesh (``assets/ground.obj``) whose
texture repeats every 4 m. :class:`AnalyticGround` holds what a ray caster needs of it: the
texture as TinyRenderer stores it (bottom row first) and the body id segmentation gives it, where
a pixel's ray meets the plane and which texel it meets there. The camera draws it
(:func:`jitgym.sensors.camera.draw_ground`); :class:`~jitgym.sim.world.World` builds it.
"""

from __future__ import annotations

import cv2
import numpy as np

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


def _texture_rgb(path: str) -> np.ndarray:
    img = cv2.imread(path, cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(f"cannot read ground texture {path!r}")
    return np.ascontiguousarray(img[:, :, ::-1])


class AnalyticGround:
    """The ground plane of one world: its texture, its segmentation id and where rays meet it.

    The camera draws it into a TinyRenderer frame of the scene rendered without it
    (:func:`jitgym.sensors.camera.draw_ground`).
    """

    def __init__(self, texture_path: str, body_id: int) -> None:
        rgb = _texture_rgb(texture_path)
        # TinyRenderer flips textures vertically when it loads them; row 0 is the image's last.
        self.texels = np.ascontiguousarray(rgb[::-1])
        self.body_id = int(body_id)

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
