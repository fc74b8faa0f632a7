"""Configuration of the follow environment: frozen dataclasses, validated on construction."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from jitgym.perception.fusion import FusionConfig
from jitgym.perception.target_lock import LockConfig
from jitgym.sensors.camera import CameraConfig
from jitgym.sensors.lidar import LidarConfig
from jitgym.sensors.odometry import OdometryConfig
from jitgym.sim.scenarios import scenario_names

RENDER_MODES = (None, "rgb_array")
RAY_CASTERS = ("bullet", "analytic")


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (see the env docstring for the terms)."""

    track: float = 1.0
    altitude: float = 0.2
    collision: float = 10.0
    smoothness: float = 0.05

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and v >= 0 and math.isfinite(v)):
                raise ValueError(f"reward weight {f.name} must be a finite number >= 0, got {v!r}")


@dataclass(frozen=True)
class ActionLimits:
    """What an action of ±1 means: body-frame (yaw-frame) velocity and yaw rate."""

    max_forward_mps: float = 3.0
    max_left_mps: float = 3.0
    max_up_mps: float = 1.0
    max_yaw_rate_dps: float = 90.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not v > 0:
                raise ValueError(f"action limit {f.name} must be > 0, got {v!r}")

    @property
    def scale(self) -> tuple[float, float, float, float]:
        """Multipliers from the action in [-1, 1] to (m/s, m/s, m/s, rad/s)."""
        return (
            self.max_forward_mps,
            self.max_left_mps,
            self.max_up_mps,
            math.radians(self.max_yaw_rate_dps),
        )


