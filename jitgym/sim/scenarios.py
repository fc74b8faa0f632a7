"""Scenario registry: name → factory, each scenario fully determined by its seed.

A :class:`ScenarioConfig` says what kind of scene to make (target path, crossing distractors,
bystanders, obstacles, jitter); :func:`build_scenario` turns a config and a seed into a
:class:`Scenario` (obstacle layout, people with paths and appearance, ground texture, lighting and
the drone's start pose). Same name + seed + parameters → the same scenario, always.

The registry maps a name to a factory ``factory(seed, **params) -> Scenario``. The built-in
names (``straight``, ``turning``, ``aggressive``, ``occlusion``, ``cluttered``, ``crowd``) are
:class:`ConfigScenario` factories, whose parameters are :class:`ScenarioConfig` fields;
:func:`register_scenario` adds more (a factory, or a ``ScenarioConfig``). The env calls the
factory with ``follow_distance_m`` and ``follow_height_m`` (its own settings) and its
``scenario_kwargs``, so a factory must take those two keywords.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from jitgym.sim.disturbance import JITTER_LEVELS, JitterConfig
from jitgym.sim.people import Appearance, CrossingPath, Path, Person, PolylinePath
from jitgym.sim.world import GROUND_TEXTURES, ObstacleSpec, obstacle_clearance

PATH_KINDS = ("straight", "turning", "random", "back_and_forth")

_SHIRTS = [
    (0.80, 0.10, 0.10),
    (0.10, 0.35, 0.80),
    (0.95, 0.85, 0.20),
    (0.10, 0.60, 0.25),
    (0.95, 0.95, 0.95),
    (0.15, 0.15, 0.15),
    (0.90, 0.45, 0.10),
    (0.55, 0.20, 0.60),
]
_PANTS = [(0.15, 0.15, 0.35), (0.10, 0.10, 0.10), (0.35, 0.30, 0.25), (0.30, 0.35, 0.45)]
_SKIN = [(0.90, 0.72, 0.58), (0.76, 0.57, 0.42), (0.55, 0.38, 0.26), (0.36, 0.24, 0.16)]


@dataclass(frozen=True)
class ScenarioConfig:
    """What a scenario family contains. Ranges are ``(low, high)`` sampled uniformly per seed."""

    name: str
    target_path: str = "straight"
    target_speed_mps: tuple[float, float] = (0.9, 1.5)
    path_length_m: float = 90.0
    n_distractors: int = 0  # similar-looking people crossing between target and drone
    distractor_along_m: tuple[float, float] = (-1.8, -1.0)
    distractor_amplitude_m: tuple[float, float] = (1.5, 2.5)
    distractor_lateral_speed_mps: tuple[float, float] = (0.8, 1.2)
    n_bystanders: tuple[int, int] = (2, 5)
    bystander_min_path_distance_m: float = 4.0
    n_scenery_obstacles: tuple[int, int] = (6, 12)
    scenery_min_path_distance_m: float = 6.0
    n_path_obstacles: tuple[int, int] = (0, 0)  # near the path: the drone must avoid them
    path_obstacle_offset_m: tuple[float, float] = (1.3, 3.0)
    jitter: JitterConfig = field(default_factory=lambda: JITTER_LEVELS["low"])
    follow_distance_m: float = 4.0
    follow_height_m: float = 3.0
    duration_s: float = 60.0

    def __post_init__(self) -> None:
        if self.target_path not in PATH_KINDS:
            raise ValueError(f"target_path must be one of {PATH_KINDS}, got {self.target_path!r}")
        lo, hi = self.target_speed_mps
        if not 0.3 <= lo <= hi <= 3.0:
            raise ValueError(
                f"target_speed_mps must be within [0.3, 3.0], got {self.target_speed_mps!r}"
            )
        if self.n_distractors < 0:
            raise ValueError(f"n_distractors must be >= 0, got {self.n_distractors!r}")
        if not self.follow_distance_m > 0.5:
            raise ValueError(f"follow_distance_m must be > 0.5, got {self.follow_distance_m!r}")
        if not 0.5 <= self.follow_height_m <= 20:
            raise ValueError(f"follow_height_m must be in [0.5, 20], got {self.follow_height_m!r}")
        if not self.duration_s > 0:
            raise ValueError(f"duration_s must be > 0, got {self.duration_s!r}")


@dataclass(frozen=True)
class PersonSpec:
    role: str
    appearance: Appearance
    path: Path
    gait_phase: float


@dataclass(frozen=True)
class Scenario:
    """A concrete scene. :meth:`people` builds fresh :class:`Person` objects each call."""

    config: ScenarioConfig
    seed: int
    obstacles: tuple[ObstacleSpec, ...]
    person_specs: tuple[PersonSpec, ...]
    ground_texture: str
    light_direction: tuple[float, float, float]
    light_ambient: float
    drone_start_position: tuple[float, float, float]
    drone_start_yaw: float

    @property
    def name(self) -> str:
        return self.config.name

    @property
    def target_path(self) -> Path:
        return next(s.path for s in self.person_specs if s.role == "target")

    def people(self) -> list[Person]:
        return [Person(s.path, s.appearance, s.role, s.gait_phase) for s in self.person_specs]


SCENARIOS: dict[str, ScenarioConfig] = {
    "straight": ScenarioConfig(name="straight", target_path="straight"),
    "turning": ScenarioConfig(name="turning", target_path="turning"),
    "aggressive": ScenarioConfig(
        name="aggressive",
        target_path="turning",
        jitter=JITTER_LEVELS["high"],
        target_speed_mps=(1.0, 1.8),
    ),
    "occlusion": ScenarioConfig(
        name="occlusion", target_path="straight", n_distractors=1, jitter=JITTER_LEVELS["medium"]
    ),
    "cluttered": ScenarioConfig(
        name="cluttered",
        target_path="random",
        n_path_obstacles=(10, 16),
        n_scenery_obstacles=(4, 8),
    ),
    "crowd": ScenarioConfig(
        name="crowd",
        target_path="random",
        n_distractors=2,
        n_bystanders=(10, 28),
        bystander_min_path_distance_m=0.0,
        jitter=JITTER_LEVELS["medium"],
    ),
}


BUILTIN_SCENARIOS = tuple(sorted(SCENARIOS))

ScenarioFactory = Callable[..., Scenario]
"""``factory(seed, **params) -> Scenario``: ``seed`` a non-negative int."""

ENV_PARAMS = ("follow_distance_m", "follow_height_m")
"""The keywords the env passes to every factory (its own follow distance and height)."""


@dataclass(frozen=True)
class ConfigScenario:
    """The factory of a :class:`ScenarioConfig` family (the built-ins are these):
    ``factory(seed, **overrides)`` is :func:`build_scenario` of the config with ``overrides``
    (its field names but ``name``) applied."""

    config: ScenarioConfig

    def __call__(self, seed: int, **overrides) -> Scenario:
        return build_scenario(self.configured(**overrides), seed)

    def parameter_names(self) -> set[str]:
        return {f.name for f in dataclasses.fields(ScenarioConfig)} - {"name"}

    def configured(self, **overrides) -> ScenarioConfig:
        """The config with ``overrides`` applied (unknown names raise, listing the fields)."""
        if not overrides:
            return self.config
        bad = set(overrides) - self.parameter_names()
        if bad:
            raise ValueError(
                f"unknown ScenarioConfig fields {sorted(bad)} for scenario "
                f"{self.config.name!r}; accepted: {sorted(self.parameter_names())}"
            )
        return dataclasses.replace(self.config, **overrides)


_FACTORIES: dict[str, ScenarioFactory] = {
    name: ConfigScenario(cfg) for name, cfg in sorted(SCENARIOS.items())
}


def register_scenario(
    name: str, factory: ScenarioFactory | ScenarioConfig, *, overwrite: bool = False
) -> None:
    """Make scenario ``name`` available to :func:`make_scenario` and the env
    (``gymnasium.make(..., scenario=name, scenario_kwargs={...})``).

    ``factory(seed, **params) -> Scenario`` (e.g. a function calling :func:`build_scenario` on
    a config of its own), or a :class:`ScenarioConfig` (registered as a
    :class:`ConfigScenario` under ``name``). The env calls it with ``follow_distance_m``,
    ``follow_height_m`` and its ``scenario_kwargs``. The built-in names cannot be replaced; a
    name registered before needs ``overwrite=True``. The registry is per process: register in
    a module that env workers import too (``gymnasium.make("mymodule:jitgym/Follow-v1")``).
    """
    if not (isinstance(name, str) and name and name == name.strip() and "," not in name):
        raise ValueError(
            f"scenario name must be a non-empty string without commas or surrounding spaces, "
            f"got {name!r}"
        )
    if name in BUILTIN_SCENARIOS:
        raise ValueError(
            f"{name!r} is a built-in scenario and cannot be replaced; built-ins: "
            f"{list(BUILTIN_SCENARIOS)}"
        )
    if name in _FACTORIES and not overwrite:
        raise ValueError(f"scenario {name!r} is already registered; pass overwrite=True")
    if isinstance(factory, ScenarioConfig):
        factory = ConfigScenario(dataclasses.replace(factory, name=name))
    elif not callable(factory):
        raise TypeError(
            f"factory must be a callable factory(seed, **params) -> Scenario or a "
            f"ScenarioConfig, got {factory!r}"
        )
    _FACTORIES[name] = factory


def scenario_names() -> list[str]:
    """Every registered name, sorted."""
    return sorted(_FACTORIES)


def scenario_factory(name: str) -> ScenarioFactory:
    if not isinstance(name, str) or name not in _FACTORIES:
        raise ValueError(f"unknown scenario {name!r}; valid names: {scenario_names()}")
    return _FACTORIES[name]


def scenario_parameters(name: str) -> set[str] | None:
    """The keyword parameters scenario ``name``'s factory takes (None: any, ``**kwargs``)."""
    factory = scenario_factory(name)
    if isinstance(factory, ConfigScenario):
        return factory.parameter_names()
    params = list(inspect.signature(factory).parameters.values())[1:]  # after the seed
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params):
        return None
    kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    return {p.name for p in params if p.kind in kinds}


