"""A native batched vector env: ``gymnasium.make_vec("jitgym/Follow-v1", num_envs=N)``.

:class:`FollowVectorEnv` steps N follow envs in one process. Each env keeps its own world
(scenario, PyBullet client for the rare exact contact query, perception backend, target lock,
fusion and task state, generators), built and reset by a :class:`FollowEnv` of its own, so a
reset is the single env's reset to the bit. What a step costs is batched:

* dynamics, motors, PX4-style cascade and disturbances of all N drones: one numba call over
  arrays (:func:`jitgym.sim.batched.step_drones`), the same equations and operation order as
  the single env's Python floats; collision queries go to PyBullet only for the outer-loop
  ticks where the drone's bounding sphere comes near an obstacle's or person's;
* the people of all N worlds: one numba call (:func:`jitgym.sim.batched.update_people`);
* LiDAR and visibility rays: the analytic caster of :mod:`jitgym.sensors.raycast` (the single
  env's ``ray_caster="analytic"``).

With a camera backend (:data:`CAMERA_PERCEPTION`) each env poses its people's PyBullet bodies,
renders its frame in its own client, reads the ground truth from the segmentation and steps
its own tracker, one call per env per step as in the single env; ``batch_encode=True`` encodes
the N frames in one network call instead (:func:`~jitgym.tracking.model.runtime.update_batch`;
the rest of each tracker's step per env), to float rounding.

Autoreset follows Gymnasium 1.x's default (next step): the step after an env's episode ended
returns that env's reset observation with reward 0, not terminated, not truncated, and the reset
info. Env ``i``'s episodes are seeded from ``seed + i`` (``reset(seed=s)``) as
``SyncVectorEnv`` seeds its envs, so episode k of env ``i`` is episode k of a single env reset
with ``seed + i`` (and ``ray_caster="analytic"``). An episode is truncated at the env's
``episode_s`` or after ``max_episode_steps`` steps, whichever comes first (as
``gymnasium.make(..., max_episode_steps=k)`` does for the single env).
"""

from __future__ import annotations

import math
import time

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from jitgym.envs import vector_kernels as K
from jitgym.envs.config import ConfigTypeError
from jitgym.envs.follow_env import STAGES, FollowEnv, SensorData, lost_scan
from jitgym.envs.task import truth_step
from jitgym.perception.fusion import TargetEstimate
from jitgym.sensors.lidar import LidarScan
from jitgym.sim import batched as B
from jitgym.sim.frames import yaw_frame_matrix
from jitgym.types import Frame, PersonGroundTruth

IMAGE_FREE_PERCEPTION = ("oracle", "jittrack-pem", "motr-baseline-pem", "pem")
"""Image-free perception backends the batched env runs (they read the image-free ground
truth of the batched visibility rays)."""

CAMERA_PERCEPTION = ("jittrack", "motr-baseline")
"""Camera perception backends the batched env runs: each env renders its own frame in its own
PyBullet client and steps its own tracker on it, as the single env does."""

_SOURCES = {K.SRC_LIDAR: "lidar", K.SRC_BOX: "box", K.SRC_NONE: "none"}

CONTACT_MARGIN_M = 0.25
"""Extra distance at which a drone's bounding sphere near an obstacle's or person's asks
PyBullet for the exact contact (Bullet reports penetration only; this only has to be > 0)."""


