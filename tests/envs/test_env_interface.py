"""The env as an RL researcher drives it: episode summaries, rendering on demand, scenarios
from a registry with parameters, domain randomisation, episode length in seconds, the Dict
observation, RecordVideo, and the validation of arguments and reset options."""

from __future__ import annotations

import math

import cv2
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import jitgym
from jitgym.envs.config import (
    NESTED,
    ConfigTypeError,
    DomainRandomization,
    FollowConfig,
    check_fields,
)
from jitgym.sim import scenarios
from jitgym.sim.scenarios import ScenarioConfig, build_scenario, scenario_config, scenario_names

ORACLE = {"perception": "oracle", "scenario": "straight"}
ZERO = np.zeros(4, dtype=np.float32)
SPIN = np.array([0.0, 0.0, 0.0, 1.0], dtype=np.float32)  # turn away from the target


def _episode(env, seed: int, steps: int, action=ZERO):
    obs, info = env.reset(seed=seed)
    out = [(obs, 0.0, info)]
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(action)
        out.append((obs, r, info))
        if term or trunc:
            break
    return out


# ---- episode summary -----------------------------------------------------------------------
def test_follow_summary_at_truncation_and_at_termination():
    env = gym.make("jitgym/Follow-v1", max_episode_steps=6, **ORACLE)
    env.reset(seed=0)
    for k in range(1, 7):
        _, _, term, trunc, info = env.step(ZERO)
        summary = info["follow_summary"]
        assert summary["episode_steps"] == k  # the episode so far, on every step
    assert trunc and not term
    assert summary["duration_s"] == pytest.approx(0.6)
    assert summary["time_in_view_s"] == pytest.approx(0.6) and summary["fraction_in_view"] == 1.0
    assert summary["target_id_switches"] == info["target_id_switches"] == 0
    assert 0.0 <= summary["fraction_in_band"] <= 1.0  # v1: the distance band
    assert set(summary) >= {"mean_distance_error_m", "max_lost_time_s", "max_mislead_time_s"}
    env.close()

    env = gym.make("jitgym/Follow-v1", lost_timeout_s=0.2, **ORACLE)
    env.reset(seed=0)
    for _ in range(100):
        _, _, term, trunc, info = env.step(SPIN)
        if term:
            break
    assert term and info["termination_reason"] == "lost"
    summary = info["follow_summary"]
    assert summary["max_lost_time_s"] > 0.2 and summary["fraction_in_view"] < 1.0
    assert summary["time_in_view_s"] < summary["duration_s"]
    v0 = gym.make("jitgym/Follow-v0", **ORACLE)
    v0.reset(seed=0)
    assert "fraction_in_band" not in v0.step(ZERO)[4]["follow_summary"]  # no band in v0
    v0.close()
    env.close()


def test_a_step_after_the_episode_ended_raises_until_reset():
    env = gym.make("jitgym/Follow-v1", episode_s=0.3, **ORACLE)
    env.reset(seed=0)
    for _ in range(3):
        _, _, term, trunc, _ = env.step(ZERO)
    assert trunc and not term
    with pytest.raises(RuntimeError, match=r"after the episode ended \(truncated at episode_s"):
        env.step(ZERO)
    env.reset(seed=1)
    env.step(ZERO)  # a reset starts the next episode
    env.close()

    env = gym.make("jitgym/Follow-v1", lost_timeout_s=0.2, **ORACLE)
    env.reset(seed=0)
    term = False
    while not term:
        _, _, term, _, _ = env.step(SPIN)
    with pytest.raises(RuntimeError, match=r"after the episode ended \(lost"):
        env.step(ZERO)
    env.close()


# ---- rendering on demand -------------------------------------------------------------------
def test_rgb_array_renders_only_when_render_is_called():
    """With an image-free backend the step renders nothing; ``render()`` draws the view once
    per step (a second call reuses it); episodes equal those of ``render_mode=None``."""
    env = gym.make("jitgym/Follow-v1", render_mode="rgb_array", **ORACLE)
    camera = env.unwrapped.camera
    renders = []
    real_render = camera.render

    def counting_render(*args, **kwargs):
        renders.append(1)
        return real_render(*args, **kwargs)

    camera.render = counting_render
    rendered = _episode(env, seed=4, steps=5)
    assert len(renders) == 0
    frame = env.render()
    assert frame.shape == (288, 512, 3) and len(renders) == 1
    env.render()
    assert len(renders) == 1  # the same step's view, drawn once
    env.step(ZERO)
    env.render()
    assert len(renders) == 2
    env.close()

    plain = gym.make("jitgym/Follow-v1", **ORACLE)
    for (oa, ra, ia), (ob, rb, ib) in zip(rendered, _episode(plain, 4, 5), strict=True):
        assert np.array_equal(oa, ob) and ra == rb and ia == ib
    plain.close()


