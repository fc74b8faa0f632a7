"""The follow environment: ``gymnasium.make("jitgym/Follow-v1")``."""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import asdict, dataclass

import gymnasium as gym
import numpy as np

from jitgym.envs.config import ConfigTypeError, DomainRandomization, FollowConfig
from jitgym.envs.observation import ObservationLayout, default_fields
from jitgym.envs.task import REWARD_TERMS, FollowTask, TruthStep, truth_step
from jitgym.perception.backends import make_backend
from jitgym.perception.fusion import TargetEstimate, TargetFusion
from jitgym.perception.target_lock import TargetLock
from jitgym.sensors.camera import Camera
from jitgym.sensors.lidar import Lidar, LidarScan
from jitgym.sensors.odometry import Odometry, OdometryReading
from jitgym.sim.frames import euler_from_quat, yaw_frame_matrix
from jitgym.sim.scenarios import make_scenario
from jitgym.sim.simulator import SimConfig, Simulator
from jitgym.sim.world import ObstacleDistance
from jitgym.types import Frame, Track
from jitgym.viz import ROLE_COLORS, draw_box, put_text, upscale

RESET_OPTIONS = ("scenario_seed",)
"""The keys ``reset(options=...)`` accepts: ``scenario_seed``, an int in [0, 2³¹): the scene's
seed instead of one drawn from the env's generator."""

STAGES = ("physics", "lidar", "render", "truth", "perception", "fusion", "task")
"""Keys of :attr:`FollowEnv.timing`: seconds spent in each part of the steps since the last
reset (``render``: the onboard camera; ``truth``: the per-person ground truth; ``perception``:
the backend's ``update``)."""


FAULT_SEED_KEY = 0xFA17
"""Second word of the fault generator's seed: ``default_rng([sensor seed, FAULT_SEED_KEY])``,
a stream of its own beside the sensors' generator (``default_rng(sensor seed)``)."""


class SensorFaults:
    """One episode's sensor faults (:class:`~jitgym.envs.config.FollowConfig`'s
    ``camera_drop_prob``, ``lidar_drop_prob``, ``perception_latency_steps``).

    :meth:`draw` decides per control step whether the camera frame and the LiDAR scan are lost,
    from a generator of the episode's own (``default_rng([seed, FAULT_SEED_KEY])``, made only
    when a drop probability is > 0 and drawn from only for a probability > 0: the camera's
    draw, then the LiDAR's), so the env's other generators draw what they draw without faults.
    :meth:`deliver` is the perception pipeline's delay: a FIFO of the last
    ``perception_latency_steps + 1`` perception results (the tracks, the locked track and the
    fused estimate, each computed on its own frame, pose and scan), of which the oldest is
    delivered to the observation and the sensor accessor (the episode's first until the FIFO
    is full). The counters are the episode's.
    """

    def __init__(self, config: FollowConfig, seed: int) -> None:
        self.camera_drop_prob = config.camera_drop_prob
        self.lidar_drop_prob = config.lidar_drop_prob
        self.latency_steps = config.perception_latency_steps
        drops = self.camera_drop_prob > 0 or self.lidar_drop_prob > 0
        self.rng = np.random.default_rng([seed, FAULT_SEED_KEY]) if drops else None
        self._fifo: deque | None = (
            deque(maxlen=self.latency_steps + 1) if self.latency_steps > 0 else None
        )
        self.camera_lost = False  # this step's draws
        self.lidar_lost = False
        self.camera_drops = 0  # frames lost this episode
        self.lidar_drops = 0  # scans lost this episode

    def draw(self) -> tuple[bool, bool]:
        """(camera frame lost, LiDAR scan lost) for this control step."""
        camera = lidar = False
        if self.rng is not None:
            if self.camera_drop_prob > 0:
                camera = bool(self.rng.random() < self.camera_drop_prob)
            if self.lidar_drop_prob > 0:
                lidar = bool(self.rng.random() < self.lidar_drop_prob)
        self.camera_lost, self.lidar_lost = camera, lidar
        self.camera_drops += camera
        self.lidar_drops += lidar
        return camera, lidar

    def deliver(self, output: tuple) -> tuple:
        """What the perception pipeline delivers this step, given this step's result
        ``output``: the result itself without latency, else that of ``latency_steps`` steps
        earlier (the oldest one held while the episode is younger)."""
        if self._fifo is None:
            return output
        self._fifo.append(output)
        return self._fifo[0]


