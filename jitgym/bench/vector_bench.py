"""`jitgym bench env --num-envs N[,N...]`: the batched vector env side by side with the single
env and with SubprocVecEnv(2) of single envs, in one process and one run (the ratios are what
counts: this machine's speed drifts)."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

from jitgym.bench.common import machine, median
from jitgym.bench.env_bench import _rss_mb, bench_env


def _subproc_rate(scenario: str, perception: str, runs: int, steps: int, seed: int) -> float:
    from stable_baselines3.common.vec_env import SubprocVecEnv

    def make(rank: int):
        def _init():
            import jitgym  # noqa: F401

            env = gym.make("jitgym/Follow-v0", scenario=scenario, perception=perception)
            env.reset(seed=seed + rank)
            return env

        return _init

    venv = SubprocVecEnv([make(0), make(1)])
    venv.seed(seed)
    venv.reset()
    rng = np.random.default_rng(seed)
    rates = []
    for _ in range(runs):
        n = max(1, steps // 2)
        t0 = time.perf_counter()
        for _ in range(n):
            venv.step(rng.uniform(-0.3, 0.3, (2, 4)).astype(np.float32))
        rates.append(2 * n / (time.perf_counter() - t0))
    venv.close()
    return median(rates)


def _batched(scenario: str, perception: str, n_envs: int, runs: int, steps: int, seed: int):
    import jitgym  # noqa: F401

    rss0 = _rss_mb()
    venv = gym.make_vec(
        "jitgym/Follow-v0",
        num_envs=n_envs,
        vectorization_mode="vector_entry_point",
        scenario=scenario,
        perception=perception,
    )
    u = venv.unwrapped
    rng = np.random.default_rng(seed)
    venv.reset(seed=seed)
    for _ in range(5):  # compile (or load the cache) and settle
        venv.step(rng.uniform(-0.3, 0.3, (n_envs, 4)).astype(np.float32))
    rss1 = _rss_mb()
    batch_steps = max(20, steps // n_envs)
    rates, stages = [], []
    for _ in range(runs):
        u.timing = dict.fromkeys(u.timing, 0.0)
        for e in u.envs:
            e.timing = dict.fromkeys(e.timing, 0.0)
        t0 = time.perf_counter()
        for _ in range(batch_steps):
            venv.step(rng.uniform(-0.3, 0.3, (n_envs, 4)).astype(np.float32))
        dt = time.perf_counter() - t0
        n = batch_steps * n_envs
        rates.append(n / dt)
        st = {k: sum(e.timing[k] for e in u.envs) for k in u.timing}
        for k in ("physics", "lidar", "truth"):
            st[k] += u.timing[k]
        st["other"] = dt - sum(st.values())
        stages.append({k: 1e3 * v / n for k, v in st.items()})
    venv.close()
    return {
        "num_envs": n_envs,
        "steps_per_s": round(median(rates), 1),
        "ms_per_env_step_by_stage": {
            k: round(median([s[k] for s in stages]), 4) for k in stages[0] if k != "render"
        },
        "memory_per_env_mb": round((rss1 - rss0) / n_envs, 2),
        "batch_steps_per_run": batch_steps,
    }


def bench_vector(
    num_envs: list[int],
    perception: str = "oracle",
    scenario: str = "occlusion",
    runs: int = 5,
    steps: int = 300,
    seed: int = 0,
    subproc: bool = True,
) -> dict:
    """Steps/s (medians over ``runs``) of the single env, SubprocVecEnv(2) of single envs and
    the batched env at each N, with ratios to the single env."""
    single = bench_env(perception=perception, scenario=scenario, runs=runs, steps=steps, seed=seed)
    base = single["steps_per_s"]
    out = {
        "benchmark": "env_vector",
        "perception": perception,
        "scenario": scenario,
        "runs": runs,
        "steps_per_run": steps,
        "single": {
            "steps_per_s": base,
            "ms_per_step_by_stage": single["ms_per_step_by_stage"],
        },
    }
    if subproc:
        sp = _subproc_rate(scenario, perception, runs, steps, seed)
        out["subproc2"] = {"steps_per_s": round(sp, 1), "x_single": round(sp / base, 2)}
    out["batched"] = []
    for n in num_envs:
        r = _batched(scenario, perception, n, runs, steps, seed)
        r["x_single"] = round(r["steps_per_s"] / base, 2)
        out["batched"].append(r)
    out["target_x_single"] = 10
    out["machine"] = machine()
    return out