# ---- scenarios: registry and parameters ----------------------------------------------------
def open_field(seed: int, follow_distance_m: float, follow_height_m: float, walkers: int = 0):
    """A custom factory: straight walk, no obstacles, ``walkers`` bystanders."""
    cfg = ScenarioConfig(
        name="test-open-field",
        target_path="straight",
        n_bystanders=(walkers, walkers),
        n_scenery_obstacles=(0, 0),
        follow_distance_m=follow_distance_m,
        follow_height_m=follow_height_m,
    )
    return build_scenario(cfg, seed)


@pytest.fixture(autouse=True)
def scenario_registry(monkeypatch):
    """Scenarios a test registers are gone after it (other tests list every registered one)."""
    monkeypatch.setattr(scenarios, "_FACTORIES", dict(scenarios._FACTORIES))


@pytest.fixture
def open_field_registered(scenario_registry):
    jitgym.register_scenario("test-open-field", open_field)
    return "test-open-field"


def test_a_registered_scenario_runs_through_make_and_the_batched_env(open_field_registered):
    name = open_field_registered
    assert name in scenario_names()
    kwargs = {"scenario": name, "scenario_kwargs": {"walkers": 2}, "perception": "oracle"}
    env = gym.make("jitgym/Follow-v1", **kwargs)
    _, info = env.reset(seed=3)
    assert info["scenario"] == name and env.unwrapped.scenario.obstacles == ()
    assert [p.role for p in env.unwrapped.sim.people] == ["target", "bystander", "bystander"]
    for _ in range(5):
        obs, _, term, _, _ = env.step(ZERO)
        assert env.observation_space.contains(obs) and not term
    env.close()

    n, actions = 2, np.random.default_rng(0).uniform(-1, 1, (8, 2, 4)).astype(np.float32)
    runs = []
    for mode, extra in (("vector_entry_point", {}), ("sync", {"ray_caster": "analytic"})):
        venv = gym.make_vec(
            "jitgym/Follow-v1", num_envs=n, vectorization_mode=mode, **kwargs, **extra
        )
        obs, info = venv.reset(seed=5)
        got = [obs]
        for a in actions:
            got.append(venv.step(a)[0])
        venv.close()
        runs.append(np.array(got))
    np.testing.assert_allclose(runs[0], runs[1], rtol=0, atol=1e-5)


def test_scenario_kwargs_reach_the_builtin_factory():
    env = gym.make(
        "jitgym/Follow-v1",
        perception="oracle",
        scenario="crowd",
        scenario_kwargs={"n_bystanders": [3, 3], "n_distractors": 0},
    )
    env.reset(seed=0)
    roles = [p.role for p in env.unwrapped.sim.people]
    assert roles.count("bystander") == 3 and "distractor" not in roles
    assert env.unwrapped.scenario.config == scenario_config(
        "crowd", n_bystanders=(3, 3), n_distractors=0, follow_distance_m=4.0, follow_height_m=3.0
    )
    env.close()


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"scenario_kwargs": {"wind": 3}}, ValueError, r"scenario_kwargs \['wind'\] are not"),
        ({"scenario_kwargs": {"n_bystanders": "x"}}, TypeError, "n_bystanders.*tuple of 2"),
        ({"scenario_kwargs": {"target_speed_mps": (5, 6)}}, ValueError, "target_speed_mps"),
        ({"scenario_kwargs": {"follow_distance_m": 5}}, ValueError, "the env's own arguments"),
        ({"scenario_kwargs": [1]}, TypeError, "scenario_kwargs must be a dict"),
    ],
)
def test_scenario_kwargs_are_validated(kwargs, error, match):
    with pytest.raises(error, match=match):
        gym.make("jitgym/Follow-v1", perception="oracle", **kwargs)


def test_scenario_kwargs_of_a_custom_factory_are_checked_against_its_signature(
    open_field_registered,
):
    with pytest.raises(ValueError, match=r"\['crowd_size'\] are not parameters.*\['walkers'\]"):
        FollowConfig(scenario=open_field_registered, scenario_kwargs={"crowd_size": 3})


