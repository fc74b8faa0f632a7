"""The follow task: reward terms, termination and success bookkeeping against ground truth.

It judges what the simulator and perception produced; it never steps anything.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from jitgym.envs.config import FollowConfig
from jitgym.sim.frames import wrap_angle
from jitgym.types import PersonGroundTruth, Track, box_iou

REWARD_TERMS = ("track", "altitude", "collision", "smoothness", "proximity")
"""The reward's terms, in ``info["reward_terms"]`` order (each times its ``RewardWeights``)."""


@dataclass(frozen=True)
class TruthStep:
    """Ground truth of one step (what a benchmark needs and a policy may not see)."""

    distance_m: float  # horizontal drone-target distance
    bearing_rad: float  # target direction minus drone heading, horizontal, CCW positive
    height_m: float  # drone altitude above ground
    target_in_view: bool
    target_box: np.ndarray | None
    locked_is_target: bool
    locked_on: str  # "target", "distractor", "bystander" or "none"
    target_track_id: int | None  # id of the track covering the target (IoU ≥ threshold)
    obstacle_distance_m: float = math.inf  # drone centre to the nearest obstacle's surface


def truth_step(
    cfg: FollowConfig,
    drone_pos: np.ndarray,
    drone_yaw: float,
    target_pos: np.ndarray,
    gts: list[PersonGroundTruth],
    tracks: list[Track],
    locked: Track | None,
    obstacle_distance_m: float = math.inf,
) -> TruthStep:
    d = target_pos[:2] - drone_pos[:2]
    dist = float(np.hypot(d[0], d[1]))
    bearing = float(wrap_angle(math.atan2(d[1], d[0]) - drone_yaw))
    tgt = next(g for g in gts if g.role == "target")
    in_view = tgt.visible_box is not None and tgt.visibility >= cfg.in_view_visibility
    locked_on = "none"
    if locked is not None:
        best, best_iou = "none", 0.0
        for g in gts:
            if g.visible_box is None:
                continue
            iou = box_iou(locked.box_xywh_px, g.visible_box)
            if iou > best_iou:
                best, best_iou = g.role, iou
        locked_on = best if best_iou >= cfg.correct_lock_iou else "none"
    target_track = None
    if tgt.visible_box is not None and tracks:
        ious = [box_iou(t.box_xywh_px, tgt.visible_box) for t in tracks]
        k = int(np.argmax(ious))
        if ious[k] >= cfg.correct_lock_iou:
            target_track = tracks[k].id
    return TruthStep(
        dist,
        bearing,
        float(drone_pos[2]),
        in_view,
        tgt.visible_box,
        locked_on == "target",
        locked_on,
        target_track,
        float(obstacle_distance_m),
    )