def check_scenario_params(name: str, params: dict) -> None:
    """Raise ValueError for parameters scenario ``name`` does not take (naming them and what it
    takes) or, for a :class:`ConfigScenario`, values its :class:`ScenarioConfig` refuses."""
    accepted = scenario_parameters(name)
    if accepted is not None:
        bad = sorted(set(params) - accepted)
        if bad:
            raise ValueError(
                f"scenario {name!r} takes no parameters {bad}; it accepts {sorted(accepted)}"
            )
    factory = scenario_factory(name)
    if isinstance(factory, ConfigScenario):
        factory.configured(**params)


def scenario_config(name: str, **overrides) -> ScenarioConfig:
    """The config of scenario ``name`` (a :class:`ConfigScenario`) with dataclass field
    ``overrides`` applied."""
    factory = scenario_factory(name)
    if not isinstance(factory, ConfigScenario):
        raise ValueError(f"scenario {name!r} is made by {factory!r}, not from a ScenarioConfig")
    return factory.configured(**overrides)


def make_scenario(name: str | ScenarioConfig, seed: int, **params) -> Scenario:
    """Build scenario ``name`` (a registered name, or a config) for ``seed`` (non-negative
    int) with the factory's ``params`` (for a config: field overrides)."""
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, (bool, np.bool_)) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    if isinstance(name, ScenarioConfig):
        return ConfigScenario(name)(int(seed), **params)
    factory = scenario_factory(name)
    scenario = factory(int(seed), **params)
    if not isinstance(scenario, Scenario):
        raise TypeError(
            f"the factory of scenario {name!r} returned {type(scenario).__name__}, not a Scenario"
        )
    return scenario


