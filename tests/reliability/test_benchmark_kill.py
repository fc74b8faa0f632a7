"""``jitgym benchmark follow`` killed with SIGKILL at a random point and re-run into the same
``--out``: the killed run leaves no partial results (at most its stale lock), and the re-run's
tables equal an uninterrupted run's (``summary.csv`` byte for byte, ``episodes.csv`` but for
its timing columns)."""

from __future__ import annotations

import csv
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

ARGS = [
    "benchmark", "follow", "--policies", "pursuit", "--scenarios", "straight", "--episodes", "8",
    "--max-episode-steps", "60", "--workers", "1", "--no-videos", "--no-progress", "--json",
]  # fmt: skip
TIMING = ("policy_ms_median", "wall_s")


def _run(out, **kw):
    return subprocess.run(
        [sys.executable, "-m", "jitgym.cli", *ARGS, "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        **kw,
    )


def _episodes(path):
    with open(path, newline="") as f:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(f)]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "reference"
    assert _run(out).returncode == 0
    return out


@pytest.mark.parametrize("seed", [1, 2])
def test_a_killed_benchmark_reruns_to_the_uninterrupted_tables(reference, tmp_path, seed):
    out = tmp_path / "out"
    delay = float(np.random.default_rng(seed).uniform(2.0, 5.0))
    proc = subprocess.Popen(
        [sys.executable, "-m", "jitgym.cli", *ARGS, "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    time.sleep(delay)
    finished = proc.poll() is not None
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    left = sorted(p.name for p in out.iterdir()) if out.exists() else []
    if not finished and "summary.csv" not in left:
        assert set(left) <= {".jitgym.lock"}, left  # nothing partial, at most a stale lock
        done = _run(out)
        assert done.returncode == 0, done.stderr
    assert (out / "summary.csv").read_bytes() == (reference / "summary.csv").read_bytes()
    assert _episodes(out / "episodes.csv") == _episodes(reference / "episodes.csv")
