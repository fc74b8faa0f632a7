"""Configuration of the follow environment: frozen dataclasses, validated on construction.

Every field is checked against its annotation, nested dataclasses too (``reward_weights.track``):
a value of the wrong type raises :class:`ConfigTypeError` (a ``TypeError`` that is also a
``ValueError``), a non-finite number (nan, ±inf) or one out of range raises ``ValueError``,
each naming the field and what it accepts.
"""

from __future__ import annotations

import functools
import math
import numbers
import types
import typing
from dataclasses import dataclass, field, fields, is_dataclass, replace

import numpy as np

from jitgym.airframe import QuadrotorParams
from jitgym.errors import JitGymUserError
from jitgym.perception.fusion import FusionConfig
from jitgym.perception.target_lock import LockConfig
from jitgym.sensors.camera import CameraConfig
from jitgym.sensors.lidar import LidarConfig
from jitgym.sensors.odometry import OdometryConfig
from jitgym.sim.disturbance import JitterConfig
from jitgym.sim.scenarios import (
    ENV_PARAMS,
    ConfigScenario,
    ScenarioConfig,
    check_scenario_params,
    scenario_factory,
    scenario_names,
    scenario_parameters,
)

RENDER_MODES = (None, "rgb_array")
RAY_CASTERS = ("bullet", "analytic")
OBSERVATION_MODES = ("flat", "dict")
MAX_PERCEPTION_LATENCY_STEPS = 50
"""The largest ``perception_latency_steps`` (5 s at the default 10 Hz)."""
FAULT_FIELDS = ("camera_drop_prob", "lidar_drop_prob", "perception_latency_steps")
"""The sensor-fault fields of :class:`FollowConfig` (all off by default)."""
PERCEPTION_ERROR_MODELS = ("jittrack-pem", "motr-baseline-pem", "pem")
"""The perception backends that take a ``strength`` (the range ``perception_strength``)."""


class ConfigTypeError(JitGymUserError, TypeError):
    """A configuration value of the wrong type: a ``TypeError``, as Python raises for one, and a
    ``ValueError`` (:class:`~jitgym.errors.JitGymUserError`), so that code catching
    ``ValueError`` for bad input and the CLI's one-line report see it too."""