class FollowTask:
    """Reward and episode bookkeeping: :meth:`reset` at episode start, :meth:`step` per step."""

    def __init__(self, config: FollowConfig) -> None:
        self.config = config
        self.reset()

    def reset(self) -> None:
        self.lost_time = 0.0
        self.mislead_time = 0.0
        self.max_lost_time = 0.0
        self.max_mislead_time = 0.0
        self.collided = False
        self.id_switches = 0
        self._last_target_id: int | None = None
        self.steps = 0
        self.time_s = 0.0
        self.time_in_view_s = 0.0
        self.steps_in_view = 0
        self.steps_locked_correct = 0
        self.sum_distance_error = 0.0
        self.steps_in_band = 0
        self.ever_mislead = False
        self.ever_lost = False
        self.min_obstacle_distance_m = math.inf

    def reward(
        self, truth: TruthStep, action: np.ndarray, prev_action: np.ndarray, collided: bool
    ) -> tuple[float, dict[str, float]]:
        cfg = self.config
        w = cfg.reward_weights
        half_fov = math.radians(cfg.camera_hfov_deg) / 2.0
        d_star = cfg.follow_distance_m
        # Active-tracking reward: clip(1 − |θ|/(FOV/2) − |d − d*|/d*, −1, 1)
        track = float(
            np.clip(
                1.0 - abs(truth.bearing_rad) / half_fov - abs(truth.distance_m - d_star) / d_star,
                -1.0,
                1.0,
            )
        )
        z_star = cfg.follow_height_m
        altitude = -min(1.0, abs(truth.height_m - z_star) / z_star)
        collision = -1.0 if collided else 0.0
        smooth = -float(np.sum((action - prev_action) ** 2)) / 4.0
        # Obstacle proximity: −(1 − c/margin) for a clearance c under the margin, else 0.
        margin = cfg.proximity_margin_m
        proximity = -max(0.0, 1.0 - max(truth.obstacle_distance_m, 0.0) / margin)
        terms = {
            "track": w.track * track,
            "altitude": w.altitude * altitude,
            "collision": w.collision * collision,
            "smoothness": w.smoothness * smooth,
            "proximity": w.proximity * proximity,
        }
        return float(sum(terms.values())), terms

    def step(self, truth: TruthStep, collided: bool, dt: float) -> tuple[bool, str]:
        """Update the bookkeeping; returns (terminated, reason)."""
        cfg = self.config
        self.steps += 1
        self.time_s += dt
        self.time_in_view_s += dt if truth.target_in_view else 0.0
        self.lost_time = 0.0 if truth.target_in_view else self.lost_time + dt
        self.mislead_time = (
            self.mislead_time + dt if truth.locked_on in ("distractor", "bystander") else 0.0
        )
        self.max_lost_time = max(self.max_lost_time, self.lost_time)
        self.max_mislead_time = max(self.max_mislead_time, self.mislead_time)
        self.steps_in_view += int(truth.target_in_view)
        self.steps_locked_correct += int(truth.locked_is_target)
        error = abs(truth.distance_m - cfg.follow_distance_m)
        self.sum_distance_error += error
        if cfg.follow_band_m is not None:
            self.steps_in_band += int(error <= cfg.follow_band_m)
        if truth.target_track_id is not None:
            if self._last_target_id is not None and truth.target_track_id != self._last_target_id:
                self.id_switches += 1
            self._last_target_id = truth.target_track_id
        self.min_obstacle_distance_m = min(
            self.min_obstacle_distance_m, truth.obstacle_distance_m
        )
        self.collided = self.collided or collided
        if collided:
            return True, "collision"
        if self.lost_time > cfg.lost_timeout_s + 1e-9:  # tolerance for summed float dt
            self.ever_lost = True
            return True, "lost"
        if self.mislead_time > cfg.mislead_timeout_s + 1e-9:
            self.ever_mislead = True
            return True, "mislead"
        return False, ""

    @property
    def success(self) -> bool:
        """Success so far: no collision, never lost > 5 s, never locked on another > 2 s and,
        with ``follow_band_m`` set (the v1 ids), the distance within the band for at least
        ``follow_band_fraction`` of the steps so far."""
        if self.collided or self.ever_lost or self.ever_mislead:
            return False
        band = self.config.follow_band_m
        return band is None or self.steps_in_band >= self.config.follow_band_fraction * self.steps

    def summary(self) -> dict[str, float]:
        """The episode so far: steps and seconds flown, the time and fraction of steps with the
        target in view, the fraction locked on it, the mean |horizontal distance − follow
        distance| (m), the fraction within the distance band (only with a band: the v1 ids),
        the identity switches of the track on the target, the longest lost and mislead spells
        (s), the smallest distance from the drone's centre to an obstacle's surface (m; inf
        in a scene without obstacles)."""
        n = max(self.steps, 1)
        out = {
            "episode_steps": self.steps,
            "duration_s": self.time_s,
            "time_in_view_s": self.time_in_view_s,
            "fraction_in_view": self.steps_in_view / n,
            "fraction_locked_on_target": self.steps_locked_correct / n,
            "mean_distance_error_m": self.sum_distance_error / n,
            "target_id_switches": self.id_switches,
            "max_lost_time_s": self.max_lost_time,
            "max_mislead_time_s": self.max_mislead_time,
            "min_obstacle_distance_m": self.min_obstacle_distance_m,
        }
        if self.config.follow_band_m is not None:
            out["fraction_in_band"] = self.steps_in_band / n
        return out
