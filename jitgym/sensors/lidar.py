"""A Livox MID-360-like LiDAR: 360° × 59° (−7° to +52° in the sensor), non-repetitive pattern.

The real sensor returns ≈20,000 points per 0.1 s frame; ``pattern_size`` directions (golden-angle
azimuth, R2-sequence elevation, uniform in solid angle over the band) stand for one such frame.
Casting all of them costs too much, so each scan casts

* ``rays_per_scan`` of them (scan ``k`` takes the next window of the pattern, so coverage fills
  in over successive scans as the MID-360's rosette does), and
* optionally every pattern direction inside a region of interest (a cone given by the caller,
  e.g. around the tracked target): there the scan is as dense as the real sensor's frame.

Rays go through PyBullet ``rayTestBatch`` in chunks of at most 16,383 (the call's limit is
16,384 with a known off-by-one there).

Returned points are in the world frame with the identity of the body each ray hit. Ranges get
Gaussian noise (``range_noise_std_m``, 2 cm like the MID-360); hits closer than the blind zone
(0.1 m) and misses are dropped. The drone's own collision body is parked below the ground
between collision queries (see :mod:`jitgym.sim.world`), so rays never hit it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MAX_RAYS_PER_BATCH = 16_383


@dataclass(frozen=True)
class LidarConfig:
    rays_per_scan: int = 2000
    pattern_size: int = 20_000
    elevation_range_deg: tuple[float, float] = (-7.0, 52.0)
    max_range_m: float = 40.0
    blind_zone_m: float = 0.1
    range_noise_std_m: float = 0.02
    # Mounted upside down under the frame (rotated 180° about body x), as follow drones with a
    # MID-360 usually are: the band then covers −52° to +7° in the body frame, which sees the
    # ground and a person below the drone. Set False for the top mount (−7° to +52°).
    inverted: bool = True
    mount_offset_m: tuple[float, float, float] = (0.0, 0.0, -0.12)  # body FLU
    num_threads: int = 2  # rayTestBatch threads (0 lets Bullet decide)

    def __post_init__(self) -> None:
        if not (isinstance(self.rays_per_scan, int) and 1 <= self.rays_per_scan <= 200_000):
            raise ValueError(
                f"rays_per_scan must be an int in [1, 200000], got {self.rays_per_scan!r}"
            )
        if self.pattern_size < self.rays_per_scan:
            raise ValueError(
                f"pattern_size ({self.pattern_size}) must be >= rays_per_scan "
                f"({self.rays_per_scan})"
            )
        lo, hi = self.elevation_range_deg
        if not -90.0 <= lo < hi <= 90.0:
            raise ValueError(
                f"elevation_range_deg must satisfy -90 <= lo < hi <= 90, got {(lo, hi)!r}"
            )
        if not 0 <= self.blind_zone_m < self.max_range_m:
            raise ValueError("need 0 <= blind_zone_m < max_range_m")
        if self.range_noise_std_m < 0:
            raise ValueError(f"range_noise_std_m must be >= 0, got {self.range_noise_std_m!r}")


@dataclass(frozen=True)
class LidarScan:
    """One scan. ``points`` (M, 3) float32 world ENU; ``body_ids`` (M,) int32; ``ranges`` (M,) m."""

    origin: np.ndarray
    points: np.ndarray
    body_ids: np.ndarray
    ranges: np.ndarray
    directions: np.ndarray  # (M, 3) unit, world


def scan_pattern(config: LidarConfig) -> np.ndarray:
    """(pattern_size, 3) unit directions in the body frame (sensor band, then the mount)."""
    n = config.pattern_size
    k = np.arange(n)
    golden = math.pi * (3.0 - math.sqrt(5.0))
    az = (k * golden) % (2 * math.pi)
    lo, hi = (math.radians(v) for v in config.elevation_range_deg)
    # R2 sequence second coordinate, mapped uniformly in sin(elevation) (equal solid angle).
    plastic = 1.32471795724474602596
    u = (0.5 + k / plastic**2) % 1.0
    el = np.arcsin(math.sin(lo) + u * (math.sin(hi) - math.sin(lo)))
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    if config.inverted:
        d = d * np.array([1.0, -1.0, -1.0])  # 180° about body x
    return d


class Lidar:
    def __init__(self, config: LidarConfig | None = None) -> None:
        self.config = config or LidarConfig()
        self.pattern = scan_pattern(self.config)
        self._scan_index = 0

    def reset(self) -> None:
        self._scan_index = 0

    def directions_for_next_scan(self) -> np.ndarray:
        cfg = self.config
        start = (self._scan_index * cfg.rays_per_scan) % cfg.pattern_size
        idx = (start + np.arange(cfg.rays_per_scan)) % cfg.pattern_size
        self._scan_index += 1
        return self.pattern[idx]

    def scan(
        self,
        client,
        position: np.ndarray,
        r_world_body: np.ndarray,
        rng: np.random.Generator,
        roi: tuple[np.ndarray, float] | None = None,
    ) -> LidarScan:
        """Cast one scan from a drone at ``position`` with body rotation ``r_world_body``.

        ``roi``: (unit direction (3,) world, half angle rad): also cast every pattern direction
        within that cone (the full-density part of the frame).
        """
        cfg = self.config
        mount = np.array(cfg.mount_offset_m)
        origin = np.asarray(position, dtype=np.float64) + r_world_body @ mount
        dirs = self.directions_for_next_scan() @ r_world_body.T
        if roi is not None:
            roi_dir, half_angle = roi
            local = r_world_body.T @ np.asarray(roi_dir, dtype=np.float64)
            dense = self.pattern[self.pattern @ local > np.cos(half_angle)]
            if len(dense):
                dirs = np.vstack([dirs, dense @ r_world_body.T])
        # Every ray runs to max range. (Ending down-pointing rays just below the ground was
        # measured: it made rayTestBatch over twice as slow, 4.1 ms against 1.8 ms.)
        length = np.full(len(dirs), cfg.max_range_m)
        to = origin + dirs * length[:, None]
        n = len(dirs)
        frm = [origin.tolist()] * min(n, MAX_RAYS_PER_BATCH)
        ids = np.empty(n, dtype=np.int32)
        frac = np.empty(n)
        for s in range(0, n, MAX_RAYS_PER_BATCH):
            e = min(s + MAX_RAYS_PER_BATCH, n)
            res = client.rayTestBatch(
                frm[: e - s],
                to[s:e].tolist(),
                numThreads=cfg.num_threads,
            )
            ids[s:e] = [r[0] for r in res]
            frac[s:e] = [r[2] for r in res]
        ranges = frac * length
        if cfg.range_noise_std_m > 0:
            ranges = ranges + rng.normal(0.0, cfg.range_noise_std_m, size=n)
        keep = (ids >= 0) & (ranges >= cfg.blind_zone_m) & (ranges <= cfg.max_range_m)
        d = dirs[keep]
        r = ranges[keep]
        pts = (origin + d * r[:, None]).astype(np.float32)
        return LidarScan(origin, pts, ids[keep], r.astype(np.float32), d.astype(np.float32))
