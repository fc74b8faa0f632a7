"""`jitgym bench tracker` and `jitgym bench env --perception jittrack` through the CLI.

The shipped name resolves through ``shipped_checkpoint``, patched here to a checkpoint of
freshly initialised weights, so the tests time the current model code whatever the state of
the shipped files.
"""

import json

import pytest
import torch

from jitgym.cli import build_parser, main
from jitgym.tracking.model.checkpoint import save_checkpoint
from jitgym.tracking.model.config import jittrack
from jitgym.tracking.model.model import JitTrackModel


@pytest.fixture
def shipped(tmp_path, monkeypatch):
    torch.manual_seed(0)
    path = save_checkpoint(tmp_path / "jittrack.pt", JitTrackModel(jittrack()))
    monkeypatch.setattr("jitgym.tracking.shipped.shipped_checkpoint", lambda name: path)
    return path


def test_bench_tracker_json_reports_the_median_at_model_resolution(shipped, capsys):
    assert build_parser().parse_args(["bench", "tracker"]).tracker == "jittrack"
    args = ["--frames", "3", "--warmup", "1", "--threads", "1", "--runs", "2", "--json"]
    code = main(["bench", "tracker", *args])
    assert code == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["benchmark"] == "tracker" and result["tracker"] == "jittrack"
    assert result["checkpoint"] == str(shipped)
    for key in ("median_ms", "min_ms", "p90_ms", "mean_ms", "frames", "threads", "image_wh"):
        assert key in result, key
    assert result["median_ms"] > 0 and result["min_ms"] <= result["median_ms"]
    assert result["frames"] == 3 and result["threads"] == 1
    assert result["runs"] == 2 and len(result["run_medians_ms"]) == 2
    assert result["image_wh"] == [256, 144]


def test_bench_tracker_summary_checkpoint_path_and_bad_name(shipped, capsys):
    args = ["--frames", "2", "--warmup", "0", "--threads", "1"]
    assert main(["bench", "tracker", "--tracker", str(shipped), *args]) == 0
    assert "ms/frame at 256x144" in capsys.readouterr().out
    assert main(["bench", "tracker", "--tracker", "no-such-tracker", *args]) == 2
    assert "neither a shipped tracker" in capsys.readouterr().err


def test_bench_env_takes_the_jittrack_perception(shipped, capsys):
    code = main(
        ["bench", "env", "--perception", "jittrack", "--runs", "1", "--steps", "3", "--json"]
    )
    assert code == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["perception"] == "jittrack" and result["steps_per_s"] > 0


def test_bench_env_stage_times_count_every_step_across_resets(monkeypatch):
    """The env zeroes its stage timers at every reset; the bench sums them over the run."""
    from jitgym.bench.env_bench import bench_env
    from jitgym.envs.follow_env import FollowEnv

    real_step = FollowEnv.step

    def step(self, action):
        obs, reward, _, trunc, info = real_step(self, action)
        self.timing["task"] += 1.0  # one second of "task" per step, on top of the real time
        self._steps_since_reset = getattr(self, "_steps_since_reset", 0) + 1
        done = self._steps_since_reset % 2 == 0  # an episode end every second step
        return obs, reward, done, trunc, info

    monkeypatch.setattr(FollowEnv, "step", step)
    result = bench_env(perception="oracle", runs=1, steps=7)
    task_ms = result["ms_per_step_by_stage"]["task"]
    assert 1000.0 <= task_ms < 1100.0, task_ms  # before the fix: ~1000 / 7 (the last step)
