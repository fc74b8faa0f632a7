"""Target lock: which track the follow policy sees, and how it is re-acquired.

Designation: at reset the operator designates the target. The env passes the target's true box
for the first ``designation_frames`` frames only; the track overlapping it most (IoU ≥ 0.3) is
locked. After that, no ground truth is used.

While locked, the locked id is followed. The lock is dropped when the id disappears, or when the
fusion rejected the locked box's measurement ``max_rejections`` times in a row (the id now
belongs to something that is not where the target can be, e.g. after an identity swap).

Re-acquisition rule (while lost): if the previously locked id comes back (the tracker bridged a
miss), it is locked again at once. Otherwise a candidate is a track born after the lock was lost
(a re-detected target gets a new id) whose box centre lies within ``image_gate_px`` (or 1.5 box
widths, whichever is larger) of the Kalman filter's predicted pixel and that has a 3-D
measurement passing the filter's Mahalanobis gate. The candidate with the smallest Mahalanobis
distance is locked. With no initialised filter there is no re-acquisition.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jitgym.perception.fusion import TargetFusion
from jitgym.types import CameraPose, Track, box_iou


@dataclass(frozen=True)
class LockConfig:
    designation_frames: int = 5
    designation_iou: float = 0.3
    image_gate_px: float = 25.0
    max_rejections: int = 5

    def __post_init__(self) -> None:
        if self.designation_frames < 1:
            raise ValueError(f"designation_frames must be >= 1, got {self.designation_frames!r}")


class TargetLock:
    def __init__(self, config: LockConfig | None = None) -> None:
        self.config = config or LockConfig()
        self.reset()

    def reset(self) -> None:
        self.locked_id: int | None = None
        self.frame = 0
        self.seen_ids: set[int] = set()
        self.ids_at_loss: set[int] = set()
        self.last_locked_id: int | None = None
        self.rejections = 0
        self.frames_since_seen = 0
        self.lock_age = 0
        self.n_reacquisitions = 0
        self.ever_locked = False

    def select(
        self,
        tracks: list[Track],
        fusion: TargetFusion,
        pose: CameraPose,
        lidar_points: np.ndarray,
        designation_box: np.ndarray | None = None,
    ) -> Track | None:
        """Return the locked track for this frame (None when lost)."""
        cfg = self.config
        self.frame += 1
        by_id = {t.id: t for t in tracks}
        locked = None
        if self.locked_id is None and not self.ever_locked and designation_box is not None:
            if self.frame <= cfg.designation_frames and tracks:
                best = max(tracks, key=lambda t: box_iou(t.box_xywh_px, designation_box))
                if box_iou(best.box_xywh_px, designation_box) >= cfg.designation_iou:
                    self._lock(best.id)
        if self.locked_id is not None:
            locked = by_id.get(self.locked_id)
            if locked is None:
                self._lose()
        elif self.ever_locked:
            locked = self._reacquire(tracks, fusion, pose, lidar_points)
        self.seen_ids.update(by_id)
        if locked is None:
            self.frames_since_seen += 1
        else:
            self.frames_since_seen = 0
            self.lock_age += 1
        return locked

    def report_measurement(self, applied: bool) -> None:
        """Tell the lock whether the fusion accepted the locked box's measurement."""
        if self.locked_id is None:
            return
        self.rejections = 0 if applied else self.rejections + 1
        if self.rejections >= self.config.max_rejections:
            self._lose()
            self.last_locked_id = None  # do not come back to an id the fusion kept rejecting

    def _lock(self, track_id: int) -> None:
        self.locked_id = self.last_locked_id = track_id
        self.rejections = 0
        self.lock_age = 0
        self.ever_locked = True

    def _lose(self) -> None:
        self.locked_id = None
        self.ids_at_loss = set(self.seen_ids)

    def _reacquire(self, tracks, fusion, pose, lidar_points) -> Track | None:
        cfg = self.config
        for t in tracks:
            if t.id == self.last_locked_id:
                self._lock(t.id)
                return t
        pred = fusion.predicted_pixel(pose)
        if pred is None:
            return None
        best, best_d2 = None, np.inf
        for t in tracks:
            if t.id in self.ids_at_loss:
                continue
            x, y, w, h = t.box_xywh_px
            centre = np.array([x + w / 2, y + h / 2])
            if np.linalg.norm(centre - pred) > max(cfg.image_gate_px, 1.5 * w):
                continue
            for m in fusion.measurements_for_box(t.box_xywh_px, pose, lidar_points):
                d2 = fusion.mahalanobis2(m)
                if d2 <= fusion.config.gate_chi2 and d2 < best_d2:
                    best, best_d2 = t, d2
        if best is not None:
            self._lock(best.id)
            self.n_reacquisitions += 1
        return best
