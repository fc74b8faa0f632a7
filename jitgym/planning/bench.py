"""Replanning-time benchmark on random cluttered scenes (a command that prints numbers).

``python -m jitgym.planning.bench --json`` prints one JSON object on the last line. Timings are
wall-clock on whatever machine runs it; the targets (issue 6) are a median replanning time of at
most 50 ms and a 95th percentile of at most 100 ms on the project's 2-core machine. Replanning
time is :func:`~jitgym.planning.trajectory.replan` (search, fit, optimisation, reallocation,
clearance check); building the ESDF from the point cloud is reported separately (``map_ms``), as
it runs once per LiDAR scan, not once per replan.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from typing import Any

import numpy as np

from jitgym.planning.esdf import LocalMap, LocalMapConfig
from jitgym.planning.synthetic_scenes import random_cluttered_scene
from jitgym.planning.trajectory import ReplanConfig, replan


def _percentiles(values: list[float]) -> dict[str, float]:
    array = np.asarray(values, dtype=float)
    if len(array) == 0:
        return {"median": float("nan"), "p95": float("nan"), "max": float("nan")}
    return {
        "median": float(np.median(array)),
        "p95": float(np.percentile(array, 95)),
        "max": float(np.max(array)),
    }


def bench_replanning(
    n: int = 50,
    seed: int = 0,
    map_config: LocalMapConfig | None = None,
    replan_config: ReplanConfig | None = None,
) -> dict[str, Any]:
    """Replan once in each of ``n`` random cluttered scenes and summarise the timings.

    Each scene (:func:`~jitgym.planning.synthetic_scenes.random_cluttered_scene`) has pillars and
    boxes, a start at the origin moving at up to 1.5 m/s and a goal 5–7 m away.

    Args:
        n: number of scenes (>= 1).
        seed: seed of the scene generator.
        map_config: local map settings (defaults when None).
        replan_config: planner settings (defaults when None).

    Returns:
        ``replan_ms_median``, ``replan_ms_p95``, ``replan_ms_max``; the same for ``search_ms``,
        ``optimize_ms`` and ``map_ms``; ``success_rate``, ``reached_rate``, the count of each
        replan status, and ``min_true_clearance_m`` (smallest exact distance to the obstacles
        along any successful trajectory).
    """
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"n must be an int >= 1, got {n!r}")
    rng = np.random.default_rng(seed)
    replan_config = replan_config if replan_config is not None else ReplanConfig()
    replan_ms: list[float] = []
    search_ms: list[float] = []
    optimize_ms: list[float] = []
    map_ms: list[float] = []
    statuses: Counter[str] = Counter()
    reached = 0
    true_clearance = float("inf")
    for _ in range(n):
        scene = random_cluttered_scene(rng)
        t0 = time.perf_counter()
        local_map = LocalMap.from_points(scene.points_m, scene.start_m, map_config)
        map_ms.append((time.perf_counter() - t0) * 1e3)
        result = replan(
            local_map,
            scene.start_m,
            scene.start_velocity_mps,
            np.zeros(3),
            scene.goal_m,
            config=replan_config,
        )
        replan_ms.append(result.timings.total_ms)
        search_ms.append(result.timings.search_ms)
        optimize_ms.append(result.timings.optimize_ms + result.timings.reallocate_ms)
        statuses[result.status.value] += 1
        if result.success and result.trajectory is not None:
            reached += result.reached_goal
            spline = result.trajectory.spline
            positions = spline.position(spline.sample_times(16))
            true_clearance = min(true_clearance, float(np.min(scene.signed_distance(positions))))
    summary: dict[str, Any] = {"n": n, "seed": seed}
    for name, values in (
        ("replan_ms", replan_ms),
        ("search_ms", search_ms),
        ("optimize_ms", optimize_ms),
        ("map_ms", map_ms),
    ):
        for key, value in _percentiles(values).items():
            summary[f"{name}_{key}"] = round(value, 2)
    summary["success_rate"] = statuses["success"] / n
    summary["reached_rate"] = reached / n
    summary["statuses"] = dict(statuses)
    summary["min_true_clearance_m"] = round(true_clearance, 3)
    return summary


def main(argv: list[str] | None = None) -> None:
    """Command-line entry: ``python -m jitgym.planning.bench [--n N] [--seed S] [--json]``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=50, help="number of random scenes")
    parser.add_argument("--seed", type=int, default=0, help="scene generator seed")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    summary = bench_replanning(args.n, args.seed)
    if args.json:
        print(json.dumps(summary))
        return
    for key, value in summary.items():
        print(f"{key:24s} {value}")


if __name__ == "__main__":
    main()
