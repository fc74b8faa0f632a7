"""Scripted pursuit: a proportional controller on the fused target estimate (no ground truth).

With a valid Kalman estimate ``p`` (relative, yaw frame) and target velocity ``v_t``::

    v_xy   = v_t,xy + k_dist · (|p_xy| − d*) · p_xy / |p_xy|     (hold the follow distance)
    v_up   = k_alt · (z* − z)                                      (hold the follow height)
    ω_yaw  = k_yaw · atan2(p_y, p_x)                               (keep the target centred)

Without an estimate but with a box, it turns towards the box; with neither, it hovers and turns
slowly to search. It knows nothing about obstacles: that is the planner's job.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from jitgym.envs.config import ActionLimits
from jitgym.envs.observation import ObservationLayout, default_fields


@dataclass(frozen=True)
class PursuitGains:
    k_dist: float = 0.8  # 1/s
    k_alt: float = 1.0  # 1/s
    k_yaw: float = 1.5  # 1/s
    search_yaw_rate: float = 0.4  # rad/s
    camera_hfov_deg: float = 90.0


class PursuitPolicy:
    name = "pursuit"

    def __init__(
        self,
        layout: ObservationLayout | None = None,
        limits: ActionLimits | None = None,
        follow_distance_m: float = 4.0,
        follow_height_m: float = 3.0,
        gains: PursuitGains | None = None,
    ) -> None:
        self.layout = layout or ObservationLayout(default_fields(16))
        self.scale = np.array((limits or ActionLimits()).scale)
        self.d_star = follow_distance_m
        self.z_star = follow_height_m
        self.gains = gains or PursuitGains()

    @classmethod
    def for_env(cls, env, **kwargs) -> PursuitPolicy:
        u = env.unwrapped
        return cls(
            u.observation_layout,
            u.config.action_limits,
            u.config.follow_distance_m,
            u.config.follow_height_m,
            **kwargs,
        )

    def reset(self) -> None:
        pass

    def predict(self, obs: np.ndarray) -> np.ndarray:
        lay, g = self.layout, self.gains
        obs = np.asarray(obs, dtype=np.float64)
        cmd = np.zeros(4)
        cmd[2] = g.k_alt * (self.z_star - obs[lay["altitude"]][0])
        if obs[lay["estimate_valid"]][0] > 0.5:
            p = obs[lay["target_rel_pos"]]
            vt = obs[lay["target_vel"]]
            r = math.hypot(p[0], p[1])
            if r > 1e-3:
                u = p[:2] / r
                cmd[:2] = vt[:2] + g.k_dist * (r - self.d_star) * u
            cmd[3] = g.k_yaw * math.atan2(p[1], p[0])
        elif obs[lay["box_visible"]][0] > 0.5:
            cx = obs[lay["box"]][0]
            # Image x offset → bearing: tan(θ) = (0.5 − cx) · 2 tan(FOV/2)  (left is positive)
            half = math.radians(g.camera_hfov_deg) / 2
            cmd[3] = g.k_yaw * math.atan((0.5 - cx) * 2 * math.tan(half))
        else:
            cmd[3] = g.search_yaw_rate
        return np.clip(cmd / self.scale, -1.0, 1.0).astype(np.float32)