def _is_number(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _describe(hint: object) -> str:
    """What a value of type ``hint`` is, for messages."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return " or ".join("None" if a is type(None) else _describe(a) for a in args)
    if hint is float:
        return "a finite number"
    if hint is int:
        return "an int"
    if hint is bool:
        return "a bool"
    if hint is str:
        return "a string"
    if origin is tuple:
        if args == (tuple[str, object], Ellipsis):
            return "a dict of keyword arguments"
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a tuple of {_describe(args[0])[2:]}s"
        return f"a tuple of {len(args)} values ({', '.join(_describe(a) for a in args)})"
    if isinstance(hint, type) and is_dataclass(hint):
        return f"a {hint.__name__} or a dict of its fields"
    return str(hint)


def _got(value: object) -> str:
    return f"got {value!r} ({type(value).__name__})"


def check_value(path: str, value: object, hint: object) -> None:
    """Raise unless ``value`` has the annotated type ``hint``: ``float`` any finite real number
    (ints too, not bools), ``int`` an integer (not a bool), ``X | None``, fixed or ``...``
    tuples, ``object`` anything, a dataclass an instance whose fields pass in turn. A wrong
    type raises :class:`ConfigTypeError`, a non-finite number ``ValueError``; both name
    ``path``."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return
        options = [a for a in args if a is not type(None)]
        for option in options[:-1]:
            try:
                check_value(path, value, option)
                return
            except (TypeError, ValueError):
                pass
        try:
            check_value(path, value, options[-1])
        except ConfigTypeError:
            raise ConfigTypeError(f"{path} must be {_describe(hint)}, {_got(value)}") from None
        return
    if hint is float:
        if not _is_number(value):
            raise ConfigTypeError(f"{path} must be {_describe(hint)}, {_got(value)}")
        if not math.isfinite(value):
            raise ValueError(f"{path} must be finite, got {value!r}")
    elif hint is int:
        if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)):
            raise ConfigTypeError(f"{path} must be {_describe(hint)}, {_got(value)}")
    elif hint is bool:
        if not isinstance(value, (bool, np.bool_)):
            raise ConfigTypeError(f"{path} must be {_describe(hint)}, {_got(value)}")
    elif hint is str:
        if not isinstance(value, str):
            raise ConfigTypeError(f"{path} must be {_describe(hint)}, {_got(value)}")
    elif origin is tuple:
        if not isinstance(value, tuple):
            raise ConfigTypeError(f"{path} must be {_describe(hint)}, {_got(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            for k, v in enumerate(value):
                check_value(f"{path}[{k}]", v, args[0])
        elif args:
            if len(value) != len(args):
                raise ConfigTypeError(f"{path} must be {_describe(hint)}, {_got(value)}")
            for k, (v, a) in enumerate(zip(value, args, strict=True)):
                check_value(f"{path}[{k}]", v, a)
    elif isinstance(hint, type) and is_dataclass(hint):
        if not isinstance(value, hint):
            raise ConfigTypeError(f"{path} must be {_describe(hint)}, {_got(value)}")
        check_fields(value, f"{path}.")


@functools.cache
def _hints(cls: type) -> dict[str, object]:
    return typing.get_type_hints(cls)


def check_fields(obj: object, prefix: str = "") -> None:
    """:func:`check_value` on every field of dataclass ``obj`` (paths ``prefix + name``)."""
    hints = _hints(type(obj))
    for f in fields(obj):
        check_value(prefix + f.name, getattr(obj, f.name), hints[f.name])


def _tuples(value: object, hint: object) -> object:
    """Lists (as JSON gives them) as tuples where ``hint`` asks for a tuple."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        tuple_hints = [a for a in typing.get_args(hint) if typing.get_origin(a) is tuple]
        return _tuples(value, tuple_hints[0]) if tuple_hints else value
    if origin is tuple and isinstance(value, list):
        return tuple(value)
    return value


def dataclass_from_dict(path: str, cls: type, values: dict) -> object:
    """``cls(**values)`` after checking the names (unknown ones raise, listing the fields) and
    the values' types, so that a bad value names ``path.field``."""
    names = {f.name for f in fields(cls)}
    keys = [k for k in values if not isinstance(k, str)]
    if keys:
        raise ConfigTypeError(f"{path} keys must be field names (strings), got {keys!r}")
    extra = sorted(set(values) - names)
    if extra:
        raise ValueError(f"unknown {path} fields {extra}; accepted: {sorted(names)}")
    hints = _hints(cls)
    values = {k: _tuples(v, hints[k]) for k, v in values.items()}
    for k, v in values.items():
        check_value(f"{path}.{k}", v, hints[k])
    return cls(**values)


def _kwargs_tuple(path: str, value: object) -> object:
    """A dict of keyword arguments as the sorted ``((name, value), ...)`` a frozen config holds
    (list values as tuples); anything else is returned for the type check to refuse."""
    if not isinstance(value, dict):
        return value
    keys = [k for k in value if not isinstance(k, str)]
    if keys:
        raise ConfigTypeError(f"{path} keys must be strings, got {keys!r}")
    return tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in value.items()))


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (see the env docstring for the terms)."""

    track: float = 1.0
    altitude: float = 0.2
    collision: float = 10.0
    smoothness: float = 0.05
    proximity: float = 0.0

    def __post_init__(self) -> None:
        check_fields(self, "reward_weights.")
        for f in fields(self):
            v = getattr(self, f.name)
            if not v >= 0:
                raise ValueError(f"reward weight {f.name} must be a finite number >= 0, got {v!r}")


@dataclass(frozen=True)
class ActionLimits:
    """What an action of ±1 means: body-frame (yaw-frame) velocity and yaw rate."""

    max_forward_mps: float = 3.0
    max_left_mps: float = 3.0
    max_up_mps: float = 1.0
    max_yaw_rate_dps: float = 90.0

    def __post_init__(self) -> None:
        check_fields(self, "action_limits.")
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
class DomainRandomization:
    """Ranges ``(low, high)`` drawn uniformly per episode from the env's generator; ``None``
    (the default): that quantity stays nominal, and with every range ``None`` episodes are the
    unrandomised ones. The values drawn are in the reset ``info["domain_randomization"]``.

    The airframe scales multiply :class:`~jitgym.airframe.QuadrotorParams` (1.5 kg,
    drag 0.30 / 0.30 / 0.45 N per m/s, thrust coefficient 7.6e-8 N/rpm²); the PX4-style cascade
    is built from the drawn airframe (its thrust feed-forward and mixer know the drawn mass and
    motor constant, as PX4's hover-thrust estimate and thrust calibration would), its gains
    stay.
    """

    mass_scale: tuple[float, float] | None = None
    """× ``mass_kg`` (dimensionless, within [0.5, 2])."""
    drag_scale: tuple[float, float] | None = None
    """× the body-axis drag coefficients ``drag_coeff`` (within [0, 5])."""
    motor_constant_scale: tuple[float, float] | None = None
    """× the thrust coefficient ``kf`` and the yaw-torque coefficient ``km`` (their ratio, the
    moment constant 0.016 m, stays), so × the thrust at a given rpm (within [0.5, 2])."""
    jitter_scale: tuple[float, float] | None = None
    """× the scenario's jitter: attitude-excitation amplitudes (roll, pitch, yaw rate) and the
    gust standard deviation; frequencies unchanged (within [0, 5]; 0: no jitter)."""
    perception_strength: tuple[float, float] | None = None
    """The perception-error model's ``strength`` (``perception`` one of the ``*-pem``
    backends): × its miss probability, identity-switch hazard, box error and false-positive
    rate (1: as fitted; within [0, 5])."""

    BOUNDS: typing.ClassVar[dict[str, tuple[float, float]]] = {
        "mass_scale": (0.5, 2.0),
        "drag_scale": (0.0, 5.0),
        "motor_constant_scale": (0.5, 2.0),
        "jitter_scale": (0.0, 5.0),
        "perception_strength": (0.0, 5.0),
    }

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(
                self, f.name, _tuples(getattr(self, f.name), _hints(type(self))[f.name])
            )
        check_fields(self, "domain_randomization.")
        for name, (lo_max, hi_max) in self.BOUNDS.items():
            r = getattr(self, name)
            if r is not None and not lo_max <= r[0] <= r[1] <= hi_max:
                raise ValueError(
                    f"domain_randomization.{name} must be (low, high) with "
                    f"{lo_max:g} <= low <= high <= {hi_max:g}, got {r!r}"
                )
        nominal = QuadrotorParams()
        mass_hi = 1.0 if self.mass_scale is None else self.mass_scale[1]
        motor_lo = 1.0 if self.motor_constant_scale is None else self.motor_constant_scale[0]
        ratio = nominal.thrust_to_weight * motor_lo / mass_hi
        if ratio <= 1.2:
            raise ValueError(
                f"domain_randomization: the heaviest airframe (mass × {mass_hi:g}) with the "
                f"weakest motors (motor constant × {motor_lo:g}) has thrust-to-weight "
                f"{ratio:.2f}; it must stay above 1.2 (nominal {nominal.thrust_to_weight:.2f})"
            )

    @property
    def enabled(self) -> bool:
        return any(getattr(self, f.name) is not None for f in fields(self))

    @property
    def airframe_varies(self) -> bool:
        return any(
            getattr(self, n) is not None
            for n in ("mass_scale", "drag_scale", "motor_constant_scale")
        )

    def draw(self, rng: np.random.Generator) -> dict[str, float]:
        """One episode's values: ``rng.uniform(low, high)`` per set range, in field order."""
        return {
            f.name: float(rng.uniform(*getattr(self, f.name)))
            for f in fields(self)
            if getattr(self, f.name) is not None
        }

    @staticmethod
    def airframe(nominal: QuadrotorParams, drawn: dict[str, float]) -> QuadrotorParams:
        """``nominal`` with the drawn airframe scales applied."""
        mass = drawn.get("mass_scale", 1.0)
        drag = drawn.get("drag_scale", 1.0)
        motor = drawn.get("motor_constant_scale", 1.0)
        return replace(
            nominal,
            mass_kg=nominal.mass_kg * mass,
            drag_coeff=tuple(c * drag for c in nominal.drag_coeff),
            kf=nominal.kf * motor,
            km=nominal.km * motor,
        )

    @staticmethod
    def jitter(nominal: JitterConfig, drawn: dict[str, float]) -> JitterConfig:
        """``nominal`` with the drawn jitter scale applied (amplitudes and gust strength)."""
        k = drawn["jitter_scale"]
        return replace(
            nominal,
            roll_amp_deg=nominal.roll_amp_deg * k,
            pitch_amp_deg=nominal.pitch_amp_deg * k,
            yaw_rate_amp_dps=nominal.yaw_rate_amp_dps * k,
            gust_std_n=nominal.gust_std_n * k,
        )


