"""``--backend ray``: the same tables and files as the local backend, a killed worker's task
retried without loss or duplicate, and the refusals (no Ray, bad backend or address)."""

import filecmp
import os
import signal
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from jitgym.bench import follow
from jitgym.bench.follow import format_table, run_benchmark
from jitgym.bench.pem_record import record
from jitgym.cli import main
from jitgym.errors import JitGymUserError
from jitgym.perception.pem.record import RecordSpec
from jitgym.scaling import check_backend, run_tasks
from jitgym.tracking.data.synthetic import DatasetSpec, make_dataset

TIMING_FIELDS = ("policy_ms_median", "wall_s")
BENCHMARK = dict(
    policies=["planner", "pursuit"],
    scenarios=["cluttered"],
    episodes=2,
    seed_start=3,
    max_episode_steps=15,
    progress=False,
)


def without_timings(episodes):
    return [{k: v for k, v in asdict(e).items() if k not in TIMING_FIELDS} for e in episodes]


@pytest.fixture(scope="module")
def local_table():
    return run_benchmark(workers=1, **BENCHMARK)


def test_benchmark_on_ray_gives_the_local_table(ray_local, local_table):
    on_ray = run_benchmark(backend="ray", **BENCHMARK)
    assert [(e.policy, e.seed) for e in on_ray.episodes] == [
        ("planner", 3), ("planner", 4), ("pursuit", 3), ("pursuit", 4)
    ]  # fmt: skip
    assert without_timings(on_ray.episodes) == without_timings(local_table.episodes)
    assert on_ray.summary == local_table.summary
    assert format_table(on_ray.summary) == format_table(local_table.summary)
    rewards = {(e.policy, e.seed): e.total_reward for e in local_table.episodes}
    assert rewards[("planner", 3)] != rewards[("planner", 4)]  # seeds fly different episodes


def test_a_killed_worker_is_retried_and_the_table_is_unchanged(
    ray_local, local_table, tmp_path, monkeypatch
):
    marker = tmp_path / "killed-once"
    original = follow.run_episode

    def killed_on_first_attempt(spec):
        # Runs in a Ray worker: the first attempt at (planner, 4) kills its own process, as an
        # OOM killer or a lost node would; Ray runs the task again in a new worker.
        if spec.policy == "planner" and spec.seed == 4 and not marker.exists():
            marker.write_text(str(os.getpid()))
            os.kill(os.getpid(), signal.SIGKILL)
        return original(spec)

    monkeypatch.setattr(follow, "run_episode", killed_on_first_attempt)
    on_ray = run_benchmark(backend="ray", **BENCHMARK)
    assert marker.exists(), "the fault was not injected"
    assert int(marker.read_text()) != os.getpid()  # it was a worker that died, not this process
    keys = [(e.policy, e.seed) for e in on_ray.episodes]
    assert len(keys) == len(set(keys)) == 4  # no episode lost, none twice
    assert without_timings(on_ray.episodes) == without_timings(local_table.episodes)
    assert on_ray.summary == local_table.summary


def test_a_task_error_is_raised_as_itself_and_not_retried(ray_local, tmp_path):
    attempts = tmp_path / "attempts"

    def bad(value):
        with attempts.open("a") as f:
            f.write("x")
        raise ValueError(f"bad value {value}")

    with pytest.raises(ValueError, match="^bad value 7$"):
        list(run_tasks(bad, [(7,)]))
    assert attempts.read_text() == "x"


def _files(root: Path) -> list[Path]:
    return sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file())


def test_dataset_on_ray_is_byte_identical(ray_local, tmp_path):
    local = DatasetSpec(out=tmp_path / "local", split="val", sequences=2, frames=3, seed=4)
    on_ray = DatasetSpec(out=tmp_path / "ray", split="val", sequences=2, frames=3, seed=4)
    stats_local = make_dataset(local, workers=1, progress=False)
    stats_ray = make_dataset(on_ray, progress=False, backend="ray")
    assert stats_ray == stats_local
    files = _files(tmp_path / "local")
    assert files == _files(tmp_path / "ray") and len(files) == 2 * (3 + 3) + 1
    for rel in files:
        assert filecmp.cmp(tmp_path / "local" / rel, tmp_path / "ray" / rel, shallow=False), rel


def test_perception_record_on_ray_writes_the_local_episodes(ray_local, tmp_path):
    spec = RecordSpec(tracker="oracle", scenarios=("straight",), episodes=2, max_steps=5)
    local = record(spec, tmp_path / "local", progress=False)
    on_ray = record(spec, tmp_path / "ray", progress=False, backend="ray")
    assert [p.name for p in on_ray] == [p.name for p in local]
    for a, b in zip(local, on_ray, strict=True):
        with np.load(a) as x, np.load(b) as y:
            assert sorted(x.files) == sorted(y.files)
            for key in x.files:
                assert np.array_equal(x[key], y[key], equal_nan=key != "meta"), (a.name, key)
            assert len(x["tracks"]) > 0


@pytest.mark.parametrize(
    "argv",
    [
        ["benchmark", "follow", "--policies", "pursuit", "--scenarios", "straight",
         "--episodes", "1", "--no-videos", "--no-progress"],
        ["dataset", "make", "--split", "val", "--sequences", "1", "--frames", "2"],
        ["perception", "record", "--tracker", "oracle", "--episodes", "1"],
    ],
    ids=["benchmark-follow", "dataset-make", "perception-record"],
)  # fmt: skip
def test_ray_backend_without_ray_names_the_install_command(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    out = tmp_path / "out"
    assert main([*argv, "--out", str(out), "--backend", "ray"]) == 2
    err = capsys.readouterr().err
    assert "error: backend 'ray' needs Ray" in err and "pip install -e '.[ray]'" in err, err
    assert not any(out.rglob("*.npz")) and not any(out.rglob("*.jpg"))  # refused up front


def test_bad_backend_and_address_are_refused_with_the_choices():
    choices = r"backend must be one of \['local', 'ray'\], got 'dask'"
    with pytest.raises(JitGymUserError, match=choices):
        check_backend("dask")
    with pytest.raises(JitGymUserError, match="for backend 'ray' only"):
        check_backend("local", "127.0.0.1:6379")
    with pytest.raises(JitGymUserError, match="host:port .* got 'my-cluster'"):
        check_backend("ray", "my-cluster")
    with pytest.raises(JitGymUserError, match="backend must be one of"):
        run_benchmark(["pursuit"], ["straight"], episodes=1, backend="slurm")
