"""The follow benchmark through the batched vector env: the single env's table for the same
seeds (with the analytic ray caster the batched env uses)."""

from dataclasses import asdict

import pytest

from jitgym.bench.follow import format_table, run_benchmark

TIMING_FIELDS = ("policy_ms_median", "wall_s")


def test_batched_benchmark_table_equals_the_single_env_table():
    """Two slots for three seeds (a slot flies a second episode after a reset with a mask), the
    pursuit policy and the planner (which reads its slot's sensor accessor), episodes that end
    at different steps."""
    kwargs = dict(
        policies=["pursuit", "planner"],
        scenarios=["crowd", "aggressive"],
        episodes=3,
        seed_start=5,
        max_episode_steps=30,
        progress=False,
        workers=1,
        ray_caster="analytic",
    )
    single = run_benchmark(vec_env="single", **kwargs)
    batched = run_benchmark(vec_env="batched", num_envs=2, **kwargs)
    assert format_table(batched.summary) == format_table(single.summary)
    assert len(batched.episodes) == len(single.episodes) == 12
    for b, s in zip(batched.episodes, single.episodes, strict=True):
        b, s = asdict(b), asdict(s)
        for key in TIMING_FIELDS:
            b.pop(key), s.pop(key)
        for key, value in s.items():
            if isinstance(value, float):
                assert b[key] == pytest.approx(value, rel=0, abs=1e-5), key
            else:
                assert b[key] == value, key


def test_batched_benchmark_rejects_bad_settings():
    with pytest.raises(ValueError, match="vec_env"):
        run_benchmark(["pursuit"], ["straight"], episodes=1, progress=False, vec_env="gpu")
    with pytest.raises(ValueError, match="num_envs"):
        run_benchmark(
            ["pursuit"], ["straight"], episodes=1, progress=False, vec_env="batched", num_envs=0
        )


def test_batched_benchmark_flies_the_env_settings_as_the_single_env():
    """A row per env setting (sensor faults here), grouped per setting in the batched env."""
    kwargs = dict(
        policies=["pursuit"],
        scenarios=["occlusion"],
        perceptions=["jittrack-pem"],
        episodes=2,
        max_episode_steps=15,
        progress=False,
        workers=1,
        ray_caster="analytic",
        env_settings=[{}, {"camera_drop_prob": 0.3, "perception_latency_steps": 2}],
    )
    single = run_benchmark(vec_env="single", **kwargs)
    batched = run_benchmark(vec_env="batched", num_envs=2, **kwargs)
    assert [r.env_setting for r in single.summary] == [
        "none",
        "camera_drop_prob=0.3;perception_latency_steps=2",
    ]
    assert format_table(batched.summary) == format_table(single.summary)
    for b, s in zip(batched.episodes, single.episodes, strict=True):
        assert b.env_setting == s.env_setting and b.total_reward == pytest.approx(
            s.total_reward, rel=0, abs=1e-5
        )
