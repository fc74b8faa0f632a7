"""The follow benchmark: deterministic over workers, Wilson intervals, the CLI's outputs."""

import csv
import json
import re
from dataclasses import asdict, replace

import pytest

from jitgym.bench.follow import (
    EpisodeResult,
    run_benchmark,
    summarize,
    wilson_interval,
)
from jitgym.cli import main

TIMING_FIELDS = ("policy_ms_median", "wall_s")


def without_timings(episodes):
    return [{k: v for k, v in asdict(e).items() if k not in TIMING_FIELDS} for e in episodes]


def test_same_seeds_give_the_same_table_with_one_and_two_workers():
    kwargs = dict(
        policies=["planner", "pursuit"],
        scenarios=["cluttered"],
        episodes=2,
        seed_start=3,
        max_episode_steps=15,
        progress=False,
    )
    one = run_benchmark(workers=1, **kwargs)
    two = run_benchmark(workers=2, **kwargs)
    assert [e.seed for e in one.episodes] == [3, 4, 3, 4]
    assert all(e.length == 15 and e.termination_reason == "time_limit" for e in one.episodes)
    assert without_timings(one.episodes) == without_timings(two.episodes)
    assert one.summary == two.summary
    # Different seeds fly different episodes (the comparison above is not vacuous).
    rewards = {(e.policy, e.seed): e.total_reward for e in one.episodes}
    assert rewards[("planner", 3)] != rewards[("planner", 4)]


def test_wilson_interval_golden_values():
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(50, 50) == pytest.approx((0.9287, 1.0), abs=1e-4)
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(11, 10)


def test_summary_counts_outcomes():
    base = EpisodeResult(
        "planner", "cluttered", "oracle", 0, True, "time_limit", False, "", False, False,
        1, 0.2, 1.0, 0.9, 100.0, 500, 5.0, 10.0,
    )  # fmt: skip
    crash = replace(
        base,
        seed=1,
        success=False,
        termination_reason="collision",
        collision=True,
        collision_kind="obstacle",
        length=100,
        id_switches=3,
    )
    lost = replace(base, seed=2, success=False, termination_reason="lost", lost=True)
    (row,) = summarize([base, crash, lost])
    assert (row.episodes, row.successes, row.collisions) == (3, 1, 1)
    assert row.lost_rate == pytest.approx(1 / 3) and row.mislead_rate == 0.0
    assert row.mean_id_switches == pytest.approx(5 / 3)
    assert row.mean_length == pytest.approx(1100 / 3)
    assert (row.success_ci_low, row.success_ci_high) == pytest.approx(wilson_interval(1, 3))


def test_cli_writes_the_table_csv_chart_and_json(tmp_path, capsys):
    out = tmp_path / "bench"
    code = main(
        [
            "benchmark", "follow", "--policies", "pursuit", "--scenarios", "straight",
            "--episodes", "2", "--max-episode-steps", "5", "--workers", "1",
            "--out", str(out), "--no-progress", "--json",
        ]
    )  # fmt: skip
    assert code == 0
    lines = capsys.readouterr().out.strip().splitlines()
    result = json.loads(lines[-1])
    assert result["summary"][0]["episodes"] == 2 and result["summary"][0]["policy"] == "pursuit"
    assert any(line.startswith("| pursuit | straight | oracle | 2 |") for line in lines)
    with open(out / "episodes.csv", newline="") as handle:
        assert [row["seed"] for row in csv.DictReader(handle)] == ["0", "1"]
    assert (out / "summary.csv").exists() and (out / "success_rates.png").stat().st_size > 1000
    assert result["outputs"]["video_pursuit"].endswith(".mp4")
    assert (out / "pursuit_straight_seed0.mp4").stat().st_size > 1000


@pytest.fixture
def benchmark_kwargs(monkeypatch):
    """What ``jitgym benchmark follow`` passes to ``run_benchmark`` (which then exits 0)."""
    import jitgym.bench.follow as follow

    seen = {}

    def fake_run_benchmark(**kwargs):
        seen.update(kwargs)
        raise SystemExit(0)

    monkeypatch.setattr(follow, "run_benchmark", fake_run_benchmark)
    return seen


def test_paper_preset_fills_only_what_is_not_given(benchmark_kwargs, tmp_path):
    seen = benchmark_kwargs
    with pytest.raises(SystemExit):
        main(
            ["benchmark", "follow", "--preset", "paper", "--episodes", "3", "--out", str(tmp_path)]
        )
    assert seen["policies"] == ["planner"] and seen["scenarios"] == ["occlusion"]
    assert seen["perceptions"] == ["jittrack", "motr-baseline"] and seen["episodes"] == 3
    assert seen["seed_start"] == 0
    seen.clear()
    with pytest.raises(SystemExit):
        main(["benchmark", "follow", "--preset", "rl", "--out", str(tmp_path / "rl")])
    assert seen["policies"] == ["planner", "ppo-follow"] and len(seen["scenarios"]) == 5
    assert seen["perceptions"] == ["jittrack", "oracle", "jittrack-pem"]
    assert seen["seed_start"] == 100_000 and seen["episodes"] == 50
    seen.clear()
    with pytest.raises(SystemExit):
        main(
            [
                "benchmark",
                "follow",
                "--preset",
                "rl",
                "--seed-start",
                "7",
                "--out",
                str(tmp_path / "s"),
            ]
        )
    assert seen["seed_start"] == 7


