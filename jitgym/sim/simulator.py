"""The simulator: time stepping of drone, controller, disturbances and people in one world.

It exposes state and events; it does not judge them (no reward, no rendering here). Sensors in
:mod:`jitgym.sensors` read from it at the control rate.

One call of :meth:`Simulator.step` advances one control period, ``physics_hz / control_hz``
physics steps; that ratio must be an integer. Hooks run in this order per physics step:
outer-loop tick (disturbances, collision check, every ``outer_decimation`` steps) → controller →
dynamics. People move once per control period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from jitgym.control.cascade import CascadeConfig, PX4Cascade
from jitgym.sim.disturbance import Disturbance, JitterConfig
from jitgym.sim.frames import yaw_frame_matrix
from jitgym.sim.ground import check_ground_mode
from jitgym.sim.quadrotor import Quadrotor, QuadrotorParams
from jitgym.sim.scenarios import Scenario
from jitgym.sim.world import World


def control_decimation(physics_hz: float, control_hz: float) -> int:
    """Physics steps per control step; raises unless ``physics_hz / control_hz`` is an integer."""
    if not physics_hz > 0 or not control_hz > 0:
        raise ValueError(
            f"rates must be > 0, got physics_hz={physics_hz!r}, control_hz={control_hz!r}"
        )
    ratio = physics_hz / control_hz
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9:
        raise ValueError(
            f"physics_hz ({physics_hz}) must be an integer multiple of control_hz ({control_hz}); "
            f"the ratio is {ratio:.4g}"
        )
    return n


@dataclass(frozen=True)
class SimConfig:
    physics_hz: float = 240.0
    control_hz: float = 10.0
    quadrotor: QuadrotorParams = field(default_factory=QuadrotorParams)
    cascade: CascadeConfig = field(default_factory=CascadeConfig)
    crash_impact_speed_mps: float = 2.0  # touching down faster than this is a crash
    crash_tilt_deg: float = 80.0  # tilting past this is a crash (flip)
    # How the camera gets the ground: "mesh" (TinyRenderer rasterises a textured mesh, as the
    # synthetic data sets were made) or "analytic" (no visual mesh; the camera ray-casts it,
    # jitgym.sim.ground). The collision plane is the same either way.
    ground: str = "mesh"

    def __post_init__(self) -> None:
        control_decimation(self.physics_hz, self.control_hz)
        check_ground_mode(self.ground)


@dataclass(frozen=True)
class CollisionEvent:
    time_s: float
    body_id: int
    kind: str  # "obstacle", "target", "distractor", "bystander", "ground", "flip"


class Simulator:
    """Drone + PX4-style cascade + people in a PyBullet world."""

    def __init__(self, config: SimConfig | None = None) -> None:
        self.config = config or SimConfig()
        self.decimation = control_decimation(self.config.physics_hz, self.config.control_hz)
        self.physics_dt = 1.0 / self.config.physics_hz
        self.control_dt = 1.0 / self.config.control_hz
        self.drone = Quadrotor(self.config.quadrotor)
        self.controller = PX4Cascade(
            self.config.quadrotor, self.config.cascade, self.config.physics_hz
        )
        self.world = World(self.config.quadrotor)
        self.scenario: Scenario | None = None
        self.disturbance = Disturbance(JitterConfig(), np.random.default_rng(0))
        self.time = 0.0
        self.collision: CollisionEvent | None = None
        self._step_count = 0

    def close(self) -> None:
        self.world.close()

    @property
    def client(self):
        return self.world.client

    @property
    def people(self):
        return self.world.people

    @property
    def target(self):
        return next(p for p in self.world.people if p.role == "target")

    def set_airframe(self, params: QuadrotorParams) -> None:
        """Fly the airframe ``params`` from now on (domain randomisation between episodes): the
        drone and the cascade are built from it anew; call :meth:`reset` next. Its collision
        shape must be the world's (the drone's collision body is built once)."""
        old = self.config.quadrotor
        if params == old:
            return
        shape = ("collision_radius_m", "collision_half_height_m", "bottom_offset_m")
        if any(getattr(params, k) != getattr(old, k) for k in shape):
            raise ValueError(f"set_airframe keeps the collision shape {shape}; got {params!r}")
        self.config = replace(self.config, quadrotor=params)
        self.drone = Quadrotor(params)
        self.controller = PX4Cascade(params, self.config.cascade, self.config.physics_hz)

    def reset(
        self, scenario: Scenario, rng: np.random.Generator, jitter: JitterConfig | None = None
    ) -> None:
        """Build ``scenario``'s world, hover the drone at its start pose, seed the disturbances."""
        self.scenario = scenario
        self.world.build(
            scenario.obstacles, scenario.people(), scenario.ground_texture, self.config.ground
        )
        self.time = 0.0
        self._step_count = 0
        self.collision = None
        pos = np.array(scenario.drone_start_position)
        self.drone.reset(pos, scenario.drone_start_yaw)
        self.controller.reset(yaw=scenario.drone_start_yaw, position=pos)
        self.controller.set_velocity([0.0, 0.0, 0.0], 0.0)
        self.disturbance = Disturbance(jitter or scenario.config.jitter, rng)
        for p in self.world.people:
            p.update(0.0)
        self.world.pose_people()

    # ---- setpoints (world ENU, or the yaw frame for body-frame velocity) ---------------------
    def command_velocity_body(
        self, forward: float, left: float, up: float, yaw_rate: float
    ) -> None:
        """Velocity in the drone's yaw frame (m/s) and yaw rate (rad/s, CCW)."""
        v = yaw_frame_matrix(self.drone_yaw) @ np.array([forward, left, up])
        self.controller.set_velocity(v, yaw_rate)

    def command_velocity_world(self, velocity, yaw_rate: float) -> None:
        self.controller.set_velocity(velocity, yaw_rate)

    def command_position(self, position, yaw: float) -> None:
        self.controller.set_position(position, yaw)

    @property
    def drone_yaw(self) -> float:
        x, y, z, w = self.drone.state.quaternion
        return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))

    # ---- stepping ---------------------------------------------------------------------------
    def step(self) -> None:
        """Advance one control period."""
        drone, ctrl = self.drone, self.controller
        dt = self.physics_dt
        outer = ctrl.config.outer_decimation
        for _ in range(self.decimation):
            if self._step_count % outer == 0:
                self._outer_tick(outer * dt)
            drone.step(ctrl.update(drone), dt)
            self._step_count += 1
            self.time += dt
        for p in self.world.people:
            p.update(self.time)
        self.world.pose_people()

    def run(self, seconds: float) -> None:
        for _ in range(int(round(seconds / self.control_dt))):
            self.step()

    def _outer_tick(self, dt: float) -> None:
        dist = self.disturbance
        if dist.active:
            ctrl = self.controller
            ctrl.set_excitation(*dist.excitation(self.time))
            f = dist.update(dt)
            self.drone.external_force_world = [float(f[0]), float(f[1]), float(f[2])]
        if self.collision is None:
            self._check_collision()

    def _check_collision(self) -> None:
        s = self.drone.state
        cfg = self.config
        hits = self.world.drone_contacts(s.position, s.quaternion)
        if hits:
            self.collision = CollisionEvent(self.time, hits[0], self.world.body_name(hits[0]))
            return
        if self.drone.last_impact_speed > cfg.crash_impact_speed_mps:
            self.collision = CollisionEvent(self.time, self.world.ground_id, "ground")
            return
        x, y, _, _ = s.quaternion
        cos_tilt = 1 - 2 * (x * x + y * y)
        if cos_tilt < math.cos(math.radians(cfg.crash_tilt_deg)):
            self.collision = CollisionEvent(self.time, -1, "flip")
