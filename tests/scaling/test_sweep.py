"""``python -m jitgym.scaling.sweep``: a Tune grid of train_rl.py runs, its table and the best."""

import csv
import json
import re
from pathlib import Path

import pytest

from jitgym.errors import JitGymUserError
from jitgym.scaling.sweep import load_config, main, train_rl_argv

TRAIN_RL = Path(__file__).resolve().parents[2] / "train_rl.py"
TINY_RUN = {
    "scenario": "straight",
    "total_timesteps": 64,
    "n_envs": 1,
    "vec_env": "dummy",
    "n_steps": 64,
    "batch_size": 32,
    "eval_freq": 64,
    "eval_episodes": 1,
    "checkpoint_freq": 10_000_000,
    "env_kwargs": '{"max_episode_steps": 20}',
}


def _write(path: Path, config: dict) -> Path:
    path.write_text(json.dumps(config))
    return path


def test_a_sweep_of_two_tiny_runs_writes_run_folders_and_names_the_best(
    ray_local, tmp_path, capsys
):
    config = _write(
        tmp_path / "sweep.json",
        {
            "out": str(tmp_path / "sweep"),
            "script": str(TRAIN_RL),
            "metric": "eval_mean_reward",
            "cpus_per_trial": 1,
            "args": TINY_RUN,
            "grid": {"learning_rate": [1e-4, 3e-3]},
        },
    )
    assert main([str(config), "--json"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(lines[-1])
    trials = summary["trials"]
    assert [t["trial"] for t in trials] == ["trial_000", "trial_001"]
    assert [t["params"] for t in trials] == [{"learning_rate": 1e-4}, {"learning_rate": 3e-3}]
    for t in trials:  # each trial is an ordinary train_rl.py run folder
        run = Path(t["run_dir"])
        assert (run / "final" / "policy.pt").is_file() and (run / "args.json").is_file()
        assert (
            json.loads((run / "args.json").read_text())["learning_rate"]
            == t["params"]["learning_rate"]
        )
        assert t["timesteps"] == 64
    best = max(trials, key=lambda t: t["eval_mean_reward"])
    assert summary["best"] == best["run_dir"]
    assert any(line.startswith(f"best: {best['run_dir']}") for line in lines)
    with open(tmp_path / "sweep" / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["trial"] for r in rows] == ["trial_000", "trial_001"]
    assert [float(r["eval_mean_reward"]) for r in rows] == [t["eval_mean_reward"] for t in trials]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"grid": {"learning_rat": [1e-4]}}, "'learning_rat' is not a train_rl.py option"),
        ({"grid": {"learning_rate": []}}, "grid learning_rate must be a non-empty list"),
        ({"grid": {"n_envs": [1.5]}}, re.escape("option n_envs takes int | None, got 1.5")),
        ({"grid": {"out": ["x"]}}, "`out` is the sweep's folder"),
        ({"metric": "loss"}, r"metric must be one of \['eval_mean_reward', 'eval_success_rate'\]"),
        ({"args": {**TINY_RUN, "eval_freq": 1000}}, "eval_freq 1000 > total_timesteps 64"),
        ({"trials": 3}, r"unknown keys \['trials'\]"),
    ],
)
def test_bad_sweep_files_are_refused_before_any_run(tmp_path, change, message):
    config = {
        "out": str(tmp_path / "sweep"),
        "script": str(TRAIN_RL),
        "args": TINY_RUN,
        "grid": {"learning_rate": [1e-4]},
        **change,
    }
    with pytest.raises(JitGymUserError, match=message):
        load_config(_write(tmp_path / "sweep.json", config))
    assert not (tmp_path / "sweep").exists()


def test_run_command_line_is_train_rl_flags():
    argv = train_rl_argv(TRAIN_RL, {"learning_rate": 0.001, "progress_bar": False}, Path("r"))
    assert argv[1:] == [
        str(TRAIN_RL), "--out", "r", "--no-progress-bar", "--learning-rate", "0.001",
        "--no-progress-bar",
    ]  # fmt: skip