def test_register_scenario_refuses_builtins_duplicates_and_bad_factories():
    with pytest.raises(ValueError, match="built-in scenario"):
        jitgym.register_scenario("straight", open_field)
    jitgym.register_scenario("test-dup", ScenarioConfig(name="ignored"))
    assert scenario_config("test-dup").name == "test-dup"  # registered under its name
    with pytest.raises(ValueError, match="already registered"):
        jitgym.register_scenario("test-dup", open_field)
    jitgym.register_scenario("test-dup", open_field, overwrite=True)
    with pytest.raises(ValueError, match="without commas"):
        jitgym.register_scenario("a,b", open_field)
    with pytest.raises(TypeError, match="callable"):
        jitgym.register_scenario("test-bad", 42)
    jitgym.register_scenario("test-no-env-args", lambda seed: None)
    with pytest.raises(ValueError, match="must take the keywords"):
        FollowConfig(scenario="test-no-env-args")


# ---- domain randomisation ------------------------------------------------------------------
RANGES = {
    "mass_scale": (0.8, 1.3),
    "drag_scale": (0.5, 2.0),
    "motor_constant_scale": (0.9, 1.2),
    "jitter_scale": (0.0, 3.0),
}


def test_domain_randomization_draws_per_episode_within_the_ranges():
    env = gym.make("jitgym/Follow-v1", domain_randomization=RANGES, **ORACLE)
    u = env.unwrapped
    draws = []
    for seed in range(3):
        _, info = env.reset(seed=seed)
        d = info["domain_randomization"]
        assert list(d) == list(RANGES)
        for k, (lo, hi) in RANGES.items():
            assert lo <= d[k] <= hi
        params = u.sim.drone.params
        assert params.mass_kg == pytest.approx(1.5 * d["mass_scale"])
        assert params.drag_coeff == pytest.approx(
            tuple(c * d["drag_scale"] for c in (0.3, 0.3, 0.45))
        )
        assert params.kf == pytest.approx(7.6e-8 * d["motor_constant_scale"])
        assert u.sim.controller.params == params  # the cascade flies the drawn airframe
        base = u.scenario.config.jitter
        assert u.sim.disturbance.config.gust_std_n == pytest.approx(
            base.gust_std_n * d["jitter_scale"]
        )
        env.step(ZERO)
        draws.append(d)
    assert len({d["mass_scale"] for d in draws}) == 3
    env.close()


def test_unit_ranges_give_the_unrandomised_episodes():
    """The draws come from a generator of their own: ranges of width zero at 1 fly the default
    episode bit for bit (so turning randomisation on perturbs nothing else)."""
    ones = {k: (1.0, 1.0) for k in RANGES}
    a = _episode(gym.make("jitgym/Follow-v1", **ORACLE), 2, 30, SPIN)
    b = _episode(gym.make("jitgym/Follow-v1", domain_randomization=ones, **ORACLE), 2, 30, SPIN)
    assert "domain_randomization" not in a[0][2] and "domain_randomization" in b[0][2]
    for (oa, ra, _), (ob, rb, _) in zip(a, b, strict=True):
        assert np.array_equal(oa, ob) and ra == rb
    c = _episode(gym.make("jitgym/Follow-v1", domain_randomization=RANGES, **ORACLE), 2, 30, SPIN)
    assert not all(np.array_equal(x[0], y[0]) for x, y in zip(a, c, strict=False))


def test_perception_strength_is_drawn_for_the_perception_error_models():
    env = gym.make(
        "jitgym/Follow-v1",
        scenario="straight",
        perception="jittrack-pem",
        domain_randomization={"perception_strength": (0.5, 2.0)},
    )
    _, info = env.reset(seed=0)
    s = info["domain_randomization"]["perception_strength"]
    assert 0.5 <= s <= 2.0 and env.unwrapped.backend.sampler.strength == s
    env.close()
    with pytest.raises(ValueError, match="needs a perception-error model"):
        FollowConfig(perception="oracle", domain_randomization={"perception_strength": (0, 1)})
    with pytest.raises(ValueError, match="not both"):
        FollowConfig(
            perception="jittrack-pem",
            perception_kwargs={"strength": 1.0},
            domain_randomization={"perception_strength": (0, 1)},
        )


@pytest.mark.parametrize(
    "ranges, match",
    [
        ({"mass_scale": (1.2, 0.8)}, r"mass_scale must be \(low, high\) with 0.5 <= low"),
        ({"drag_scale": (0.5, 9.0)}, "drag_scale"),
        ({"mass_scale": (1.0, 2.0), "motor_constant_scale": (0.5, 1.0)}, "thrust-to-weight"),
        ({"jitter_scale": 2.0}, "jitter_scale must be a tuple of 2 values"),
        ({"mass_scale": (1.0, math.nan)}, r"mass_scale\[1\] must be finite"),
        ({"gravity_scale": (1, 1)}, r"unknown domain_randomization fields \['gravity_scale'\]"),
    ],
)
def test_bad_randomization_ranges_raise_naming_them(ranges, match):
    with pytest.raises((ValueError, TypeError), match=match):
        FollowConfig(domain_randomization=ranges)


