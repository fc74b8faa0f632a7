"""`jitgym bench env` and `jitgym bench soak`: env speed with a per-stage breakdown, and leaks."""

from __future__ import annotations

import resource
import time
import traceback

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from jitgym.bench.common import machine, median, peak_rss_mb


def bench_env(
    perception: str = "oracle",
    scenario: str = "occlusion",
    runs: int = 5,
    steps: int = 300,
    seed: int = 0,
    ground: str = "analytic",
) -> dict:
    """Medians over ``runs`` of env steps/s (random actions in [-0.3, 0.3]) and the time of
    each stage (:data:`~jitgym.envs.follow_env.STAGES`: physics, lidar, render, truth,
    perception, fusion, task) in ms per step, summed over the run's episodes. ``ground``: the
    env's ``ground_render``."""
    import jitgym  # noqa: F401

    env = gym.make(
        "jitgym/Follow-v0", scenario=scenario, perception=perception, ground_render=ground
    )
    u = env.unwrapped
    rng = np.random.default_rng(seed)
    rates, stages = [], []
    for run in range(runs):
        env.reset(seed=seed + run)
        u.timing = dict.fromkeys(u.timing, 0.0)
        spent = dict.fromkeys(u.timing, 0.0)  # summed over the run (a reset zeroes u.timing)
        t0 = time.perf_counter()
        n = 0
        for _ in range(steps):
            _, _, term, trunc, _ = env.step(rng.uniform(-0.3, 0.3, 4).astype(np.float32))
            n += 1
            if term or trunc:
                spent = {k: v + u.timing[k] for k, v in spent.items()}
                env.reset()
        dt = time.perf_counter() - t0
        rates.append(n / dt)
        stages.append({k: 1e3 * (v + u.timing[k]) / n for k, v in spent.items()})
    env.close()
    sps = median(rates)
    return {
        "benchmark": "env",
        "perception": perception,
        "scenario": scenario,
        "ground": ground,
        "runs": runs,
        "steps_per_run": steps,
        "steps_per_s": round(sps, 1),
        "realtime_factor": round(sps / u.config.control_hz, 1),
        "ms_per_step_by_stage": {k: round(median([s[k] for s in stages]), 3) for k in stages[0]},
        "lidar_rays": u.config.lidar_rays,
        "peak_rss_mb": round(peak_rss_mb(), 1),
        "target_steps_per_s": 1000 if perception == "oracle" else 30,
        "machine": machine(),
    }


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * resource.getpagesize() / 2**20


def soak(
    resets: int = 1000, steps: int = 20_000, scenario: str = "occlusion", seed: int = 0
) -> dict:
    """``resets`` resets and ``steps`` steps in one env: RSS growth (MiB) and exceptions."""
    import jitgym  # noqa: F401

    env = gym.make("jitgym/Follow-v0", scenario=scenario, perception="oracle")
    rng = np.random.default_rng(seed)
    errors: list[str] = []
    env.reset(seed=seed)
    for _ in range(20):  # warm-up before the baseline reading
        env.step(env.action_space.sample())
    rss0 = _rss_mb()
    per_reset = max(1, steps // resets)
    done_steps = 0
    t0 = time.perf_counter()
    for k in tqdm(range(resets), desc="soak", unit="reset"):
        try:
            env.reset(seed=seed + k + 1)
            for _ in range(per_reset):
                _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
                done_steps += 1
                if term or trunc:
                    break
        except Exception:  # noqa: BLE001  (a soak reports every failure instead of stopping)
            errors.append(traceback.format_exc(limit=3))
    while done_steps < steps:
        _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        done_steps += 1
        if term or trunc:
            env.reset()
    rss1 = _rss_mb()
    env.close()
    return {
        "benchmark": "soak",
        "resets": resets,
        "steps": done_steps,
        "seconds": round(time.perf_counter() - t0, 1),
        "rss_start_mb": round(rss0, 1),
        "rss_end_mb": round(rss1, 1),
        "rss_growth_mb": round(rss1 - rss0, 1),
        "exceptions": len(errors),
        "first_exception": errors[0] if errors else None,
        "target_rss_growth_mb": "< 50",
    }