def test_bad_names_are_rejected_with_the_choices():
    with pytest.raises(ValueError, match="unknown scenario 'nowhere'"):
        run_benchmark(["pursuit"], ["nowhere"], episodes=1, progress=False)
    with pytest.raises(ValueError, match="unknown policy"):
        run_benchmark(["nobody"], ["straight"], episodes=1, progress=False)


def test_bench_planner_smoke(capsys):
    code = main(
        [
            "bench", "planner", "--episodes", "1", "--max-episode-steps", "12",
            "--synthetic-scenes", "2", "--no-progress", "--json",
        ]
    )  # fmt: skip
    assert code == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    env = result["env"]
    assert env["steps"] == 12 and env["replans"] >= 1
    assert env["replan_ms"]["median"] > 0 and env["step_ms"]["n"] == 12
    assert result["synthetic"]["n"] == 2
    assert 0 < env["velocity_over_limit"]["max"] <= 1.1


def test_representative_episode_is_the_median_of_the_common_outcome(tmp_path):
    from jitgym.bench.follow import BenchmarkResult, representative_episodes, write_videos

    base = EpisodeResult(
        "pursuit", "straight", "oracle", 0, True, "time_limit", False, "", False, False,
        0, 0.2, 1.0, 0.9, 100.0, 5, 5.0, 10.0,
    )  # fmt: skip
    eps = [
        replace(base, seed=0, mean_distance_error_m=0.9),
        replace(base, seed=1, mean_distance_error_m=0.1),
        replace(base, seed=2, mean_distance_error_m=0.5),
        replace(base, seed=3, success=False, mean_distance_error_m=0.3),
        replace(base, policy="planner", seed=4, success=False, mean_distance_error_m=0.4),
    ]
    chosen = representative_episodes(eps)
    assert [(e.policy, e.seed) for e in chosen] == [("pursuit", 2), ("planner", 4)]
    result = BenchmarkResult(eps[:1], [], 0.0)
    videos = write_videos(result, tmp_path, max_episode_steps=5, progress=False)
    assert set(videos) == {"pursuit"}
    assert (tmp_path / "pursuit_straight_seed0.mp4").stat().st_size > 1000


def test_demo_flies_every_policy_with_the_tracker_and_writes_table_chart_videos(tmp_path, capsys):
    # The README's main job at a tiny budget: the frozen JitTrack in the loop (real rendering
    # and the shipped checkpoint), two policies, one short episode each.
    out = tmp_path / "demo"
    code = main(
        [
            "demo", "--policies", "pursuit,planner", "--episodes", "1", "--workers", "1",
            "--max-episode-steps", "8", "--out", str(out), "--no-progress", "--json",
        ]
    )  # fmt: skip
    assert code == 0
    lines = capsys.readouterr().out.strip().splitlines()
    result = json.loads(lines[-1])
    rows = {(r["policy"], r["scenario"], r["perception"]) for r in result["summary"]}
    assert rows == {("pursuit", "occlusion", "jittrack"), ("planner", "occlusion", "jittrack")}
    assert any(line.startswith("| planner | occlusion | jittrack | 1 |") for line in lines)
    assert (out / "success_rates.png").stat().st_size > 1000
    for policy in ("pursuit", "planner"):
        assert (out / f"{policy}_occlusion_seed0.mp4").stat().st_size > 1000


def test_default_demo_policies_are_the_planner_and_the_shipped_learned_ones():
    from jitgym.demo import default_demo_policies

    # ppo-follow ships under policies/ with its model card; the scripted pursuit is only the
    # stand-in for when no learned policy is shipped.
    names = default_demo_policies()
    assert names[0] == "planner" and "ppo-follow" in names and "pursuit" not in names


HOVER_MODULE = """
import numpy as np


def hover(obs):
    return np.zeros(4, np.float32)
"""


def test_env_version_1_fails_a_drone_that_stays_behind(tmp_path, monkeypatch):
    """A drone that hovers while the target walks away (past 6 m within 2 s) is still a v0
    success over 40 steps, and fails v1's distance band."""
    import sys

    (tmp_path / "hover_policies.py").write_text(HOVER_MODULE)
    monkeypatch.chdir(tmp_path)
    monkeypatch.delitem(sys.modules, "hover_policies", raising=False)
    kwargs = dict(
        policies=["hover_policies:hover"],
        scenarios=["straight"],
        episodes=1,
        max_episode_steps=40,
        workers=1,
        progress=False,
    )
    v0 = run_benchmark(env_version=0, **kwargs).episodes[0]
    v1 = run_benchmark(**kwargs).episodes[0]
    assert v0.termination_reason == v1.termination_reason == "time_limit"
    assert v0.mean_distance_error_m == v1.mean_distance_error_m > 2.0
    assert v0.success and not v1.success
    with pytest.raises(ValueError, match="env version must be one of"):
        run_benchmark(env_version=3, **kwargs)