# ---- episode length in seconds -------------------------------------------------------------
def test_control_hz_20_with_the_default_episode_s_runs_50_s():
    env = gym.make(
        "jitgym/Follow-v1", control_hz=20, lost_timeout_s=100.0, mislead_timeout_s=100.0, **ORACLE
    )
    assert env.spec.max_episode_steps == 1000 and env.unwrapped.config.episode_s == 50.0
    env.reset(seed=0)
    steps, term, trunc = 0, False, False
    while not (term or trunc):
        _, _, term, trunc, info = env.step(ZERO)
        steps += 1
    assert (steps, term, trunc) == (1000, False, True)
    assert info["time_s"] == pytest.approx(50.0)
    env.close()


def test_max_episode_steps_of_make_ends_episodes_sooner():
    env = gym.make("jitgym/Follow-v1", max_episode_steps=3, **ORACLE)
    assert env.spec.max_episode_steps == 3
    assert len(_episode(env, 0, 10)) == 4  # the reset and 3 steps
    env.close()
    env = gym.make("jitgym/Follow-v1", episode_s=0.4, **ORACLE)
    assert env.spec.max_episode_steps == 4 and len(_episode(env, 0, 10)) == 5
    env.close()


# ---- Dict observation ----------------------------------------------------------------------
def test_dict_observation_passes_the_checkers_and_holds_the_flat_layout():
    env = gym.make("jitgym/Follow-v1", observation_mode="dict", **ORACLE)
    space = env.observation_space
    assert isinstance(space, gym.spaces.Dict)
    layout = env.unwrapped.observation_layout
    assert list(space) == layout.names()
    gym_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=True)
    flat = gym.make("jitgym/Follow-v1", **ORACLE)
    for (od, _, _), (of, _, _) in zip(_episode(env, 1, 5), _episode(flat, 1, 5), strict=True):
        assert space.contains(od)
        for name in layout.names():
            assert np.array_equal(od[name], of[layout[name]])
    env.close()
    flat.close()


def test_dict_observation_in_the_batched_env():
    kwargs = {"num_envs": 2, "vectorization_mode": "vector_entry_point", **ORACLE}
    venvs = [
        gym.make_vec("jitgym/Follow-v1", observation_mode=m, **kwargs) for m in ("dict", "flat")
    ]
    layout = venvs[0].unwrapped.observation_layout
    got = [v.reset(seed=0)[0] for v in venvs]
    for _ in range(3):
        for name in layout.names():
            assert np.array_equal(got[0][name], got[1][:, layout[name]])
        assert venvs[0].observation_space.contains(got[0])
        got = [v.step(np.zeros((2, 4), np.float32))[0] for v in venvs]
    for v in venvs:
        v.close()


# ---- RecordVideo ---------------------------------------------------------------------------
def test_record_video_writes_an_mp4(tmp_path):
    from jitgym.envs.video import RecordVideo

    env = RecordVideo(
        gym.make("jitgym/Follow-v1", render_mode="rgb_array", max_episode_steps=5, **ORACLE),
        str(tmp_path),
        name_prefix="follow",
    )
    env.reset(seed=0)
    trunc = False
    while not trunc:
        *_, trunc, _ = env.step(ZERO)
    env.close()
    path = tmp_path / "follow-episode-0.mp4"
    assert path.is_file()
    video = cv2.VideoCapture(str(path))
    frames = int(video.get(cv2.CAP_PROP_FRAME_COUNT))
    ok, frame = video.read()
    video.release()
    assert ok and frame.shape == (288, 512, 3) and frames == 6  # the reset's frame and 5 steps