NESTED = {
    "reward_weights": RewardWeights,
    "action_limits": ActionLimits,
    "fusion": FusionConfig,
    "lock": LockConfig,
    "odometry": OdometryConfig,
    "domain_randomization": DomainRandomization,
}
"""The nested dataclass fields of :class:`FollowConfig` (each also accepts a dict)."""


@dataclass(frozen=True)
class FollowConfig:
    """Everything a :class:`~jitgym.envs.follow_env.FollowEnv` is built from.

    The keyword arguments of ``gymnasium.make("jitgym/Follow-v1", ...)`` are these fields;
    the nested dataclasses (:data:`NESTED`) also accept dicts, ``perception_kwargs`` and
    ``scenario_kwargs`` dicts.
    """

    scenario: str = "occlusion"
    perception: str = "jittrack"
    perception_kwargs: tuple[tuple[str, object], ...] = ()
    # Parameters of the scenario's factory (for the built-ins: ScenarioConfig fields such as
    # n_bystanders or target_speed_mps), applied to every scenario of a mix.
    scenario_kwargs: tuple[tuple[str, object], ...] = ()
    camera_width: int = 256
    camera_height: int = 144
    camera_hfov_deg: float = 90.0
    camera_pitch_down_deg: float = 20.0
    physics_hz: float = 240.0
    control_hz: float = 10.0
    # Episode length (s): the env truncates after round(episode_s · control_hz) steps.
    episode_s: float = 50.0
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
    # The clearance (drone centre to the nearest obstacle surface) under which the proximity
    # reward term is negative: −(1 − clearance / margin); weighted by reward_weights.proximity.
    proximity_margin_m: float = 1.5
    action_limits: ActionLimits = field(default_factory=ActionLimits)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    lock: LockConfig = field(default_factory=LockConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    domain_randomization: DomainRandomization = field(default_factory=DomainRandomization)
    render_mode: str | None = None
    # "flat": one float32 vector (ObservationLayout slices it); "dict": a gymnasium Dict of the
    # same fields, one Box each.
    observation_mode: str = "flat"
    # How the onboard camera gets the ground (jitgym.sim.simulator.SimConfig.ground):
    # "analytic" ray-casts it (a third of the render's cost; the same pixels but for about 1 in
    # 3,000, at texel edges), "mesh" has TinyRenderer rasterise it, as the data sets were made.
    ground_render: str = "analytic"
    # What casts the LiDAR and visibility rays: "bullet" (PyBullet rayTestBatch) or "analytic"
    # (jitgym.sensors.raycast: closed-form casting against the same primitives, compiled with
    # numba; the batched vector env's caster, agreeing with Bullet to its float precision).
    ray_caster: str = "bullet"
    # Sensor faults, drawn per control step from the episode's own fault generator (off: 0).
    # camera_drop_prob: the camera frame is lost; the perception backend is not called, the
    # lock and the fusion get no tracks that step.
    camera_drop_prob: float = 0.0
    # lidar_drop_prob: the whole LiDAR scan is lost; the fusion and the observation's sectors
    # get no points that step (the sectors read free, 1).
    lidar_drop_prob: float = 0.0
    # perception_latency_steps: the lock, fusion and observation get the backend's output of
    # the frame this many control steps earlier (the episode's first frame until there is one).
    perception_latency_steps: int = 0

    def __post_init__(self) -> None:
        self._normalise()
        check_fields(self)
        for name in self.scenarios:
            if name not in scenario_names():
                raise ValueError(
                    f"scenario must be one of {scenario_names()} or a comma-separated mix of "
                    f"them, got {self.scenario!r}"
                )
        self._check_scenario_kwargs()
        from jitgym.perception.backends import backend_names

        if self.perception not in backend_names():
            raise ValueError(
                f"perception must be one of {backend_names()}, got {self.perception!r}"
            )
        if self.domain_randomization.perception_strength is not None:
            if self.perception not in PERCEPTION_ERROR_MODELS:
                raise ValueError(
                    "domain_randomization.perception_strength needs a perception-error model "
                    f"(perception one of {list(PERCEPTION_ERROR_MODELS)}), got perception="
                    f"{self.perception!r}"
                )
            if "strength" in dict(self.perception_kwargs):
                raise ValueError(
                    "give the strength either as perception_kwargs['strength'] or as the range "
                    "domain_randomization.perception_strength, not both"
                )
        from jitgym.sim.ground import check_ground_mode

        check_ground_mode(self.ground_render, "ground_render")
        if self.ray_caster not in RAY_CASTERS:
            raise ValueError(f"ray_caster must be one of {RAY_CASTERS}, got {self.ray_caster!r}")
        if self.render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be one of {RENDER_MODES}, got {self.render_mode!r}")
        if self.observation_mode not in OBSERVATION_MODES:
            raise ValueError(
                f"observation_mode must be one of {OBSERVATION_MODES}, "
                f"got {self.observation_mode!r}"
            )
        for name, lo, hi in (
            ("camera_width", 32, 1920),
            ("camera_height", 32, 1080),
            ("lidar_rays", 16, 100_000),
            ("lidar_sectors", 4, 360),
        ):
            v = getattr(self, name)
            if not lo <= v <= hi:
                raise ValueError(f"{name} must be an int in [{lo}, {hi}], got {v!r}")
        if not 10.0 < self.camera_hfov_deg < 170.0:
            raise ValueError(f"camera_hfov_deg must be in (10, 170), got {self.camera_hfov_deg!r}")
        if not -90.0 <= self.camera_pitch_down_deg <= 90.0:
            raise ValueError(
                f"camera_pitch_down_deg must be in [-90, 90], got {self.camera_pitch_down_deg!r}"
            )
        if not 1.0 <= self.control_hz <= 60.0:
            raise ValueError(f"control_hz must be in [1, 60], got {self.control_hz!r}")
        if not 0.0 < self.episode_s <= 3600.0 or self.max_episode_steps < 1:
            raise ValueError(
                f"episode_s must be in (0, 3600] s and last at least one control step "
                f"(1 / control_hz = {1 / self.control_hz:g} s), got {self.episode_s!r}"
            )
        if not 1.0 <= self.follow_distance_m <= 20.0:
            raise ValueError(
                f"follow_distance_m must be in [1, 20], got {self.follow_distance_m!r}"
            )
        if not 1.0 <= self.follow_height_m <= 15.0:
            raise ValueError(f"follow_height_m must be in [1, 15], got {self.follow_height_m!r}")
        if self.follow_band_m is not None and not 0.0 < self.follow_band_m <= 20.0:
            raise ValueError(
                f"follow_band_m must be None or a number in (0, 20] m, got {self.follow_band_m!r}"
            )
        if not 0.0 <= self.follow_band_fraction <= 1.0:
            raise ValueError(
                f"follow_band_fraction must be in [0, 1], got {self.follow_band_fraction!r}"
            )
        for name in (
            "lost_timeout_s", "mislead_timeout_s", "lidar_sector_range_m", "proximity_margin_m"
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name, hi in (("start_position_noise_m", 5.0), ("start_yaw_noise_deg", 180.0)):
            if not 0.0 <= getattr(self, name) <= hi:
                raise ValueError(f"{name} must be in [0, {hi:g}], got {getattr(self, name)!r}")
        for name in ("in_view_visibility", "correct_lock_iou"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in (0, 1], got {getattr(self, name)!r}")
        for name in ("camera_drop_prob", "lidar_drop_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(
                    f"{name} must be a probability in [0, 1], got {getattr(self, name)!r}"
                )
        if not 0 <= self.perception_latency_steps <= MAX_PERCEPTION_LATENCY_STEPS:
            raise ValueError(
                f"perception_latency_steps must be an int in [0, {MAX_PERCEPTION_LATENCY_STEPS}] "
                f"(control steps), got {self.perception_latency_steps!r}"
            )
        from jitgym.sim.simulator import control_decimation

        control_decimation(self.physics_hz, self.control_hz)

    def _normalise(self) -> None:
        """Dicts (as ``gymnasium.make`` and JSON give them) as the frozen types: the nested
        dataclasses from their fields, keyword dicts as sorted tuples, lists as tuples."""
        set_ = functools.partial(object.__setattr__, self)
        for name, cls in NESTED.items():
            v = getattr(self, name)
            if isinstance(v, dict):
                set_(name, dataclass_from_dict(name, cls, v))
        for name in ("perception_kwargs", "scenario_kwargs"):
            set_(name, _kwargs_tuple(name, getattr(self, name)))

    def _check_scenario_kwargs(self) -> None:
        params = dict(self.scenario_kwargs)
        taken = sorted(set(params) & set(ENV_PARAMS))
        if taken:
            raise ValueError(
                f"scenario_kwargs {taken} are the env's own arguments: pass them to the env"
            )
        for name in self.scenarios:
            accepted = scenario_parameters(name)
            if accepted is not None and not set(ENV_PARAMS) <= accepted:
                raise ValueError(
                    f"the factory of scenario {name!r} must take the keywords {list(ENV_PARAMS)} "
                    f"(the env passes them); it takes {sorted(accepted)}"
                )
            bad = [] if accepted is None else sorted(set(params) - accepted)
            if bad:
                raise ValueError(
                    f"scenario_kwargs {bad} are not parameters of scenario {name!r}; it accepts "
                    f"{sorted(accepted - set(ENV_PARAMS))}"
                )
            if isinstance(scenario_factory(name), ConfigScenario):
                hints = _hints(ScenarioConfig)
                for k, v in params.items():
                    path = f"scenario_kwargs[{k!r}]"
                    if isinstance(v, dict) and is_dataclass(hints[k]):  # e.g. jitter
                        params[k] = v = dataclass_from_dict(path, hints[k], v)
                    check_value(path, v, hints[k])
            check_scenario_params(name, params)
        object.__setattr__(self, "scenario_kwargs", tuple(sorted(params.items())))

    @property
    def scenarios(self) -> list[str]:
        """The scenario names: one, or a mix (``"straight,cluttered"``) drawn per episode."""
        return [s.strip() for s in self.scenario.split(",") if s.strip()] or [""]

    @property
    def max_episode_steps(self) -> int:
        """Steps of an episode: ``round(episode_s · control_hz)`` (500 at the defaults)."""
        return round(self.episode_s * self.control_hz)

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
        """Build from ``gymnasium.make`` keyword arguments; unknown names raise, listing the
        accepted ones."""
        valid = {f.name for f in fields(cls)}
        bad = sorted(set(kwargs) - valid)
        if bad:
            raise ValueError(f"unknown FollowEnv arguments {bad}; accepted: {sorted(valid)}")
        return cls(**kwargs)