def test_env_kwargs_fly_a_row_per_setting_named_in_the_csv_and_json(tmp_path, capsys):
    out = tmp_path / "faults"
    settings = '[{}, {"camera_drop_prob": 0.2}, {"perception_latency_steps": 3}]'
    code = main(
        [
            "benchmark", "follow", "--policies", "pursuit", "--scenarios", "straight",
            "--perception", "jittrack-pem", "--episodes", "2", "--max-episode-steps", "20",
            "--workers", "1", "--no-videos", "--no-progress", "--json",
            "--env-kwargs", settings, "--out", str(out),
        ]
    )  # fmt: skip
    assert code == 0
    lines = capsys.readouterr().out.strip().splitlines()
    result = json.loads(lines[-1])
    names = ["none", "camera_drop_prob=0.2", "perception_latency_steps=3"]
    assert [row["env_setting"] for row in result["summary"]] == names
    assert result["env_settings"] == {
        "none": {},
        "camera_drop_prob=0.2": {"camera_drop_prob": 0.2},
        "perception_latency_steps=3": {"perception_latency_steps": 3},
    }
    assert any(line.endswith("| camera_drop_prob=0.2 |") for line in lines)
    with open(out / "episodes.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0])[-1] == "env_setting"  # the new column comes last
    assert [(r["env_setting"], r["seed"]) for r in rows] == [(n, s) for n in names for s in "01"]
    with open(out / "summary.csv", newline="") as handle:
        assert list(next(csv.DictReader(handle)))[-1] == "env_setting"
    rewards = {(r["env_setting"], r["seed"]): float(r["total_reward"]) for r in rows}
    assert rewards[("camera_drop_prob=0.2", "0")] != rewards[("none", "0")]  # the fault flew


def test_without_env_kwargs_the_table_has_no_setting_column(tmp_path, capsys):
    from jitgym.bench.follow import format_table

    (row,) = summarize(
        [
            EpisodeResult(
                "planner", "cluttered", "oracle", 0, True, "time_limit", False, "", False,
                False, 1, 0.2, 1.0, 0.9, 100.0, 500, 5.0, 10.0,
            )
        ]
    )  # fmt: skip
    assert row.env_setting == "none"
    assert format_table([row]).splitlines()[0].endswith("| reward | length |")
    assert (
        format_table([replace(row, env_setting="lidar_drop_prob=0.3")])
        .splitlines()[0]
        .endswith("| length | env setting |")
    )


def test_faults_preset_fills_only_what_is_not_given(benchmark_kwargs, tmp_path):
    from jitgym.cli import FAULT_SETTINGS

    seen = benchmark_kwargs
    with pytest.raises(SystemExit):
        main(["benchmark", "follow", "--preset", "faults", "--out", str(tmp_path)])
    assert seen["policies"] == ["planner", "ppo-follow"]
    assert seen["scenarios"] == ["occlusion", "aggressive"]
    assert seen["perceptions"] == ["jittrack-pem"] and seen["episodes"] == 50
    assert seen["seed_start"] == 100_000
    assert (
        seen["env_settings"]
        == FAULT_SETTINGS
        == [
            {},
            {"camera_drop_prob": 0.2},
            {"lidar_drop_prob": 0.3},
            {"perception_latency_steps": 3},
        ]
    )
    seen.clear()
    with pytest.raises(SystemExit):
        main(
            [
                "benchmark", "follow", "--preset", "faults", "--env-kwargs",
                '{"lidar_drop_prob": 0.5}', "--out", str(tmp_path / "s"),
            ]
        )  # fmt: skip
    assert seen["env_settings"] == [{"lidar_drop_prob": 0.5}]
    seen.clear()
    with pytest.raises(SystemExit):  # the other presets fly the defaults only
        main(["benchmark", "follow", "--preset", "rl", "--out", str(tmp_path / "rl")])
    assert seen["env_settings"] is None


@pytest.mark.parametrize(
    "settings, match",
    [
        ('{"camera_drop_prob": 2}', r"camera_drop_prob must be a probability in \[0, 1\], got 2"),
        ('{"perception_latency_steps": "3"}', "perception_latency_steps must be an int"),
        ('{"wind": 1}', r"unknown FollowEnv arguments \['wind'\]"),
        ('{"scenario": "crowd"}', r"sets \['scenario'\], which the benchmark sets itself "
         r"\(with --scenarios\)"),
        ("[{}, {}]", "holds the setting 'none' twice"),
        ("camera_drop_prob=0.2", "--env-kwargs must be a JSON object of FollowConfig fields"),
        ("[1, 2]", "--env-kwargs must be a JSON object"),
    ],
)  # fmt: skip
def test_bad_env_kwargs_are_one_line_errors_naming_what_is_accepted(
    settings, match, tmp_path, capsys
):
    code = main(
        [
            "benchmark", "follow", "--policies", "pursuit", "--scenarios", "straight",
            "--episodes", "1", "--env-kwargs", settings, "--out", str(tmp_path / "bad"),
        ]
    )  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert re.search(match, err), err