def build_scenario(cfg: ScenarioConfig, seed: int) -> Scenario:
    """The scene of family ``cfg`` for ``seed`` (a pure function of the two)."""
    rng = np.random.default_rng([int(seed), _name_key(cfg.name)])
    speed = float(rng.uniform(*cfg.target_speed_mps))
    waypoints = _target_waypoints(cfg, rng)
    target_path = PolylinePath(waypoints, speed)
    dense = _densify(waypoints, 0.5)

    shirt = _SHIRTS[int(rng.integers(len(_SHIRTS)))]
    pants = _PANTS[int(rng.integers(len(_PANTS)))]
    target_ap = Appearance(
        height_m=float(rng.uniform(1.65, 1.85)),
        shirt_rgba=(*shirt, 1.0),
        pants_rgba=(*pants, 1.0),
        skin_rgba=(*_SKIN[int(rng.integers(len(_SKIN)))], 1.0),
    )
    specs = [PersonSpec("target", target_ap, target_path, float(rng.uniform(0, 2 * np.pi)))]
    for _ in range(cfg.n_distractors):
        # Similar-looking: same clothing colours, slightly different shade and height.
        shade = rng.uniform(0.9, 1.1)
        ap = Appearance(
            height_m=float(np.clip(target_ap.height_m + rng.uniform(-0.08, 0.08), 1.5, 2.0)),
            shirt_rgba=(*np.clip(np.array(shirt) * shade, 0, 1), 1.0),
            pants_rgba=target_ap.pants_rgba,
            skin_rgba=(*_SKIN[int(rng.integers(len(_SKIN)))], 1.0),
        )
        path = CrossingPath(
            target_path,
            along_m=float(rng.uniform(*cfg.distractor_along_m)),
            amplitude_m=float(rng.uniform(*cfg.distractor_amplitude_m)),
            lateral_speed_mps=float(rng.uniform(*cfg.distractor_lateral_speed_mps)),
            phase=float(rng.uniform(0, 1)),
        )
        specs.append(PersonSpec("distractor", ap, path, float(rng.uniform(0, 2 * np.pi))))

    n_by = int(rng.integers(cfg.n_bystanders[0], cfg.n_bystanders[1] + 1))
    for _ in range(n_by):
        similar = rng.random() < 0.3  # part of the crowd dresses like the target
        sh = shirt if similar else _SHIRTS[int(rng.integers(len(_SHIRTS)))]
        ap = Appearance(
            height_m=float(rng.uniform(1.55, 1.9)),
            shirt_rgba=(*sh, 1.0),
            pants_rgba=(*_PANTS[int(rng.integers(len(_PANTS)))], 1.0),
            skin_rgba=(*_SKIN[int(rng.integers(len(_SKIN)))], 1.0),
        )
        path = _bystander_path(cfg, dense, rng)
        specs.append(PersonSpec("bystander", ap, path, float(rng.uniform(0, 2 * np.pi))))

    obstacles = _place_obstacles(cfg, dense, rng)
    start = target_path.position(0.0)
    h0 = target_path.heading(0.0)
    drone = (
        float(start[0] - cfg.follow_distance_m * math.cos(h0)),
        float(start[1] - cfg.follow_distance_m * math.sin(h0)),
        float(cfg.follow_height_m),
    )
    az = rng.uniform(0, 2 * np.pi)
    el = rng.uniform(0.5, 1.2)
    light = (
        float(math.cos(az) * math.cos(el)),
        float(math.sin(az) * math.cos(el)),
        float(math.sin(el)),
    )
    return Scenario(
        config=cfg,
        seed=int(seed),
        obstacles=tuple(obstacles),
        person_specs=tuple(specs),
        ground_texture=GROUND_TEXTURES[int(rng.integers(len(GROUND_TEXTURES)))],
        light_direction=light,
        light_ambient=float(rng.uniform(0.45, 0.7)),
        drone_start_position=drone,
        drone_start_yaw=float(h0),
    )


