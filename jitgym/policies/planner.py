"""The planner baseline as a follow policy: :class:`~jitgym.planning.follow_planner.FollowPlanner`
behind the shared ``reset()`` / ``predict(obs) -> action`` interface.

Unlike a policy that maps the observation vector alone, the planner needs the LiDAR points, so
the policy is built *with* the env and reads the env's documented sensor accessor at every
step::

    policy = PlannerPolicy.for_env(env)          # or load_policy("planner", env)
    obs, info = env.reset(seed=0)
    policy.reset()
    action = policy.predict(obs)                 # reads env.unwrapped.sensor_data() for this step

``predict`` must therefore be called with the observation the env returned last (the sensor
data belongs to that step). It uses only what a real drone has: the observation and
``sensor_data()`` (LiDAR world points, noisy odometry, the fused target estimate, the tracks and
the locked track, the camera pose from odometry), plus the camera's intrinsics and the action
limits from the env's configuration. No ground truth, no simulator state.

Action: the planner's world-frame velocity rotated into the yaw frame (forward, left, up) and
its yaw rate, divided by ``config.action_limits.scale`` and clipped to [-1, 1]; a horizontal
velocity beyond the forward / left limits is scaled down as a whole so its direction is kept.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from jitgym.planning.follow_planner import (
    FollowCommand,
    FollowInputs,
    FollowPlanner,
    FollowPlannerConfig,
    TargetState,
    people_from_tracks,
)
from jitgym.planning.limits import DynamicLimits
from jitgym.sensors.camera import Camera
from jitgym.sim.frames import euler_from_quat


def command_to_action(
    command: FollowCommand, yaw_rad: float, action_scale: tuple[float, float, float, float]
) -> np.ndarray:
    """Env action (4,) float32 in [-1, 1] for a world-frame velocity and yaw-rate setpoint.

    ``(forward, left) = Rz(ψ)ᵀ (vx, vy)``, ``up = vz``; each divided by its limit in
    ``action_scale`` (m/s, m/s, m/s, rad/s). The horizontal pair is scaled down together when
    either exceeds its limit, the vertical and yaw parts are clipped.
    """
    scale = np.asarray(action_scale, dtype=float)
    if scale.shape != (4,) or not np.all(scale > 0):
        raise ValueError(f"action_scale must be 4 values > 0, got {action_scale!r}")
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    vx, vy, vz = (float(v) for v in command.velocity_mps)
    horizontal = np.array([c * vx + s * vy, -s * vx + c * vy]) / scale[:2]
    excess = float(np.max(np.abs(horizontal)))
    if excess > 1.0:
        horizontal /= excess
    action = np.array(
        [horizontal[0], horizontal[1], vz / scale[2], command.yaw_rate_radps / scale[3]]
    )
    return np.clip(np.nan_to_num(action), -1.0, 1.0).astype(np.float32)


class PlannerPolicy:
    """Follow policy backed by the kinodynamic follow planner (needs the env, see above)."""

    name = "planner"

    def __init__(
        self,
        env,
        config: FollowPlannerConfig | None = None,
    ) -> None:
        """Use :meth:`for_env`; ``env`` is the (possibly wrapped) follow env."""
        self.env = env
        u = env.unwrapped
        cfg = u.config
        self.action_scale = tuple(float(v) for v in cfg.action_limits.scale)
        # The camera model, from the configuration (its calibration), to read the track boxes.
        self.camera = Camera(cfg.camera_config())
        self.box_shrink = cfg.fusion.box_shrink
        self.ground_z_m = cfg.fusion.ground_z_m
        self.planner = FollowPlanner(config if config is not None else self.config_for(cfg))
        self.last_command: FollowCommand | None = None

    @staticmethod
    def config_for(env_config, **overrides) -> FollowPlannerConfig:
        """Planner settings matched to an env configuration: follow distance and height, yaw
        rate and speed limits from its action limits; ``overrides`` are config fields."""
        limits = env_config.action_limits
        base = FollowPlannerConfig()
        speed = min(
            base.replan.limits.max_velocity_mps, limits.max_forward_mps, limits.max_left_mps
        )
        replan_config = replace(
            base.replan,
            limits=DynamicLimits(
                max_velocity_mps=speed,
                max_acceleration_mps2=base.replan.limits.max_acceleration_mps2,
                metric=base.replan.limits.metric,
            ),
        )
        fields = {
            "follow_distance_m": env_config.follow_distance_m,
            "follow_height_m": env_config.follow_height_m,
            "max_yaw_rate_radps": math.radians(limits.max_yaw_rate_dps),
            "replan": replan_config,
        }
        fields.update(overrides)
        return replace(base, **fields)

    @classmethod
    def for_env(cls, env, config: FollowPlannerConfig | None = None, **overrides) -> PlannerPolicy:
        """The policy for ``env``; ``overrides`` are :class:`FollowPlannerConfig` fields."""
        if config is None and overrides:
            config = cls.config_for(env.unwrapped.config, **overrides)
        return cls(env, config)

    def reset(self) -> None:
        """Start of an episode: forget the map, trajectory and target history."""
        self.planner.reset()
        self.last_command = None

    def inputs(self) -> FollowInputs:
        """The planner's inputs from ``env.unwrapped.sensor_data()`` for the current step."""
        data = self.env.unwrapped.sensor_data()
        odometry = data.odometry
        yaw = float(euler_from_quat(odometry.quaternion)[2])
        estimate = data.estimate
        target = None
        if estimate.initialized:
            std = math.sqrt(max(float(estimate.covariance[0, 0]), float(estimate.covariance[1, 1])))
            target = TargetState(
                tuple(float(v) for v in estimate.position),
                tuple(float(v) for v in estimate.velocity),
                std,
            )
        points = np.asarray(data.lidar.points, dtype=float)
        locked_id = None if data.locked is None else data.locked.id
        people = people_from_tracks(
            data.tracks,
            locked_id,
            self.camera,
            data.camera_pose,
            points,
            box_shrink=self.box_shrink,
            ground_z_m=self.ground_z_m,
        )
        return FollowInputs(
            time_s=float(data.time_s),
            position_m=np.asarray(odometry.position, dtype=float),
            velocity_mps=np.asarray(odometry.velocity, dtype=float),
            yaw_rad=yaw,
            lidar_points_m=points,
            target=target,
            people_m=people,
        )

    def predict(self, obs: np.ndarray) -> np.ndarray:
        """Action for the step whose observation is ``obs`` (reads that step's sensor data)."""
        del obs  # everything the planner needs is in the sensor data of the same step
        inputs = self.inputs()
        command = self.planner.step(inputs)
        self.last_command = command
        return command_to_action(command, inputs.yaw_rad, self.action_scale)