class FollowVectorEnv(VectorEnv):
    """N ``Follow-v0`` envs stepped as one batch (see the module docstring)."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        batch_encode: bool = False,
        **kwargs,
    ):
        if not (isinstance(num_envs, int) and num_envs >= 1):
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        if max_episode_steps is not None and not (
            isinstance(max_episode_steps, int) and max_episode_steps >= 1
        ):
            raise ValueError(
                f"max_episode_steps must be None or an int >= 1, got {max_episode_steps!r}"
            )
        if kwargs.get("render_mode") is not None:
            raise ValueError("the batched vector env does not render; use render_mode=None")
        kwargs.setdefault("perception", "jittrack")
        perception = kwargs["perception"]
        if not isinstance(perception, str) or perception not in (
            *IMAGE_FREE_PERCEPTION,
            *CAMERA_PERCEPTION,
        ):
            raise ValueError(
                f"the batched vector env runs the image-free perception backends "
                f"{list(IMAGE_FREE_PERCEPTION)} and the camera backends "
                f"{list(CAMERA_PERCEPTION)}; got perception={perception!r} (use "
                "vectorization_mode='sync' for other backends)"
            )
        if not isinstance(batch_encode, bool):
            raise ConfigTypeError(f"batch_encode must be a bool, got {batch_encode!r}")
        if batch_encode and perception not in CAMERA_PERCEPTION:
            raise ValueError(
                f"batch_encode=True encodes the camera trackers' frames in one call; it needs "
                f"perception in {list(CAMERA_PERCEPTION)}, got perception={perception!r}"
            )
        self.batch_encode = batch_encode
        """Encode the N frames in one network call (the trackers' other steps per env)."""
        ray_caster = kwargs.pop("ray_caster", "analytic")
        if ray_caster != "analytic":
            raise ValueError(f"the batched vector env casts rays analytically, got {ray_caster!r}")
        self.num_envs = num_envs
        self.max_episode_steps = max_episode_steps
        self.envs = [FollowEnv(ray_caster="analytic", **kwargs) for _ in range(num_envs)]
        e0 = self.envs[0]
        self.config = e0.config
        self.observation_layout = e0.observation_layout
        self.single_observation_space = e0.observation_space
        self.single_action_space = e0.action_space
        self._dict_obs = self.config.observation_mode == "dict"
        self._obs_shape = (num_envs, self.observation_layout.size)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.render_mode = None
        self.spec = None
        self._action_scale = np.array(self.config.action_limits.scale)
        self.timing = dict.fromkeys(STAGES, 0.0)
        # Airframe constants, one row per env (rows differ only with domain randomisation).
        self._params: np.ndarray | None = None
        self._airframe_varies = self.config.domain_randomization.airframe_varies
        n = num_envs
        self._state = np.zeros((n, B.STATE_COLS))
        self._dist = np.zeros((n, B.DIST_COLS))
        self._elapsed = np.zeros(n, dtype=np.int64)
        self._autoreset = np.zeros(n, dtype=bool)
        self._seeded = False
        self._people_dirty = True
        self._points = np.zeros((0, 0, 3), dtype=np.float32)
        self._roi_index = np.zeros((0, 0), dtype=np.int32)
        self._fq: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._fusion_consts: np.ndarray | None = None
        self._fusion_state = np.zeros(4)
        self._fusion_scratch = np.empty((0, 4))
        self._no_box = np.zeros(4, dtype=np.float32)
        self._obs_kernel = tuple(self.observation_layout.names()) == K.OBS_FIELDS
        self._camera = bool(e0.backend.needs_image)  # every env runs the same backend
        kk = self.envs[0].camera.K
        self._intr = np.array([kk[0, 0], kk[1, 1], kk[0, 2], kk[1, 2]], dtype=np.float64)

    # ---- reset ----------------------------------------------------------------------------
    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        super().reset(seed=seed if isinstance(seed, int) else None)
        n = self.num_envs
        if seed is None:
            seeds = [None] * n
        elif isinstance(seed, int):
            seeds = [seed + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed must be an int or a list of {n} values, got {seed!r}")
        if options is None:
            options = {}
        if not isinstance(options, dict):
            raise ConfigTypeError(
                f"reset options must be a dict or None, got {options!r} ({type(options).__name__})"
            )
        mask = options.get("reset_mask")
        if mask is not None and np.shape(mask) != (n,):
            raise ValueError(f"options['reset_mask'] must have shape ({n},), got {mask!r}")
        env_options = {k: v for k, v in options.items() if k != "reset_mask"}
        obs = np.zeros(self._obs_shape, dtype=np.float32)
        infos: dict = {}
        ids = range(n) if mask is None else np.nonzero(np.asarray(mask))[0]
        for i in ids:
            o, info = self._reset_one(int(i), seeds[i], env_options)
            obs[i] = o
            infos = self._add_info(infos, info, int(i))
        if mask is not None:
            for i in range(n):
                if not mask[i]:
                    obs[i] = self._last_obs[i]
        self._last_obs = obs.copy()
        self._autoreset[:] = False if mask is None else self._autoreset & ~np.asarray(mask)
        return self._observations(obs), infos

    def _observations(self, obs: np.ndarray) -> np.ndarray | dict[str, np.ndarray]:
        """(N, size) observations as ``observation_mode`` has them (a dict of (N, field size)
        arrays, or the array)."""
        return self.observation_layout.unpack(obs) if self._dict_obs else obs

    def _reset_one(self, i: int, seed, options):
        env = self.envs[i]
        obs, info = env.reset(seed=seed, options=options or None)
        if self._dict_obs:
            obs = np.concatenate([obs[name] for name in self.observation_layout.names()])
        sim = env.sim
        if self._params is None or self._airframe_varies:
            cfg = sim.config
            row = B.pack_params(
                cfg.quadrotor, cfg.cascade, cfg.crash_impact_speed_mps, cfg.crash_tilt_deg
            )
            if self._params is None:
                self._params = np.tile(row, (self.num_envs, 1))
            self._params[i] = row
            self._outer = cfg.cascade.outer_decimation
            self._n_sub = sim.decimation
            self._physics_dt = sim.physics_dt
        B.state_from_objects(self._state[i], sim.drone, sim.controller, sim.disturbance, sim)
        B.disturbance_row(self._dist[i], sim.disturbance)
        self._elapsed[i] = 0
        self._people_dirty = True
        return obs, info

    def _build_people(self) -> None:
        """Person and polyline tables of every world (after any reset)."""
        people, polys, wps, cums = [], [], [], []
        first = np.zeros(self.num_envs, dtype=np.int64)
        count = np.zeros(self.num_envs, dtype=np.int64)
        off = 0
        poly_index: dict[int, int] = {}

        def polyline(path) -> int:
            nonlocal off
            key = id(path)
            if key not in poly_index:
                poly_index[key] = len(polys)
                k = len(path.waypoints)
                polys.append([off, k, path.speed, path.length, path._last_heading])
                wps.append(path.waypoints)
                cums.append(path._cum)
                off += k
            return poly_index[key]

        from jitgym.sim.people import CrossingPath

        self._person_objs = []
        for i, env in enumerate(self.envs):
            ps = env.sim.people if env.sim is not None else []
            first[i] = len(people)
            count[i] = len(ps)
            for p in ps:
                row = np.zeros(B.PERSON_COLS)
                path = p.path
                if isinstance(path, CrossingPath):
                    row[B.PP_KIND] = 1.0
                    row[B.PP_POLY] = polyline(path.base)
                    row[B.PP_ALONG] = path.along
                    row[B.PP_AMP] = path.amplitude
                    row[B.PP_LAT] = path.lateral_speed
                    row[B.PP_PHASE] = path.phase
                else:
                    row[B.PP_POLY] = polyline(path)
                row[B.PP_GAIT] = p.gait_phase
                row[B.PP_LEG] = p.appearance.leg_length
                row[B.PP_POS : B.PP_POS + 3] = p.position
                row[B.PP_VEL : B.PP_VEL + 3] = p.velocity
                row[B.PP_HEADING] = p.heading
                row[B.PP_SWING] = p.swing
                people.append(row)
                self._person_objs.append(p)
        self._people = np.array(people, dtype=np.float64).reshape(-1, B.PERSON_COLS)
        self._polys = np.array(polys, dtype=np.float64).reshape(-1, B.POLY_COLS)
        self._wp = np.vstack(wps) if wps else np.zeros((0, 2))
        self._cum = np.concatenate(cums) if cums else np.zeros(0)
        self._pfirst, self._pcount = first, count
        # Collision bounding spheres: obstacles (static) then people (moved every step).
        self._build_collision_groups()
        self._build_scene()
        self._people_dirty = False

    def _build_collision_groups(self) -> None:
        groups = []
        start = np.zeros(self.num_envs, dtype=np.int64)
        cnt = np.zeros(self.num_envs, dtype=np.int64)
        self._cg_people = []  # (row in groups, person row) pairs
        from jitgym.sensors.raycast import obstacle_prims, pack_groups

        for i, env in enumerate(self.envs):
            start[i] = len(groups)
            if env.sim is None:
                continue
            obs_rows = obstacle_prims(env.scenario.obstacles, env.sim.world.obstacle_ids)
            if obs_rows:
                _, g = pack_groups(obs_rows)
                for row in g:
                    groups.append([row[2], row[3], row[4], row[5]])
            for j in range(self._pfirst[i], self._pfirst[i] + self._pcount[i]):
                self._cg_people.append((len(groups), j))
                groups.append([0.0, 0.0, 0.0, 0.0])
            cnt[i] = len(groups) - start[i]
        self._cgroups = np.array(groups, dtype=np.float64).reshape(-1, 4)
        self._cg_start, self._cg_count = start, cnt
        self._cg_rows = np.array([g for g, _ in self._cg_people], dtype=np.int64)
        self._cg_person = np.array([j for _, j in self._cg_people], dtype=np.int64)
        # A person's collision shapes lie within 1.2 body heights of the point 1 m above the
        # feet (the figure is 1.55-2.0 m tall; arms and legs swing within it).
        heights = np.array(
            [p.appearance.height_m for p in self._person_objs], dtype=np.float64
        ).reshape(-1)
        self._cg_radius = 1.2 * heights[self._cg_person] if len(self._cg_person) else np.zeros(0)

    def _update_person_groups(self) -> None:
        if len(self._cg_rows) == 0:
            return
        pos = self._people[self._cg_person, B.PP_POS : B.PP_POS + 3]
        self._cgroups[self._cg_rows, 0:2] = pos[:, 0:2]
        self._cgroups[self._cg_rows, 2] = 1.0
        self._cgroups[self._cg_rows, 3] = self._cg_radius

    # ---- step -----------------------------------------------------------------------------
    def step(self, actions):
        n = self.num_envs
        actions = np.asarray(actions, dtype=np.float32).reshape(n, -1)
        if actions.shape != (n, 4):
            raise ValueError(f"actions must have shape ({n}, 4), got {np.shape(actions)}")
        if self._people_dirty:
            self._build_people()
        obs = np.zeros(self._obs_shape, dtype=np.float32)
        rewards = np.zeros(n, dtype=np.float64)
        terms = np.zeros(n, dtype=bool)
        truncs = np.zeros(n, dtype=bool)
        env_infos: list[tuple[int, dict]] = []
        resetting = self._autoreset.copy()
        active = ~resetting
        a = np.clip(np.nan_to_num(actions, nan=0.0), -1.0, 1.0)
        cmd = a.astype(np.float64) * self._action_scale
        t0 = time.perf_counter()
        # Times of the people's current poses (the start of this control period).
        t_prev = self._state[:, B.TIME].copy()
        self._command_velocity(active, cmd)
        gusts = self._draw_gusts(active)
        self._update_person_groups()
        cand = np.zeros((n, 8, 8))
        cand_n = np.zeros(n, dtype=np.int64)
        event = np.zeros((n, 2), dtype=np.int64)
        if self._airframe_varies:  # each drone has its own constants: one call per drone
            groups = [slice(i, i + 1) for i in np.nonzero(active)[0]]
        else:
            groups = [slice(0, n)]
        for rows in groups:
            B.step_drones(
                self._state[rows],
                self._dist[rows],
                self._params[rows.start],
                active[rows],
                self._n_sub,
                self._physics_dt,
                self._outer,
                gusts[rows],
                self._cgroups,
                self._cg_start[rows],
                self._cg_count[rows],
                CONTACT_MARGIN_M,
                cand[rows],
                cand_n[rows],
                event[rows],
            )
        B.update_people(
            self._people,
            self._polys,
            self._wp,
            self._cum,
            self._pfirst,
            self._pcount,
            self._state[:, B.TIME],
            active,
        )
        for i in np.nonzero(active)[0]:
            self._sync_to_objects(int(i), t_prev[i], cand[i], int(cand_n[i]), event[i])
        self.timing["physics"] += time.perf_counter() - t0
        sensed = self._sense(active)
        if self.batch_encode:
            self._perceive_batch(active, sensed)

        for i in range(n):
            env = self.envs[i]
            if resetting[i]:
                o, info = self._reset_one(i, None, None)
                obs[i] = o
                env_infos.append((i, info))
                continue
            ai = a[i]
            o = self._observe_one(i, ai, sensed)
            r, term, trunc, info = env._finish_step(ai)
            self._elapsed[i] += 1
            if self.max_episode_steps is not None and self._elapsed[i] >= self.max_episode_steps:
                trunc = True
            obs[i] = o
            rewards[i] = r
            terms[i] = term
            truncs[i] = trunc
            env_infos.append((i, info))
        infos = self._batch_infos(env_infos)
        if self._people_dirty:
            self._build_people()
        self._autoreset = terms | truncs
        self._last_obs = obs
        return self._observations(obs), rewards, terms, truncs, infos

    def _batch_infos(self, env_infos: list[tuple[int, dict]]) -> dict:
        """What ``VectorEnv._add_info`` builds from the envs' infos added in this order (the
        same keys, key order, masks, dtypes and values), one array per key."""
        n = self.num_envs
        by_key: dict[str, list[tuple[int, object]]] = {}
        for i, info in env_infos:
            for key, value in info.items():
                by_key.setdefault(key, []).append((i, value))
        out: dict = {}
        for key, items in by_key.items():
            first = items[0][1]
            if isinstance(first, dict):
                array = self._batch_infos([(i, v) for i, v in items])
            else:
                if key == "final_obs":
                    array = np.full(n, fill_value=None, dtype=object)
                elif type(first) in (int, float, bool) or issubclass(type(first), np.number):
                    array = np.zeros(n, dtype=type(first))
                elif isinstance(first, np.ndarray):
                    array = np.zeros((n, *first.shape), dtype=first.dtype)
                else:
                    array = np.full(n, fill_value=None, dtype=object)
                for i, v in items:
                    array[i] = v
            mask = np.zeros(n, dtype=np.bool_)
            for i, _ in items:
                mask[i] = True
            out[key] = array
            out[f"_{key}"] = mask
        return out

    # ---- sensing --------------------------------------------------------------------------
    def _build_scene(self) -> None:
        """Primitive tables of every world: obstacles (static), then 6 rows per person."""
        from jitgym.sensors.raycast import GROUP_COLS, PRIM_COLS, obstacle_prims, pack_groups

        prims, groups = [], []
        gstart = np.zeros(self.num_envs, dtype=np.int64)
        gcount = np.zeros(self.num_envs, dtype=np.int64)
        ground = np.full(self.num_envs, -1, dtype=np.int64)
        n_people = len(self._person_objs)
        prim_of = np.zeros(n_people, dtype=np.int64)
        group_of = np.zeros(n_people, dtype=np.int64)
        env_of = np.zeros(n_people, dtype=np.int64)
        for i, env in enumerate(self.envs):
            gstart[i] = len(groups)
            if env.sim is None:
                continue
            ground[i] = env.sim.world.ground_id
            for rows in obstacle_prims(env.scenario.obstacles, env.sim.world.obstacle_ids):
                _, g = pack_groups([rows])
                g[0, 0] = len(prims)
                prims.extend(rows)
                groups.append(g[0])
            for j in range(self._pfirst[i], self._pfirst[i] + self._pcount[i]):
                prim_of[j] = len(prims)
                group_of[j] = len(groups)
                env_of[j] = i
                prims.extend([np.zeros(PRIM_COLS)] * K.PRIMS_PER_PERSON)
                groups.append(np.zeros(GROUP_COLS))
            gcount[i] = len(groups) - gstart[i]
        self._prims = np.array(prims, dtype=np.float64).reshape(-1, PRIM_COLS)
        self._groups = np.array(groups, dtype=np.float64).reshape(-1, GROUP_COLS)
        self._gstart, self._gcount, self._ground = gstart, gcount, ground
        self._prim_of, self._group_of, self._env_of = prim_of, group_of, env_of
        self._apps = np.array(
            [K.appearance_row(p.appearance) for p in self._person_objs], dtype=np.float64
        ).reshape(-1, K.APP_COLS)
        self._bodies = np.array([p.body_id for p in self._person_objs], dtype=np.int64)
        self._truth = np.zeros((n_people, K.TRUTH_COLS))

    def _sense(self, active: np.ndarray) -> dict:
        """LiDAR scans and ray-tested visibility of every active world (odometry and the
        range noise drawn per env, in the single env's order)."""
        t0 = time.perf_counter()
        n = self.num_envs
        e0 = self.envs[0]
        lcfg = e0.lidar.config
        pos = self._state[:, B.POS : B.POS + 3]
        rot = np.zeros((n, 3, 3))
        roi = np.zeros((n, 5))
        odos = [None] * n
        scan_start = np.zeros(n, dtype=np.int64)
        for i in np.nonzero(active)[0]:
            env = self.envs[i]
            drone = env.sim.drone
            rot[i] = drone.rotation
            odo = env.odometry.read(drone, env._rng_sensors)
            odos[i] = odo
            r = env._lidar_roi(odo, env.sim.control_dt)
            if r is not None:
                roi[i, 0:3] = r[0]
                roi[i, 3] = np.cos(r[1])
                roi[i, 4] = 1.0
            li = env.lidar
            scan_start[i] = (li._scan_index * lcfg.rays_per_scan) % lcfg.pattern_size
            li._scan_index += 1
        counts = np.zeros(n, dtype=np.int64)
        if self._roi_index.shape != (n, lcfg.pattern_size):
            self._roi_index = np.zeros((n, lcfg.pattern_size), dtype=np.int32)
        K.roi_counts(e0.lidar.pattern, rot, roi, counts, active, self._roi_index)
        total = counts + lcfg.rays_per_scan
        noise_start = np.zeros(n, dtype=np.int64)
        noise_start[1:] = np.cumsum(np.where(active, total, 0))[:-1]
        noise = np.zeros(int(np.where(active, total, 0).sum()))
        if lcfg.range_noise_std_m > 0:
            for i in np.nonzero(active)[0]:
                k = noise_start[i]
                noise[k : k + total[i]] = self.envs[i]._rng_sensors.normal(
                    0.0, lcfg.range_noise_std_m, size=int(total[i])
                )
        K.update_person_prims(
            self._people,
            self._apps,
            self._bodies,
            self._prims,
            self._groups,
            self._prim_of,
            self._group_of,
            active,
            self._env_of,
        )
        nmax = lcfg.rays_per_scan + lcfg.pattern_size
        if self._points.shape[:2] != (n, nmax):
            self._points = np.zeros((n, nmax, 3), dtype=np.float32)
        npoints = np.zeros(n, dtype=np.int64)
        K.lidar_scans(
            e0.lidar.pattern,
            pos,
            rot,
            np.array(lcfg.mount_offset_m, dtype=np.float64),
            scan_start,
            lcfg.rays_per_scan,
            counts,
            self._roi_index,
            noise,
            noise_start,
            lcfg.max_range_m,
            lcfg.blind_zone_m,
            self._prims,
            self._groups,
            self._gstart,
            self._gcount,
            self._ground,
            self._points,
            npoints,
            active,
        )
        t1 = time.perf_counter()
        lens = np.zeros((n, 3))
        rcam = np.zeros((n, 3, 3))
        poses = [None] * n
        for i in np.nonzero(active)[0]:
            env = self.envs[i]
            pose = env.camera.pose(env.sim.drone.position, rot[i])
            poses[i] = pose
            lens[i] = pose.position
            rcam[i] = pose.rotation
        if self._camera:  # the truth comes from each env's rendered segmentation
            self.timing["lidar"] += t1 - t0
            return {"odo": odos, "pose": poses, "npoints": npoints}
        cc = e0.camera.config
        kk = e0.camera.K
        K.geometric_truth(
            self._people,
            self._apps,
            self._bodies,
            self._pfirst,
            self._pcount,
            lens,
            rcam,
            np.array([kk[0, 0], kk[1, 1], kk[0, 2], kk[1, 2]]),
            cc.width,
            cc.height,
            cc.near_m,
            self._prims,
            self._groups,
            self._gstart,
            self._gcount,
            self._ground,
            self._truth,
            active,
        )
        t2 = time.perf_counter()
        self.timing["lidar"] += t1 - t0
        self.timing["truth"] += t2 - t1
        return {
            "odo": odos,
            "pose": poses,
            "npoints": npoints,
            "truth_rows": self._truth.tolist(),
            "truth32": self._truth.astype(np.float32),
        }

    def _observe_one(self, i: int, action: np.ndarray, sensed: dict) -> np.ndarray:
        """The rest of FollowEnv._sense_and_observe for env i, on the batched sensing."""
        env = self.envs[i]
        cfg = env.config
        sim = env.sim
        t0 = time.perf_counter()
        given = sensed.get("perceived")  # batch_encode: this step's frames already tracked
        if given is None:
            camera_lost, lidar_lost = env.sensor_faults.draw()
        else:
            camera_lost, lidar_lost, frame, new_tracks = given[i]
        odo = sensed["odo"][i]
        true_pose = sensed["pose"][i]
        pts = self._points[i, : sensed["npoints"][i]].copy()
        scan = LidarScan(None, pts, np.zeros(0, np.int32), np.zeros(0, np.float32), pts[:0])
        if lidar_lost:  # cast with the others (its noise drawn as ever), then lost
            scan = lost_scan(scan)
            pts = scan.points
        render_s = 0.0  # in env.timing["render"], not in its "truth"
        if given is not None:
            gts = frame.ground_truth
        elif self._camera:
            frame, render_s = self._render_frame(env, true_pose)
            gts = frame.ground_truth
        else:
            gts = self._geometric_truth(i, sensed)
            frame = Frame(sim.time, None, true_pose, gts)
        t1 = time.perf_counter()
        if given is None:
            tracks, target_box = env._perceive(frame, camera_lost)
        else:  # FollowEnv._perceive on the tracks update_batch returned
            target = next(g for g in gts if g.role == "target")
            tracks, target_box = ([], None) if camera_lost else (new_tracks, target.visible_box)
        t2 = time.perf_counter()
        odo_pose = env.camera.pose(odo.position, odo.rotation)
        designation = target_box if env.lock.frame < cfg.lock.designation_frames else None
        locked = env.lock.select(tracks, env.fusion, odo_pose, scan.points, designation)
        estimate, applied = self._fusion_step(
            env.fusion,
            sim.control_dt,
            None if locked is None else locked.box_xywh_px,
            odo_pose,
            scan.points,
        )
        if locked is not None:
            env.lock.report_measurement(applied)
        t3 = time.perf_counter()
        env._truth = truth_step(
            cfg, sim.drone.position, sim.drone_yaw, sim.target.position, gts, tracks, locked,
            env._obstacle_distance(sim.drone.position),
        )  # fmt: skip
        tracks, locked, estimate = env.sensor_faults.deliver((tracks, locked, estimate))
        env._sensor_data = SensorData(scan, odo, estimate, tracks, locked, odo_pose, sim.time)
        obs = self._observation(env, odo, estimate, locked, pts, action)
        t4 = time.perf_counter()
        tm = env.timing
        tm["truth"] += t1 - t0 - render_s
        tm["perception"] += t2 - t1
        tm["fusion"] += t3 - t2
        tm["task"] += t4 - t3
        return obs

    def _perceive_batch(self, active: np.ndarray, sensed: dict) -> None:
        """``batch_encode``: the fault draws and frames of every active env, then their
        trackers' steps with the frames encoded in one network call
        (:func:`~jitgym.tracking.model.runtime.update_batch`); what each env's
        :meth:`_observe_one` reads (``sensed["perceived"]``)."""
        from jitgym.tracking.model.runtime import update_batch

        given: dict[int, list] = {}
        for i in np.nonzero(active)[0]:
            env = self.envs[i]
            t0 = time.perf_counter()
            camera_lost, lidar_lost = env.sensor_faults.draw()
            frame, render_s = self._render_frame(env, sensed["pose"][i])
            env.timing["truth"] += time.perf_counter() - t0 - render_s
            given[int(i)] = [camera_lost, lidar_lost, frame, []]
        stepped = [i for i, g in given.items() if not g[0]]  # a lost frame steps no tracker
        if stepped:
            t0 = time.perf_counter()
            trackers = [self.envs[i].backend.tracker for i in stepped]
            frames = [given[i][2].rgb for i in stepped]
            for i, tracks in zip(stepped, update_batch(trackers, frames), strict=True):
                given[i][3] = tracks
            share = (time.perf_counter() - t0) / len(stepped)
            for i in stepped:
                self.envs[i].timing["perception"] += share
        sensed["perceived"] = given

    def _render_frame(self, env: FollowEnv, pose) -> tuple[Frame, float]:
        """Env ``env``'s onboard frame and its ground truth from the segmentation, as the single
        env makes them when its backend needs the image: the people's PyBullet bodies posed at
        the step's state (the batched step moves only their objects), the frame rendered in the
        env's own client. Returns the frame and the render's seconds."""
        sim = env.sim
        t0 = time.perf_counter()
        sim.world.pose_people()
        rgb, seg = env.render_view(pose)
        render_s = time.perf_counter() - t0
        env.timing["render"] += render_s
        gts = env.camera.ground_truth(sim.people, pose, seg)
        env._last_rgb = rgb
        return Frame(sim.time, rgb, pose, gts), render_s

    def _geometric_truth(self, i: int, sensed: dict) -> list[PersonGroundTruth]:
        """Env i's per-person truth from the batched visibility rays (the image-free path)."""
        gts = []
        rows, boxes = sensed["truth_rows"], sensed["truth32"]
        for j in range(self._pfirst[i], self._pfirst[i] + self._pcount[i]):
            t = rows[j]
            p = self._person_objs[j]
            if not t[K.T_HAS_VIS] and p.role != "target":
                # Image-free backends read only people with a box (visibility > 0; the full
                # box exists only then); the task reads the target's row.
                continue
            b = boxes[j]  # float32 views of this step's truth (a fresh array every step)
            gts.append(
                PersonGroundTruth(
                    p.body_id,
                    p.role,
                    b[K.T_VISBOX : K.T_VISBOX + 4] if t[K.T_HAS_VIS] else None,
                    b[K.T_FULL : K.T_FULL + 4] if t[K.T_HAS_FULL] else None,
                    b[K.T_BOX3D : K.T_BOX3D + 4] if t[K.T_HAS_BOX3D] else None,
                    t[K.T_VIS],
                    t[K.T_DEPTH],
                )
            )
        return gts

    def _observation(self, env, odo, estimate, locked, points, action) -> np.ndarray:
        """FollowEnv._observation for env i: its bookkeeping here, the vector in one numba
        call (:func:`~jitgym.envs.vector_kernels.observation_row`)."""
        if not self._obs_kernel:
            return env._observation(odo, estimate, locked, env._sensor_data.lidar, action)
        cfg = self.config
        dt = env.sim.control_dt
        if locked is not None:
            env._time_since_seen = 0.0
            env._lock_time += dt
        else:
            env._time_since_seen += dt
            if env.lock.locked_id is None:
                env._lock_time = 0.0
        out = np.empty(self.observation_layout.size, dtype=np.float32)
        layout = self.observation_layout
        K.observation_row(
            out,
            layout.low,
            layout.high,
            self._no_box if locked is None else locked.box_xywh_px,
            locked is not None,
            0.0 if locked is None else locked.score,
            env._lock_time,
            env._time_since_seen,
            estimate.initialized,
            np.concatenate((estimate.position, estimate.velocity)),  # the delivered state
            estimate.covariance,
            odo.position,
            odo.velocity,
            odo.quaternion,
            odo.body_rates,
            points,
            len(points),
            np.asarray(action, dtype=np.float64),
            cfg.lidar_sectors,
            cfg.lidar_sector_range_m,
            0.75,
            cfg.camera_width,
            cfg.camera_height,
        )
        return out

    def _fusion_step(self, fusion, dt, box, pose, points):
        """TargetFusion.step in one numba call (:func:`~jitgym.envs.vector_kernels.fusion_step`):
        the prediction with F and Q built once per dt as TargetFusion.predict builds them, the
        box's measurements, the choice, the gate and filterpy's update; the filter's x and P
        are written back, so the lock and the LiDAR's region of interest read the same state."""
        fq = self._fq.get(dt)
        if fq is None:  # as TargetFusion.predict builds them
            from filterpy.common import Q_discrete_white_noise

            cfg = fusion.config
            f = np.eye(6)
            f[:3, 3:] = np.eye(3) * dt
            q = np.zeros((6, 6))
            for axis, std in enumerate((cfg.accel_std_xy, cfg.accel_std_xy, cfg.accel_std_z)):
                idx = [axis, axis + 3]
                q[np.ix_(idx, idx)] = Q_discrete_white_noise(dim=2, dt=dt, var=std**2)
            self._fq[dt] = fq = (f, q)
        if self._fusion_consts is None:
            self._fusion_consts = K.fusion_consts(fusion.config)
        kf = fusion.kf
        st = self._fusion_state
        st[0] = float(fusion.initialized)
        st[1] = fusion.time_since_update
        x = np.array(kf.x, dtype=np.float64)
        p = np.array(kf.P, dtype=np.float64)
        if len(points) > len(self._fusion_scratch):
            self._fusion_scratch = np.empty((len(points), 4))
        K.fusion_step(
            st,
            x,
            p,
            fq[0],
            fq[1],
            float(kf._alpha_sq),
            dt,
            box is not None,
            self._no_box if box is None else box,
            pose.position,
            pose.rotation,
            self._intr,
            points,
            len(points),
            self._fusion_consts,
            self._fusion_scratch,
        )
        fusion.initialized = bool(st[0])
        fusion.time_since_update = float(st[1])
        src = int(st[3])
        if src != K.SRC_KEEP:
            fusion.last_source = _SOURCES[src]
        kf.x, kf.P = x, p
        estimate = TargetEstimate(
            fusion.initialized,
            x[:3].copy(),
            x[3:].copy(),
            p.copy(),
            fusion.time_since_update,
            fusion.last_source,
        )
        return estimate, bool(st[2])

    def _command_velocity(self, active: np.ndarray, cmd: np.ndarray) -> None:
        """Simulator.command_velocity_body for each active drone, with the single env's numpy
        matrix product (its rounding is BLAS's, which a scalar loop does not reproduce)."""
        st = self._state
        for i in np.nonzero(active)[0]:
            x, y, z, w = st[i, B.QUAT : B.QUAT + 4].tolist()
            yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
            f, left, up, yaw_rate = cmd[i].tolist()
            st[i, B.VEL_TARGET : B.VEL_TARGET + 3] = yaw_frame_matrix(yaw) @ np.array([f, left, up])
            st[i, B.YAW_RATE_SP] = yaw_rate

    def _draw_gusts(self, active: np.ndarray) -> np.ndarray:
        n_sub, outer = self._n_sub, self._outer
        max_ticks = -(-n_sub // outer) + 1
        gusts = np.zeros((self.num_envs, 3 * max_ticks))
        for i in np.nonzero(active)[0]:
            d = self._dist[i]
            if d[B.D_ACTIVE] and d[B.D_GUST_STD] > 0:
                ticks = B.gust_ticks(int(self._state[i, B.COUNTER]), n_sub, outer)
                rng = self.envs[i].sim.disturbance.rng
                for k in range(ticks):
                    gusts[i, 3 * k : 3 * k + 3] = rng.standard_normal(3)
        return gusts

    def _sync_to_objects(self, i: int, t_prev: float, cand, cand_n: int, event) -> None:
        """Write drone i's new state, the collision and the people's poses into env i's
        objects (what the sensing and task read)."""
        env = self.envs[i]
        sim = env.sim
        s = self._state[i]
        if cand_n or event[0]:
            if sim.collision is None:
                self._resolve_collision(i, t_prev, cand, cand_n, event)
        st = sim.drone.state
        st.position = s[B.POS : B.POS + 3].tolist()
        st.velocity = s[B.VEL : B.VEL + 3].tolist()
        st.quaternion = s[B.QUAT : B.QUAT + 4].tolist()
        st.body_rates = s[B.RATES : B.RATES + 3].tolist()
        sim.time = float(s[B.TIME])
        for j in range(self._pfirst[i], self._pfirst[i] + self._pcount[i]):
            row = self._people[j]
            p = self._person_objs[j]
            p.position = row[B.PP_POS : B.PP_POS + 3].copy()
            p.velocity = row[B.PP_VEL : B.PP_VEL + 3].copy()
            p.heading = float(row[B.PP_HEADING])
            p.swing = float(row[B.PP_SWING])
            p._parts = None

    def _resolve_collision(self, i: int, t_prev: float, cand, cand_n: int, event) -> None:
        from jitgym.sim.simulator import CollisionEvent

        env = self.envs[i]
        sim = env.sim
        world = sim.world
        kind = None
        if cand_n:
            for p in sim.people:  # the poses the people had during this control period
                p.update(t_prev)
            world.pose_people()
            limit = event[1] if event[0] else cand_n
            for k in range(int(limit)):
                hits = world.drone_contacts(cand[k, 0:3].tolist(), cand[k, 3:7].tolist())
                if hits:
                    kind = CollisionEvent(float(cand[k, 7]), hits[0], world.body_name(hits[0]))
                    break
        if kind is None and event[0]:
            t = float(self._state[i, B.TIME])
            kind = (
                CollisionEvent(t, world.ground_id, "ground")
                if event[0] == 1
                else CollisionEvent(t, -1, "flip")
            )
        if kind is not None:
            sim.collision = kind
            self._state[i, B.COLLIDED] = 1.0

    def sensor_data(self, i: int):
        """Env ``i``'s latest sensor data (:meth:`FollowEnv.sensor_data`: LiDAR points, odometry,
        the fused estimate, tracks, the locked track; no ground truth), for policies such as the
        planner that read the sensors rather than the observation."""
        return self.envs[i].sensor_data()

    def close_extras(self, **kwargs) -> None:
        for env in self.envs:
            env.close()


def make_vector_env(num_envs: int = 1, **kwargs) -> FollowVectorEnv:
    """The ``vector_entry_point`` of the registered ids."""
    return FollowVectorEnv(num_envs=num_envs, **kwargs)


__all__ = ["FollowVectorEnv", "make_vector_env", "gym"]