def lost_scan(scan: LidarScan) -> LidarScan:
    """``scan`` with no returns (a lost scan: the same origin, no points)."""
    return LidarScan(
        scan.origin, scan.points[:0], scan.body_ids[:0], scan.ranges[:0], scan.directions[:0]
    )


@dataclass(frozen=True)
class SensorData:
    """What a real drone has after a step (the planner's documented accessor).

    ``lidar``: the scan (world-frame points, hit ids are *not* for policies: use only points);
    ``odometry``: noisy pose and velocity; ``estimate``: the fused target; ``tracks``: every
    track this step; ``locked``: the locked track or None; ``camera_pose``: from odometry.
    """

    lidar: LidarScan
    odometry: OdometryReading
    estimate: TargetEstimate
    tracks: list[Track]
    locked: Track | None
    camera_pose: object
    time_s: float


class FollowEnv(gym.Env):
    """Follow a walking person with a quadrotor whose body-fixed camera shakes.

    ## Description
    A 1.5 kg LiDAR quadrotor (PyBullet world, PX4-style control cascade at 240 Hz) must keep a
    walking person in its camera's view at the follow distance and height while look-alike
    distractors cross in front, obstacles stand around and attitude changes shake the image.
    The policy never sees ground truth: its observation is built from the perception backend's
    locked track, the LiDAR–Kalman fused target estimate, odometry and LiDAR ranges.

    ## Action Space
    ``Box(-1, 1, (4,), float32)``: forward, left, up velocity in the drone's yaw frame and yaw
    rate, scaled by ``action_limits`` (defaults 3 m/s, 3 m/s, 1 m/s, 90 °/s) and executed by the
    PX4-style cascade for one control period (0.1 s at 10 Hz). Out-of-range actions are clipped
    to [-1, 1].

    ## Observation Space
    One float32 vector; ``env.unwrapped.observation_layout[name]`` gives the slice of a field.
    With ``observation_mode="dict"`` a ``Dict`` of the same fields instead, one float32 ``Box``
    of the field's size each, in this order. Values are clipped to the bounds below and are
    always finite (zeros when nothing is tracked).

    {observation_table}

    ## Rewards
    ``track = clip(1 − |θ|/(FOV/2) − |d − d*|/d*, −1, 1)`` with θ the ground-truth bearing of the
    target from the drone's heading and d its horizontal distance (d* = ``follow_distance_m``);
    ``altitude = −min(1, |z − z*|/z*)``; ``collision = −1`` on a collision; ``smoothness =
    −‖a − a_prev‖²/4``; ``proximity = −max(0, 1 − c/proximity_margin_m)`` with c the distance
    from the drone's centre to the nearest obstacle surface (margin 1.5 m). Reward = Σ weight ×
    term (``reward_weights``: 1.0, 0.2, 10, 0.05, 0: the proximity term is off unless weighted);
    each weighted term is in ``info["reward_terms"]``, the clearance c in
    ``info["obstacle_distance_m"]``.

    ## Starting State
    The scenario (a fresh seed drawn from the env's generator, or ``options["scenario_seed"]``)
    places the target; the drone hovers ``follow_distance_m`` behind it at ``follow_height_m``,
    facing it, with ±0.3 m position and ±10° yaw noise. The target is designated (locked) from its
    true box in the first frames, as an operator would click it. With ``domain_randomization``
    ranges set, the airframe, jitter and perception-error strength of the episode are drawn
    here (``info["domain_randomization"]``).

    ## Episode End
    Terminated: collision or crash; target out of view (visibility < 0.2) for more than
    ``lost_timeout_s`` (5 s); the locked track on another person for more than
    ``mislead_timeout_s`` (2 s). Truncated: after ``episode_s`` (50 s: 500 steps at 10 Hz,
    1,000 at 20 Hz); ``gymnasium.make(..., max_episode_steps=k)`` ends it after k steps if that
    is sooner. ``info["success"]``: no failure so far; at the last step it is the episode's
    success (followed for the full length, never lost > 5 s, never mislead > 2 s, no collision,
    and for v1 the distance band). ``info["follow_summary"]``: the episode's statistics so far
    (:meth:`~jitgym.envs.task.FollowTask.summary`). A step after the episode ended (terminated,
    or truncated at ``episode_s``) raises ``RuntimeError`` until ``reset()``.

    ## Arguments
    ``gymnasium.make("jitgym/Follow-v1", scenario="occlusion", perception="oracle", ...)``
    (``scenario`` may be a comma-separated mix, one drawn per episode): the
    fields of :class:`~jitgym.envs.config.FollowConfig` (scenario and its ``scenario_kwargs``,
    perception and its kwargs, camera size / FOV / pitch, control_hz, episode_s, follow
    distance and height, timeouts, LiDAR rays, reward_weights, action_limits,
    domain_randomization, render_mode ``None`` | ``"rgb_array"``, observation_mode ``"flat"``
    | ``"dict"``, the sensor faults ``camera_drop_prob``, ``lidar_drop_prob`` and
    ``perception_latency_steps``, off by default). Bad values raise ``ValueError`` (a wrong
    type ``ConfigTypeError``, also a ``TypeError``) naming the value and what is accepted.

    ## Version History
    * v1: success also asks the distance band (``follow_band_m=2``).
    * v0: first release.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, **kwargs) -> None:
        super().__init__()
        self.config = cfg = FollowConfig.from_kwargs(**kwargs)
        self.render_mode = cfg.render_mode
        self.metadata = {**self.metadata, "render_fps": cfg.control_hz}
        self.observation_layout = layout = ObservationLayout(default_fields(cfg.lidar_sectors))
        self.observation_space = (
            layout.dict_space()
            if cfg.observation_mode == "dict"
            else gym.spaces.Box(layout.low, layout.high, dtype=np.float32)
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self._action_scale = np.array(cfg.action_limits.scale)
        self.camera = Camera(cfg.camera_config())
        self.lidar = Lidar(cfg.lidar)
        self.odometry = Odometry(cfg.odometry)
        self.backend = make_backend(cfg.perception, **dict(cfg.perception_kwargs))
        self.fusion = TargetFusion(self.camera, cfg.fusion)
        self.lock = TargetLock(cfg.lock)
        self.task = FollowTask(cfg)
        self.sim: Simulator | None = None
        self.timing = dict.fromkeys(STAGES, 0.0)
        self._sensor_data: SensorData | None = None
        self._last_rgb: np.ndarray | None = None
        self._truth: TruthStep | None = None
        self._ended = ""  # why the episode ended ("" while it runs)
        self.domain: dict[str, float] = {}  # this episode's domain-randomisation draws
        self.sensor_faults = SensorFaults(cfg, 0)  # the episode's, made at reset
        self._spec: gym.envs.registration.EnvSpec | None = None

    @property
    def spec(self) -> gym.envs.registration.EnvSpec | None:
        return self._spec

    @spec.setter
    def spec(self, value: gym.envs.registration.EnvSpec | None) -> None:
        # The registration has no step limit (the env ends episodes at episode_s, whose step
        # count depends on control_hz); gymnasium.make's spec then reports this env's count, so
        # env.spec.max_episode_steps is the episode's length in steps.
        if value is not None and value.max_episode_steps is None:
            value = dataclasses.replace(value, max_episode_steps=self.config.max_episode_steps)
        self._spec = value

    # ---- pickling (SubprocVecEnv ships factories; a pickled env restarts fresh) ---------------
    def __getstate__(self) -> dict:
        return {"config": asdict(self.config)}

    def __setstate__(self, state: dict) -> None:
        cfg = state["config"]
        kwargs = {k: v for k, v in cfg.items()}
        self.__init__(**kwargs)

    # ---- gym API ----------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        options = check_reset_options(options)
        super().reset(seed=seed)
        cfg = self.config
        seeds = self.np_random.integers(0, 2**31 - 1, size=6)
        scenario_seed = options.get("scenario_seed")
        scenario_seed = int(seeds[0] if scenario_seed is None else scenario_seed)
        names = cfg.scenarios
        name = names[int(self.np_random.integers(len(names)))] if len(names) > 1 else names[0]
        self.scenario = make_scenario(
            name,
            scenario_seed,
            follow_distance_m=cfg.follow_distance_m,
            follow_height_m=cfg.follow_height_m,
            **dict(cfg.scenario_kwargs),
        )
        if self.sim is None:
            self.sim = Simulator(
                SimConfig(
                    physics_hz=cfg.physics_hz, control_hz=cfg.control_hz, ground=cfg.ground_render
                )
            )
            self._nominal_airframe = self.sim.config.quadrotor
        sim = self.sim
        self._rng_sim = np.random.default_rng(int(seeds[1]))
        self._rng_sensors = np.random.default_rng(int(seeds[2]))
        self.sensor_faults = SensorFaults(cfg, int(seeds[2]))
        start_rng = np.random.default_rng(int(seeds[3]))
        jitter = self._randomize_domain(int(seeds[5]))
        sim.reset(self.scenario, self._rng_sim, jitter)
        self._obstacle_distance = ObstacleDistance(self.scenario.obstacles)
        if cfg.ray_caster == "analytic":
            from jitgym.sensors.raycast import RayScene

            self._ray_scene = RayScene()
            self._ray_scene.build(sim.world, self.scenario.obstacles)
        pos = np.array(self.scenario.drone_start_position)
        pos[:2] += start_rng.uniform(-1, 1, 2) * cfg.start_position_noise_m
        yaw = self.scenario.drone_start_yaw + math.radians(
            start_rng.uniform(-1, 1) * cfg.start_yaw_noise_deg
        )
        sim.drone.reset(pos, yaw)
        sim.controller.reset(yaw=yaw, position=pos)
        self.backend.reset(int(seeds[4]))
        self.lidar.reset()
        self.camera.reset_shake()
        self.fusion.reset()
        self.lock.reset()
        self.task.reset()
        self.timing = dict.fromkeys(STAGES, 0.0)
        self._prev_action = np.zeros(4, dtype=np.float32)
        self._time_since_seen = 0.0
        self._lock_time = 0.0
        self._sensor_data = None
        self._ended = ""
        obs = self._sense_and_observe(first=True)
        info = self._info(dict.fromkeys(REWARD_TERMS, 0.0))
        info["scenario_seed"] = scenario_seed
        info["scenario"] = name
        if self.domain:
            info["domain_randomization"] = dict(self.domain)
        return self.observation(obs), info

    def step(self, action):
        if self.sim is None:
            raise RuntimeError("call reset() before step()")
        if self._ended:
            raise RuntimeError(
                f"step() after the episode ended ({self._ended} at t = {self.sim.time:.1f} s); "
                "call reset() first"
            )
        a = np.asarray(action, dtype=np.float32).reshape(-1)
        if a.shape != (4,):
            raise ValueError(f"action must have 4 values, got shape {np.shape(action)}")
        a = np.clip(np.nan_to_num(a, nan=0.0), -1.0, 1.0)
        cmd = a.astype(np.float64) * self._action_scale
        t0 = time.perf_counter()
        self.sim.command_velocity_body(*cmd)
        self.sim.step()
        self.timing["physics"] += time.perf_counter() - t0
        obs = self._sense_and_observe(first=False, action=a)
        reward, terminated, truncated, info = self._finish_step(a)
        if terminated or truncated:
            self._ended = info["termination_reason"] if terminated else "truncated at episode_s"
        return self.observation(obs), reward, terminated, truncated, info

    def observation(self, flat: np.ndarray) -> np.ndarray | dict[str, np.ndarray]:
        """The observation of ``observation_mode`` from the flat vector (a dict of its fields'
        slices, or the vector itself)."""
        if self.config.observation_mode == "dict":
            return self.observation_layout.unpack(flat)
        return flat

    def _finish_step(self, action: np.ndarray) -> tuple[float, bool, bool, dict]:
        """Reward, termination, truncation at ``episode_s`` and ``info`` of the step just sensed
        (the single and the batched env share it)."""
        t0 = time.perf_counter()
        collided = self.sim.collision is not None
        reward, terms = self.task.reward(self._truth, action, self._prev_action, collided)
        terminated, reason = self.task.step(self._truth, collided, self.sim.control_dt)
        truncated = self.task.steps >= self.config.max_episode_steps
        self._prev_action = action
        info = self._info(terms)
        info["termination_reason"] = reason
        info["follow_summary"] = self.task.summary()
        self.timing["task"] += time.perf_counter() - t0
        return reward, terminated, truncated, info

    def _randomize_domain(self, seed: int):
        """Draw this episode's domain (:class:`~jitgym.envs.config.DomainRandomization`) from
        its own generator (``seed``, drawn from the env's), set the airframe and the
        perception-error strength; returns the scenario's jitter scaled, or None."""
        dr = self.config.domain_randomization
        self.domain = drawn = dr.draw(np.random.default_rng(seed)) if dr.enabled else {}
        if dr.airframe_varies:
            self.sim.set_airframe(DomainRandomization.airframe(self._nominal_airframe, drawn))
        if "perception_strength" in drawn:
            self.backend.sampler.strength = drawn["perception_strength"]
        if "jitter_scale" in drawn:
            return DomainRandomization.jitter(self.scenario.config.jitter, drawn)
        return None

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        sim = self.sim
        if sim is None:
            raise RuntimeError("call reset() before render()")
        rgb = self._last_rgb
        if rgb is None:  # perception needed no image this step: render the view now, once
            pose = self.camera.pose(sim.drone.position, sim.drone.rotation)
            rgb, _ = self.render_view(pose, segmentation=False)
            self._last_rgb = rgb
        frame = upscale(rgb, 2)
        sd = self._sensor_data
        if sd is not None:
            locked_id = None if sd.locked is None else sd.locked.id
            for t in sd.tracks:
                if t.id != locked_id:
                    draw_box(frame, t.box_xywh_px, ROLE_COLORS["track"], str(t.id), scale=2)
            if sd.locked is not None:  # its id above the box, the lock label under it
                draw_box(
                    frame,
                    sd.locked.box_xywh_px,
                    ROLE_COLORS["locked"],
                    str(sd.locked.id),
                    thickness=2,
                    scale=2,
                    label_below="LOCK",
                )
        tr = self._truth
        if tr is not None:
            put_text(
                frame,
                f"t={sim.time:4.1f}s d={tr.distance_m:4.1f}m "
                f"bearing={math.degrees(tr.bearing_rad):+5.1f}deg lock={tr.locked_on}",
            )
        return frame

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()
            self.sim = None

    # ---- sensor accessor ----------------------------------------------------------------------
    def sensor_data(self) -> SensorData:
        """The latest LiDAR scan, odometry, fused estimate and tracks (no ground truth)."""
        if self._sensor_data is None:
            raise RuntimeError("call reset() before sensor_data()")
        return self._sensor_data

    # ---- internals --------------------------------------------------------------------------
    def _sense_and_observe(self, first: bool, action: np.ndarray | None = None) -> np.ndarray:
        cfg = self.config
        sim = self.sim
        rng = self._rng_sensors
        drone = sim.drone
        true_pose = self.camera.pose(drone.position, drone.rotation)

        rays = sim.client
        if cfg.ray_caster == "analytic":
            rays = self._ray_scene.update(sim.people)
        camera_lost, lidar_lost = self.sensor_faults.draw()
        t0 = time.perf_counter()
        odo = self.odometry.read(drone, rng)
        scan = self.lidar.scan(
            rays,
            drone.position,
            drone.rotation,
            rng,
            roi=self._lidar_roi(odo, 0.0 if first else sim.control_dt),
        )
        if lidar_lost:  # cast (the sensor's noise drawn as ever), then lost on the way
            scan = lost_scan(scan)
        self.timing["lidar"] += time.perf_counter() - t0

        t0 = time.perf_counter()
        rgb = None
        if self.backend.needs_image:  # render() draws the view only when it is called
            rgb, seg = self.render_view(true_pose)
            t1 = time.perf_counter()
            self.timing["render"] += t1 - t0
            gts = self.camera.ground_truth(sim.people, true_pose, seg)
        else:
            t1 = t0
            gts = self.camera.geometric_ground_truth(rays, sim.people, true_pose)
        t0 = time.perf_counter()
        self.timing["truth"] += t0 - t1
        self._last_rgb = rgb
        frame = Frame(sim.time, rgb, true_pose, gts)
        tracks, target_box = self._perceive(frame, camera_lost)
        self.timing["perception"] += time.perf_counter() - t0

        t0 = time.perf_counter()
        odo_pose = self.camera.pose(odo.position, odo.rotation)
        designation = target_box if self.lock.frame < cfg.lock.designation_frames else None
        locked = self.lock.select(tracks, self.fusion, odo_pose, scan.points, designation)
        estimate, applied = self.fusion.step(
            0.0 if first else sim.control_dt,
            None if locked is None else locked.box_xywh_px,
            odo_pose,
            scan.points,
        )
        if locked is not None:
            self.lock.report_measurement(applied)
        self.timing["fusion"] += time.perf_counter() - t0

        t0 = time.perf_counter()
        self._truth = truth_step(
            cfg, drone.position, sim.drone_yaw, sim.target.position, gts, tracks, locked,
            self._obstacle_distance(drone.position),
        )  # fmt: skip
        # With perception_latency_steps the policy and the planner get the result of k steps
        # earlier; the truth judges the lock as it is now.
        tracks, locked, estimate = self.sensor_faults.deliver((tracks, locked, estimate))
        self._sensor_data = SensorData(scan, odo, estimate, tracks, locked, odo_pose, sim.time)
        obs = self._observation(odo, estimate, locked, scan, action)
        self.timing["task"] += time.perf_counter() - t0
        return obs

    def render_view(self, pose, segmentation: bool = True):
        """The onboard camera's (rgb, segmentation) at ``pose`` in this env's world (the
        scenario's light, the analytic ground); what the perception, ``render()`` and the
        batched env's frames draw."""
        sim = self.sim
        return self.camera.render(
            sim.client,
            pose,
            self.scenario.light_direction,
            self.scenario.light_ambient,
            segmentation=segmentation,
            ground=sim.world.analytic_ground,
        )

    def _perceive(self, frame: Frame, camera_lost: bool) -> tuple[list[Track], np.ndarray | None]:
        """The tracks the lock, the fusion and the observation get this step, and the target's
        true visible box in the frame they come from (what the operator designates on). The
        backend steps on ``frame`` unless the frame was lost (then no tracks, no box). The
        single and the batched env share it."""
        if camera_lost:
            output: tuple[list[Track], np.ndarray | None] = ([], None)
        else:
            tracks = self.backend.update(frame)
            target_gt = next(g for g in frame.ground_truth if g.role == "target")
            output = (tracks, target_gt.visible_box)
        return output

    def _lidar_roi(self, odo: OdometryReading, dt: float) -> tuple[np.ndarray, float] | None:
        """Cone around where the fusion expects the target (full sensor density there).

        From the filter's prediction when it is initialised, else along the last locked box's
        ray; a ±1.0 m radius around the person. None when there is neither.
        """
        fusion = self.fusion
        origin = odo.position
        if fusion.initialized:
            target = fusion.kf.x[:3] + fusion.kf.x[3:] * dt
        elif self._sensor_data is not None and self._sensor_data.locked is not None:
            sd = self._sensor_data
            m = fusion.box_range_measurement(sd.locked.box_xywh_px, sd.camera_pose)
            if m is None:
                return None
            target = m.position
        else:
            return None
        d = target - origin
        dist = float(np.linalg.norm(d))
        if dist < 0.5:
            return None
        return d / dist, math.atan(1.0 / dist)

    def _observation(self, odo, estimate, locked, scan, action) -> np.ndarray:
        cfg = self.config
        dt = self.sim.control_dt
        w, h = cfg.camera_width, cfg.camera_height
        if locked is not None:
            x, y, bw, bh = locked.box_xywh_px
            box = np.array([(x + bw / 2) / w, (y + bh / 2) / h, bw / w, bh / h])
            score = locked.score
            self._time_since_seen = 0.0
            self._lock_time += dt
        else:
            box = np.zeros(4)
            score = 0.0
            self._time_since_seen += dt
            if self.lock.locked_id is None:
                self._lock_time = 0.0
        roll, pitch, yaw = euler_from_quat(odo.quaternion)
        r_yaw = yaw_frame_matrix(yaw)
        if estimate.initialized:
            rel = r_yaw.T @ (estimate.position - odo.position)
            vel = r_yaw.T @ estimate.velocity
            std = np.sqrt(np.clip(np.diag(estimate.covariance)[:3], 0, None))
        else:
            rel = vel = np.zeros(3)
            std = np.full(3, 10.0)
        parts = {
            "box": box,
            "box_score": score,
            "box_visible": float(locked is not None),
            "track_age": self._lock_time / 10.0,
            "time_since_seen": self._time_since_seen / 5.0,
            "target_rel_pos": rel,
            "target_vel": vel,
            "target_pos_std": std,
            "estimate_valid": float(estimate.initialized),
            "drone_vel": r_yaw.T @ odo.velocity,
            "roll_pitch": (roll, pitch),
            "yaw_rate": odo.body_rates[2],
            "altitude": odo.position[2],
            "lidar_sectors": lidar_sectors(
                scan.points, odo.position, yaw, cfg.lidar_sectors, cfg.lidar_sector_range_m
            ),
            "prev_action": np.zeros(4) if action is None else action,
        }
        return self.observation_layout.pack(parts)

    def _info(self, terms: dict[str, float]) -> dict:
        tr = self._truth
        return {
            "distance_m": tr.distance_m,
            "bearing_rad": tr.bearing_rad,
            "target_in_view": tr.target_in_view,
            "locked_is_target": tr.locked_is_target,
            "locked_on": tr.locked_on,
            "target_id_switches": self.task.id_switches,
            "collision": None if self.sim.collision is None else self.sim.collision.kind,
            "reward_terms": dict(terms),
            "success": self.task.success,
            "is_success": self.task.success,  # the name SB3's Monitor / EvalCallback read
            "time_s": self.sim.time,
            "obstacle_distance_m": tr.obstacle_distance_m,
        }


def check_reset_options(options: object) -> dict:
    """``reset``'s options as a dict: None, or a dict with keys from :data:`RESET_OPTIONS`;
    anything else raises naming it (``ConfigTypeError`` for a wrong type)."""
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise ConfigTypeError(
            f"reset options must be a dict (keys {list(RESET_OPTIONS)}) or None, "
            f"got {options!r} ({type(options).__name__})"
        )
    unknown = [k for k in options if k not in RESET_OPTIONS]
    if unknown:
        raise ValueError(f"unknown reset options {unknown}; accepted: {list(RESET_OPTIONS)}")
    seed = options.get("scenario_seed")
    if seed is not None:
        if not isinstance(seed, (int, np.integer)) or isinstance(seed, (bool, np.bool_)):
            raise ConfigTypeError(
                f"options['scenario_seed'] must be an int, got {seed!r} ({type(seed).__name__})"
            )
        if not 0 <= seed < 2**31:
            raise ValueError(f"options['scenario_seed'] must be in [0, 2**31), got {seed!r}")
    return dict(options)


def lidar_sectors(
    points: np.ndarray,
    origin: np.ndarray,
    yaw: float,
    n: int,
    max_range: float,
    band_m: float = 0.75,
) -> np.ndarray:
    """(n,) nearest horizontal distance per sector / ``max_range`` (1 = nothing within range).

    Points within ±``band_m`` of the drone's height; sector 0 is centred on the heading, CCW.
    """
    out = np.ones(n)
    if len(points) == 0:
        return out
    d = points - origin
    sel = np.abs(d[:, 2]) <= band_m
    if not sel.any():
        return out
    d = d[sel]
    rng = np.hypot(d[:, 0], d[:, 1])
    ang = (np.arctan2(d[:, 1], d[:, 0]) - yaw + np.pi / n) % (2 * np.pi)
    idx = np.minimum((ang / (2 * np.pi / n)).astype(int), n - 1)
    np.minimum.at(out, idx, np.minimum(rng / max_range, 1.0))
    return out


FollowEnv.__doc__ = FollowEnv.__doc__.replace(
    "{observation_table}",
    ObservationLayout(default_fields(16)).markdown_table().replace("\n", "\n    "),
)
