"""Target fusion: tracker box ↔ LiDAR cluster ↔ constant-velocity Kalman filter (filterpy).

Per step, for the locked box:

1. project the LiDAR points (world ENU) into the image with the camera pose from odometry; keep
   those inside the box (shrunk by ``box_shrink`` on each side) and above ``ground_z_m`` (ground
   removal: the world frame of the odometry knows where the ground is);
2. cluster them by range along the viewing ray (a new cluster where sorted ranges jump by more
   than ``cluster_gap_m``) and keep clusters of at least ``min_cluster_points`` points;
3. take the cluster nearest the filter's prediction (Mahalanobis distance); before the filter is
   initialised, the nearest cluster to the camera with the most points;
4. the measurement is the cluster centroid moved ``surface_offset_m`` further along the ray
   (LiDAR sees the near surface of a person, the filter tracks the body's centre);
5. with no LiDAR cluster, fall back to range from box height (assumed person height
   ``person_height_m``) with larger noise (``box_range_rel_std`` of the range);
6. gate: reject a measurement whose squared Mahalanobis distance exceeds ``gate_chi2`` (χ², 3
   dof, 99.9 %) or that implies a speed above ``max_speed_mps``; then coast on the prediction;
7. reset the filter after ``coast_timeout_s`` without an accepted measurement.

State ``x = [px, py, pz, vx, vy, vz]`` (world ENU, m and m/s); the process noise is white
acceleration with σ = ``accel_std_xy`` / ``accel_std_z`` (m/s²).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from jitgym.sensors.camera import Camera, CameraPose


@dataclass(frozen=True)
class FusionConfig:
    accel_std_xy: float = 1.5  # m/s², a walking person
    accel_std_z: float = 0.4
    lidar_pos_std_m: float = 0.1
    box_range_rel_std: float = 0.15
    box_pixel_std: float = 2.0
    person_height_m: float = 1.75
    surface_offset_m: float = 0.1
    box_shrink: float = 0.15
    ground_z_m: float = 0.15
    cluster_gap_m: float = 0.4
    min_cluster_points: int = 3
    gate_chi2: float = 16.27
    max_speed_mps: float = 4.0
    coast_timeout_s: float = 4.0  # Elastic-Tracker resets after 3 s; a 3 s occlusion must survive
    init_vel_std_mps: float = 1.5

    def __post_init__(self) -> None:
        for name in (
            "accel_std_xy",
            "accel_std_z",
            "lidar_pos_std_m",
            "box_range_rel_std",
            "person_height_m",
            "gate_chi2",
            "max_speed_mps",
            "coast_timeout_s",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0 <= self.box_shrink < 0.5:
            raise ValueError(f"box_shrink must be in [0, 0.5), got {self.box_shrink!r}")


@dataclass(frozen=True)
class Measurement:
    position: np.ndarray  # (3,) world
    covariance: np.ndarray  # (3, 3)
    source: str  # "lidar" | "box"
    n_points: int


@dataclass(frozen=True)
class TargetEstimate:
    """The fused target state; ``position`` / ``velocity`` world ENU, ``covariance`` (6, 6)."""

    initialized: bool
    position: np.ndarray
    velocity: np.ndarray
    covariance: np.ndarray
    time_since_update_s: float
    last_source: str


def lidar_points_in_box(
    camera: Camera,
    pose: CameraPose,
    points: np.ndarray,
    box_xywh: np.ndarray,
    shrink: float,
    ground_z: float,
) -> tuple[np.ndarray, np.ndarray]:
    """LiDAR points (N, 3) that project inside the (shrunk) box: (M, 3) points and (M,) ranges."""
    if len(points) == 0:
        return np.zeros((0, 3)), np.zeros(0)
    pts = points[points[:, 2] > ground_z]
    if len(pts) == 0:
        return np.zeros((0, 3)), np.zeros(0)
    uv, z = camera.project(pts, pose)
    x, y, w, h = box_xywh
    inside = (
        (z > 0.1)
        & (uv[:, 0] >= x + shrink * w)
        & (uv[:, 0] <= x + (1 - shrink) * w)
        & (uv[:, 1] >= y + shrink * h)
        & (uv[:, 1] <= y + (1 - shrink) * h)
    )
    sel = pts[inside]
    return sel, np.linalg.norm(sel - pose.position, axis=1)


def range_clusters(ranges: np.ndarray, gap: float, min_points: int) -> list[np.ndarray]:
    """Indices of clusters along the ray: split sorted ranges where they jump by > ``gap``."""
    if len(ranges) == 0:
        return []
    order = np.argsort(ranges)
    breaks = np.nonzero(np.diff(ranges[order]) > gap)[0] + 1
    return [c for c in np.split(order, breaks) if len(c) >= min_points]


class TargetFusion:
    def __init__(self, camera: Camera, config: FusionConfig | None = None) -> None:
        self.camera = camera
        self.config = config or FusionConfig()
        self.kf = KalmanFilter(dim_x=6, dim_z=3)
        self.kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
        self.reset()

    def reset(self) -> None:
        self.initialized = False
        self.time_since_update = 0.0
        self.last_source = "none"
        self.kf.x = np.zeros(6)
        self.kf.P = np.eye(6) * 100.0

    # ---- filter steps -----------------------------------------------------------------------
    def predict(self, dt: float) -> None:
        self.time_since_update += dt
        if not self.initialized:
            return
        if self.time_since_update > self.config.coast_timeout_s:
            self.reset()
            return
        cfg = self.config
        kf = self.kf
        kf.F = np.eye(6)
        kf.F[:3, 3:] = np.eye(3) * dt
        q = np.zeros((6, 6))
        for axis, std in enumerate((cfg.accel_std_xy, cfg.accel_std_xy, cfg.accel_std_z)):
            qa = Q_discrete_white_noise(dim=2, dt=dt, var=std**2)
            idx = [axis, axis + 3]
            q[np.ix_(idx, idx)] = qa
        kf.Q = q
        # x = F x;  P = F P Fᵀ + Q
        kf.predict()

    def mahalanobis2(self, m: Measurement) -> float:
        """Squared Mahalanobis distance of a measurement to the prediction (inf if no filter)."""
        if not self.initialized:
            return float("inf")
        kf = self.kf
        y = m.position - kf.x[:3]
        s = kf.P[:3, :3] + m.covariance  # S = H P Hᵀ + R
        return float(y @ np.linalg.solve(s, y))

    def accepts(self, m: Measurement) -> bool:
        if not self.initialized:
            return True
        cfg = self.config
        if self.mahalanobis2(m) > cfg.gate_chi2:
            return False
        # A jump from the prediction is motion the filter cannot explain; more than max_speed
        # over the time since the last update is not a walking person (0.5 m covers noise).
        jump = float(np.linalg.norm(m.position[:2] - self.kf.x[:2]))
        return jump <= max(0.5, cfg.max_speed_mps * self.time_since_update)

    def update(self, m: Measurement) -> bool:
        """Apply ``m`` if it passes the gate; returns whether it was applied."""
        kf = self.kf
        if not self.initialized:
            kf.x = np.concatenate([m.position, np.zeros(3)])
            kf.P = np.zeros((6, 6))
            kf.P[:3, :3] = m.covariance
            kf.P[3:, 3:] = np.eye(3) * self.config.init_vel_std_mps**2
            kf.P[5, 5] = 0.3**2
            self.initialized = True
        else:
            if not self.accepts(m):
                return False
            kf.R = m.covariance
            # K = P Hᵀ (H P Hᵀ + R)⁻¹;  x = x + K (z − H x);  P = (I − K H) P
            kf.update(m.position)
        self.time_since_update = 0.0
        self.last_source = m.source
        return True

    # ---- measurements -----------------------------------------------------------------------
    def measurements_for_box(
        self, box_xywh: np.ndarray, pose: CameraPose, lidar_points: np.ndarray
    ) -> list[Measurement]:
        """Candidate 3-D measurements for a box: one per LiDAR cluster, or the box-range one."""
        cfg = self.config
        pts, ranges = lidar_points_in_box(
            self.camera, pose, lidar_points, box_xywh, cfg.box_shrink, cfg.ground_z_m
        )
        out = []
        r_lidar = np.eye(3) * cfg.lidar_pos_std_m**2
        for idx in range_clusters(ranges, cfg.cluster_gap_m, cfg.min_cluster_points):
            c = pts[idx].mean(axis=0)
            ray = c - pose.position
            ray /= np.linalg.norm(ray)
            out.append(Measurement(c + cfg.surface_offset_m * ray, r_lidar, "lidar", len(idx)))
        if not out:
            m = self.box_range_measurement(box_xywh, pose)
            if m is not None:
                out.append(m)
        return out

    def box_range_measurement(self, box_xywh: np.ndarray, pose: CameraPose) -> Measurement | None:
        """Range from box height: depth = f · H / h_px along the ray through the box centre."""
        cfg = self.config
        x, y, w, h = (float(v) for v in box_xywh)
        if h < 2.0:
            return None
        k = self.camera.K
        depth = k[1, 1] * cfg.person_height_m / h
        ray_c = np.array([(x + w / 2 - k[0, 2]) / k[0, 0], (y + h / 2 - k[1, 2]) / k[1, 1], 1.0])
        p_world = pose.position + pose.rotation @ (ray_c * depth)
        lat = depth * cfg.box_pixel_std / k[0, 0]
        cov_c = np.diag([lat**2, lat**2, (cfg.box_range_rel_std * depth) ** 2])
        return Measurement(p_world, pose.rotation @ cov_c @ pose.rotation.T, "box", 0)

    def choose(self, candidates: list[Measurement], pose: CameraPose) -> Measurement | None:
        """The candidate to use: nearest the prediction, or the nearest big cluster at start."""
        if not candidates:
            return None
        if self.initialized:
            return min(candidates, key=self.mahalanobis2)
        dist = [np.linalg.norm(c.position - pose.position) for c in candidates]
        best = min(range(len(candidates)), key=lambda i: dist[i] - 0.05 * candidates[i].n_points)
        return candidates[best]

    def step(
        self, dt: float, box_xywh: np.ndarray | None, pose: CameraPose, lidar_points: np.ndarray
    ) -> tuple[TargetEstimate, bool]:
        """Predict by ``dt``, then fuse the locked box (if any). Returns (estimate, applied)."""
        self.predict(dt)
        applied = False
        if box_xywh is not None:
            m = self.choose(self.measurements_for_box(box_xywh, pose, lidar_points), pose)
            if m is not None:
                applied = self.update(m)
        return self.estimate(), applied

    def estimate(self) -> TargetEstimate:
        kf = self.kf
        return TargetEstimate(
            self.initialized,
            kf.x[:3].copy(),
            kf.x[3:].copy(),
            kf.P.copy(),
            self.time_since_update,
            self.last_source,
        )

    def predicted_pixel(self, pose: CameraPose) -> np.ndarray | None:
        """Where the filter expects the target's centre in the image (2,), if initialised."""
        if not self.initialized:
            return None
        uv, z = self.camera.project(self.kf.x[:3][None], pose)
        return uv[0] if z[0] > 0.1 else None
