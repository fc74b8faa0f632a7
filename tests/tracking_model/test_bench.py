"""The speed benchmark runs and reports what the CLI prints (numbers are not asserted)."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from jitgym.tracking.model.bench import bench_tracker
from jitgym.tracking.model.config import jittrack

from .synthetic import tiny_model_config


@pytest.mark.parametrize("appearance_dim", [0, 8], ids=["no-head", "appearance-head"])
def test_bench_tracker_reports_timings_and_restores_threads(appearance_dim) -> None:
    threads = torch.get_num_threads()
    model = dataclasses.replace(tiny_model_config(), appearance_dim=appearance_dim)
    result = bench_tracker(jittrack(model), n_frames=3, threads=1, warmup=1, num_tracks=4)
    assert torch.get_num_threads() == threads
    assert result["frames"] == 3 and result["image_wh"] == [128, 64]
    assert 0 < result["min_ms"] <= result["median_ms"] <= result["p90_ms"]
    assert result["live_tracks_end"] == 4  # injected tracks stay alive for the whole run


def test_bench_tracker_runs_give_the_median_of_their_medians() -> None:
    result = bench_tracker(jittrack(tiny_model_config()), n_frames=3, threads=1, warmup=1, runs=3)
    medians = result["run_medians_ms"]
    assert result["runs"] == 3 and len(medians) == 3
    assert result["median_ms"] == sorted(medians)[1]
    assert 0 < result["min_ms"] <= min(medians)  # min over all 9 timed frames
    with pytest.raises(ValueError, match="runs ≥ 1"):
        bench_tracker(jittrack(tiny_model_config()), n_frames=3, runs=0)