def _name_key(name: str) -> int:
    return sum((i + 1) * ord(ch) for i, ch in enumerate(name))


def _densify(waypoints: np.ndarray, step: float) -> np.ndarray:
    out = [waypoints[0]]
    for a, b in zip(waypoints[:-1], waypoints[1:], strict=False):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        out.extend(a + (b - a) * (k / n) for k in range(1, n + 1))
    return np.array(out)


def _target_waypoints(cfg: ScenarioConfig, rng: np.random.Generator) -> np.ndarray:
    """(K, 2) waypoints starting at the origin."""
    length = cfg.path_length_m
    heading = rng.uniform(-np.pi, np.pi)
    if cfg.target_path == "straight":
        d = np.array([math.cos(heading), math.sin(heading)])
        return np.array([[0.0, 0.0], d * length])
    if cfg.target_path == "back_and_forth":
        leg = rng.uniform(12, 20)
        d = np.array([math.cos(heading), math.sin(heading)])
        n = int(length // leg) + 1
        return np.array([d * leg * (k % 2) for k in range(n + 1)])
    pts = [np.zeros(2)]
    travelled = 0.0
    if cfg.target_path == "turning":
        # Straight pieces joined by arcs of radius 4-8 m turning 45-120°, alternating side.
        side = 1 if rng.random() < 0.5 else -1
        while travelled < length:
            run = rng.uniform(6, 12)
            pts.append(pts[-1] + run * np.array([math.cos(heading), math.sin(heading)]))
            radius = rng.uniform(4, 8)
            turn = math.radians(rng.uniform(45, 120)) * side
            n = 8
            for _ in range(n):
                heading += turn / n
                step = abs(turn) / n * radius
                pts.append(pts[-1] + step * np.array([math.cos(heading), math.sin(heading)]))
            travelled += run + abs(turn) * radius
            side = -side
        return np.array(pts)
    # random waypoints: heading changes of up to ±75° every 5-10 m
    while travelled < length:
        heading += math.radians(rng.uniform(-75, 75))
        run = rng.uniform(5, 10)
        pts.append(pts[-1] + run * np.array([math.cos(heading), math.sin(heading)]))
        travelled += run
    return np.array(pts)


def _bystander_path(cfg: ScenarioConfig, dense: np.ndarray, rng: np.random.Generator) -> Path:
    """Random-waypoint or back-and-forth walk somewhere along the target's route."""
    for _ in range(50):
        anchor = dense[int(rng.integers(len(dense)))]
        start = anchor + rng.uniform(-12, 12, size=2)
        if obstacle_clearance((), start[None]).min() < 0:
            continue
        d = np.min(np.linalg.norm(dense - start, axis=1))
        if d >= cfg.bystander_min_path_distance_m:
            break
    speed = float(rng.uniform(0.8, 1.6))
    if rng.random() < 0.4:
        head = rng.uniform(-np.pi, np.pi)
        other = start + rng.uniform(6, 14) * np.array([math.cos(head), math.sin(head)])
        return PolylinePath(np.array([start, other] * 6), speed)
    pts = [start]
    for _ in range(12):
        pts.append(pts[-1] + rng.uniform(-8, 8, size=2))
    return PolylinePath(np.array(pts), speed)


def _place_obstacles(cfg: ScenarioConfig, dense: np.ndarray, rng: np.random.Generator) -> list:
    obstacles: list[ObstacleSpec] = []

    def random_obstacle(x: float, y: float) -> ObstacleSpec:
        kind = ("box", "pillar", "tree")[int(rng.integers(3))]
        grey = rng.uniform(0.35, 0.8)
        if kind == "box":
            size = (
                float(rng.uniform(0.8, 2.5)),
                float(rng.uniform(0.8, 2.5)),
                float(rng.uniform(1.0, 5.0)),
            )
            rgba = (grey, grey * rng.uniform(0.8, 1.0), grey * rng.uniform(0.7, 1.0), 1.0)
        elif kind == "pillar":
            size = (float(rng.uniform(0.15, 0.4)), float(rng.uniform(3.5, 7.0)), 0.0)
            rgba = (grey, grey, grey, 1.0)
        else:
            size = (
                float(rng.uniform(0.12, 0.25)),
                float(rng.uniform(2.5, 3.5)),
                float(rng.uniform(0.9, 1.5)),
            )
            rgba = (0.15, float(rng.uniform(0.35, 0.6)), 0.15, 1.0)
        return ObstacleSpec(kind, float(x), float(y), size, float(rng.uniform(0, np.pi)), rgba)

    n_path = int(rng.integers(cfg.n_path_obstacles[0], cfg.n_path_obstacles[1] + 1))
    start_keepout = max(cfg.follow_distance_m + 2.0, 6.0)
    tries = 0
    while len(obstacles) < n_path and tries < 500:
        tries += 1
        i = int(rng.integers(len(dense)))
        if np.linalg.norm(dense[i] - dense[0]) < start_keepout:
            continue
        j = min(i + 1, len(dense) - 1)
        t = dense[j] - dense[max(i - 1, 0)]
        t = t / (np.linalg.norm(t) + 1e-9)
        n = np.array([-t[1], t[0]]) * (1 if rng.random() < 0.5 else -1)
        o = random_obstacle(*(dense[i] + n * rng.uniform(*cfg.path_obstacle_offset_m)))
        # The person must be able to walk: keep 1 m between the route and the footprint.
        if np.min(np.linalg.norm(dense - [o.x, o.y], axis=1)) - o.footprint_radius < 1.0:
            continue
        if (
            obstacle_clearance(tuple(obstacles), np.array([[o.x, o.y]]))[0]
            < o.footprint_radius + 0.5
        ):
            continue
        obstacles.append(o)

    n_scenery = int(rng.integers(cfg.n_scenery_obstacles[0], cfg.n_scenery_obstacles[1] + 1))
    tries = 0
    placed = 0
    while placed < n_scenery and tries < 500:
        tries += 1
        anchor = dense[int(rng.integers(len(dense)))]
        x, y = anchor + rng.uniform(-25, 25, size=2)
        o = random_obstacle(x, y)
        d = np.min(np.linalg.norm(dense - [o.x, o.y], axis=1)) - o.footprint_radius
        if d < cfg.scenery_min_path_distance_m:
            continue
        if (
            obstacle_clearance(tuple(obstacles), np.array([[o.x, o.y]]))[0]
            < o.footprint_radius + 0.5
        ):
            continue
        obstacles.append(o)
        placed += 1
    return obstacles