# ---- validation ----------------------------------------------------------------------------
TYPE = ConfigTypeError


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"follow_distance_m": "4"}, TYPE, r"follow_distance_m must be a finite number, got '4'"),
        ({"scenario": 5}, TYPE, r"scenario must be a string, got 5 \(int\)"),
        ({"reward_weights": [1, 2]}, TYPE, "reward_weights must be a RewardWeights or a dict"),
        ({"reward_weights": {"track": "1"}}, TYPE, "reward_weights.track must be a finite"),
        ({"start_position_noise_m": math.nan}, ValueError, "start_position_noise_m must be finite"),
        ({"start_yaw_noise_deg": -1.0}, ValueError, "start_yaw_noise_deg must be in"),
        ({"action_limits": {"max_up_mps": math.inf}}, ValueError, "max_up_mps must be finite"),
        ({"fusion": {"accel_std_xy": "x"}}, TYPE, "fusion.accel_std_xy must be a finite number"),
        ({"lock": {"designation_frames": 2.5}}, TYPE, "lock.designation_frames must be an int"),
        ({"odometry": {"position_std_m": math.inf}}, ValueError, "position_std_m must be finite"),
        ({"camera_width": True}, TYPE, "camera_width must be an int"),
        ({"follow_band_m": "2"}, TYPE, "follow_band_m must be a finite number or None"),
        ({"perception_kwargs": [1, 2]}, TYPE, "perception_kwargs must be a dict"),
        ({"episode_s": 0.0}, ValueError, "episode_s must be in"),
        ({"episode_s": math.inf}, ValueError, "episode_s must be finite"),
        ({"observation_mode": "image"}, ValueError, "observation_mode must be one of"),
        ({"render_mode": 1}, TYPE, "render_mode must be a string or None"),
    ],
)
def test_config_values_of_wrong_type_or_not_finite_raise_naming_the_field(kwargs, error, match):
    with pytest.raises(error, match=match):
        FollowConfig.from_kwargs(**kwargs)
    if "render_mode" in kwargs:
        return  # gymnasium.make reads render_mode itself, before the env sees it
    with pytest.raises(error, match=match):
        gym.make("jitgym/Follow-v1", **{"perception": "oracle", **kwargs})


def test_config_type_errors_are_value_errors_too():
    """``ConfigTypeError`` is a TypeError and a ValueError: the CLI reports it as one line."""
    with pytest.raises(ValueError):
        FollowConfig(follow_distance_m="4")
    with pytest.raises(TypeError):
        FollowConfig(follow_distance_m="4")


@pytest.mark.parametrize(
    "options, error, match",
    [
        ([1, 2], TYPE, r"reset options must be a dict .* got \[1, 2\] \(list\)"),
        ({"seed": 3}, ValueError, r"unknown reset options \['seed'\]; accepted: \['scenario_"),
        ({"scenario_seed": "x"}, TYPE, r"options\['scenario_seed'\] must be an int"),
        ({"scenario_seed": 2.0}, TYPE, r"options\['scenario_seed'\] must be an int"),
        ({"scenario_seed": -1}, ValueError, r"must be in \[0, 2\*\*31\)"),
    ],
)
def test_reset_options_are_validated(options, error, match):
    env = gym.make("jitgym/Follow-v1", **ORACLE)
    with pytest.raises(error, match=match):
        env.reset(options=options)
    _, info = env.reset(options={"scenario_seed": 12})
    assert info["scenario_seed"] == 12
    env.close()


FIELDS = [f for f in FollowConfig.__dataclass_fields__]
_numbers = st.one_of(
    st.integers(-(10**6), 10**6), st.floats(allow_nan=True, allow_infinity=True), st.booleans()
)
_values = st.one_of(
    st.none(),
    _numbers,
    st.text(max_size=6),
    st.sampled_from(["occlusion", "straight,crowd", "oracle", "jittrack-pem", "rgb_array", "dict"]),
    st.lists(_numbers, max_size=3),
    st.tuples(_numbers, _numbers),
    st.dictionaries(
        st.one_of(
            st.sampled_from(
                [f for cls in NESTED.values() for f in cls.__dataclass_fields__]
                + ["n_bystanders", "target_path", "strength"]
            ),
            st.text(max_size=4),
        ),
        st.one_of(_numbers, st.text(max_size=3), st.tuples(_numbers, _numbers)),
        max_size=3,
    ),
)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.sampled_from([*FIELDS, "wind"]), _values, max_size=4))
def test_random_arguments_raise_only_the_documented_errors_or_build_a_valid_config(kwargs):
    try:
        cfg = FollowConfig.from_kwargs(**kwargs)
    except (ValueError, TypeError):  # the documented ones (ConfigTypeError is both)
        return
    check_fields(cfg)  # every field, nested ones too, of its type and finite
    assert cfg.max_episode_steps >= 1 and set(cfg.scenarios) <= set(scenario_names())
    assert isinstance(cfg.domain_randomization, DomainRandomization)


def test_registrations_end_with_their_test():
    """(This module's tests registered test-* scenarios before it.)"""
    assert not [n for n in scenario_names() if n.startswith("test-")]