@dataclass(frozen=True)
class FollowConfig:
    """Everything a :class:`~jitgym.envs.follow_env.FollowEnv` is built from.

    The keyword arguments of ``gymnasium.make("jitgym/Follow-v0", ...)`` are these fields;
    ``reward_weights`` and ``action_limits`` also accept dicts.
    """

    scenario: str = "occlusion"
    perception: str = "jittrack"
    perception_kwargs: tuple[tuple[str, object], ...] = ()
    camera_width: int = 256
    camera_height: int = 144
    camera_hfov_deg: float = 90.0
    camera_pitch_down_deg: float = 20.0
    physics_hz: float = 240.0
    control_hz: float = 10.0
    follow_distance_m: float = 4.0
    follow_height_m: float = 3.0
    # Success also asks the horizontal distance to stay within follow_distance_m ± this band
    # (m) for at least follow_band_fraction of the episode's steps; None: no distance condition
    # (Follow-v0). The v1 ids set 2.0.
    follow_band_m: float | None = None
    follow_band_fraction: float = 0.8
    lost_timeout_s: float = 5.0
    mislead_timeout_s: float = 2.0
    in_view_visibility: float = 0.2
    correct_lock_iou: float = 0.5
    lidar_rays: int = 1000
    lidar_sectors: int = 16
    lidar_sector_range_m: float = 10.0
    start_position_noise_m: float = 0.3
    start_yaw_noise_deg: float = 10.0
    reward_weights: RewardWeights = field(default_factory=RewardWeights)
    action_limits: ActionLimits = field(default_factory=ActionLimits)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    lock: LockConfig = field(default_factory=LockConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    render_mode: str | None = None
    # How the onboard camera gets the ground (jitgym.sim.simulator.SimConfig.ground):
    # "analytic" ray-casts it (a third of the render's cost; the same pixels but for about 1 in
    # 3,000, at texel edges), "mesh" has TinyRenderer rasterise it, as the data sets were made.
    ground_render: str = "analytic"
    # What casts the LiDAR and visibility rays: "bullet" (PyBullet rayTestBatch) or "analytic"
    # (jitgym.sensors.raycast: closed-form casting against the same primitives, compiled with
    # numba; the batched vector env's caster, agreeing with Bullet to its float precision).
    ray_caster: str = "bullet"

    def __post_init__(self) -> None:
        for name in self.scenarios:
            if name not in scenario_names():
                raise ValueError(
                    f"scenario must be one of {scenario_names()} or a comma-separated mix of "
                    f"them, got {self.scenario!r}"
                )
        from jitgym.perception.backends import backend_names

        if self.perception not in backend_names():
            raise ValueError(
                f"perception must be one of {backend_names()}, got {self.perception!r}"
            )
        from jitgym.sim.ground import check_ground_mode

        check_ground_mode(self.ground_render, "ground_render")
        if self.ray_caster not in RAY_CASTERS:
            raise ValueError(f"ray_caster must be one of {RAY_CASTERS}, got {self.ray_caster!r}")
        if self.render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be one of {RENDER_MODES}, got {self.render_mode!r}")
        for name, lo, hi in (
            ("camera_width", 32, 1920),
            ("camera_height", 32, 1080),
            ("lidar_rays", 16, 100_000),
            ("lidar_sectors", 4, 360),
        ):
            v = getattr(self, name)
            if not (isinstance(v, int) and lo <= v <= hi):
                raise ValueError(f"{name} must be an int in [{lo}, {hi}], got {v!r}")
        if not 10.0 < self.camera_hfov_deg < 170.0:
            raise ValueError(f"camera_hfov_deg must be in (10, 170), got {self.camera_hfov_deg!r}")
        if not 1.0 <= self.control_hz <= 60.0:
            raise ValueError(f"control_hz must be in [1, 60], got {self.control_hz!r}")
        if not 1.0 <= self.follow_distance_m <= 20.0:
            raise ValueError(
                f"follow_distance_m must be in [1, 20], got {self.follow_distance_m!r}"
            )
        if not 1.0 <= self.follow_height_m <= 15.0:
            raise ValueError(f"follow_height_m must be in [1, 15], got {self.follow_height_m!r}")
        if self.follow_band_m is not None and not (
            isinstance(self.follow_band_m, (int, float)) and 0.0 < self.follow_band_m <= 20.0
        ):
            raise ValueError(
                f"follow_band_m must be None or a number in (0, 20] m, got {self.follow_band_m!r}"
            )
        if not (
            isinstance(self.follow_band_fraction, (int, float))
            and 0.0 <= self.follow_band_fraction <= 1.0
        ):
            raise ValueError(
                f"follow_band_fraction must be in [0, 1], got {self.follow_band_fraction!r}"
            )
        for name in ("lost_timeout_s", "mislead_timeout_s", "lidar_sector_range_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("in_view_visibility", "correct_lock_iou"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in (0, 1], got {getattr(self, name)!r}")
        from jitgym.sim.simulator import control_decimation

        control_decimation(self.physics_hz, self.control_hz)

    @property
    def scenarios(self) -> list[str]:
        """The scenario names: one, or a mix (``"straight,cluttered"``) drawn per episode."""
        return [s.strip() for s in self.scenario.split(",") if s.strip()] or [""]

    @property
    def lidar(self) -> LidarConfig:
        return LidarConfig(rays_per_scan=self.lidar_rays, pattern_size=max(20_000, self.lidar_rays))

    def camera_config(self) -> CameraConfig:
        """The onboard camera these settings describe (size, field of view, mount pitch)."""
        return CameraConfig(
            width=self.camera_width,
            height=self.camera_height,
            hfov_deg=self.camera_hfov_deg,
            pitch_down_deg=self.camera_pitch_down_deg,
        )

    @classmethod
    def from_kwargs(cls, **kwargs) -> FollowConfig:
        """Build from ``gymnasium.make`` keyword arguments; unknown names raise."""
        valid = {f.name for f in fields(cls)}
        bad = sorted(set(kwargs) - valid)
        if bad:
            raise ValueError(f"unknown FollowEnv arguments {bad}; accepted: {sorted(valid)}")
        for name, typ in (
            ("reward_weights", RewardWeights),
            ("action_limits", ActionLimits),
            ("fusion", FusionConfig),
            ("lock", LockConfig),
            ("odometry", OdometryConfig),
        ):
            v = kwargs.get(name)
            if isinstance(v, dict):
                allowed = {f.name for f in fields(typ)}
                extra = sorted(set(v) - allowed)
                if extra:
                    raise ValueError(f"unknown {name} fields {extra}; accepted: {sorted(allowed)}")
                kwargs[name] = typ(**v)
        pk = kwargs.get("perception_kwargs")
        if isinstance(pk, dict):
            kwargs["perception_kwargs"] = tuple(sorted(pk.items()))
        return cls(**kwargs)
