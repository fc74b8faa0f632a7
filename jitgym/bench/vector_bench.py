"""`jitgym bench env --num-envs N[,N...]`: the batched vector env side by side with the single
env and with SubprocVecEnv(2) of single envs, in one process and one run, the single env's and
the batched env's runs interleaved (the ratios are what counts: this machine's speed drifts).
Any perception the batched env runs, the camera trackers too (``--perception jittrack``: the
stages then include each env's render)."""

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


class _Batched:
    """One batched env of ``n_envs`` slots: built and warmed up, then timed one run at a time."""

    def __init__(
        self,
        scenario: str,
        perception: str,
        n_envs: int,
        steps: int,
        seed: int,
        batch_encode: bool = False,
    ):
        import jitgym  # noqa: F401

        rss0 = _rss_mb()
        self.venv = gym.make_vec(
            "jitgym/Follow-v0",
            num_envs=n_envs,
            vectorization_mode="vector_entry_point",
            scenario=scenario,
            perception=perception,
            **({"batch_encode": True} if batch_encode else {}),
        )
        self.n = n_envs
        self.rng = np.random.default_rng(seed)
        self.venv.reset(seed=seed)
        for _ in range(5):  # compile (or load the cache) and settle
            self._step()
        self.memory_per_env_mb = (_rss_mb() - rss0) / n_envs
        self.batch_steps = max(20, steps // n_envs)
        self.rates: list[float] = []
        self.stages: list[dict[str, float]] = []

    def _step(self) -> None:
        self.venv.step(self.rng.uniform(-0.3, 0.3, (self.n, 4)).astype(np.float32))

    def run(self) -> float:
        u = self.venv.unwrapped
        u.timing = dict.fromkeys(u.timing, 0.0)
        for e in u.envs:
            e.timing = dict.fromkeys(e.timing, 0.0)
        t0 = time.perf_counter()
        for _ in range(self.batch_steps):
            self._step()
        dt = time.perf_counter() - t0
        n = self.batch_steps * self.n
        self.rates.append(n / dt)
        st = {k: sum(e.timing[k] for e in u.envs) for k in u.timing}
        for k in ("physics", "lidar", "truth"):
            st[k] += u.timing[k]
        st["other"] = dt - sum(st.values())
        self.stages.append({k: 1e3 * v / n for k, v in st.items()})
        return self.rates[-1]

    def result(self, ratios: list[float]) -> dict:
        self.venv.close()
        stages = self.stages
        rendered = any(s["render"] for s in stages)  # camera perception: each env's frame
        return {
            "num_envs": self.n,
            "steps_per_s": round(median(self.rates), 1),
            "x_single": round(median(ratios), 2),
            "ms_per_env_step_by_stage": {
                k: round(median([s[k] for s in stages]), 4)
                for k in stages[0]
                if k != "render" or rendered
            },
            "memory_per_env_mb": round(self.memory_per_env_mb, 2),
            "batch_steps_per_run": self.batch_steps,
        }


def bench_vector(
    num_envs: list[int],
    perception: str = "oracle",
    scenario: str = "occlusion",
    runs: int = 5,
    steps: int = 300,
    seed: int = 0,
    subproc: bool = True,
    batch_encode: bool | None = None,
) -> dict:
    """Steps/s (medians over ``runs``) of the single env, SubprocVecEnv(2) of single envs and
    the batched env at each N. The runs interleave: run r of the single env, then run r of
    the batched env at each N, so that the machine's drift hits all alike; ``x_single`` is the
    median over runs of (batched run r) / (single run r).

    batch_encode: also the batched env with ``batch_encode=True`` at each N (``batched_encode``
    rows; ``x_batched``: the median over runs of its run r / the per-env-call batched env's run
    r at that N); None: for the camera perception backends only."""
    import jitgym  # noqa: F401
    from jitgym.envs.vector import CAMERA_PERCEPTION

    if batch_encode is None:
        batch_encode = perception in CAMERA_PERCEPTION
    batched = [_Batched(scenario, perception, n, steps, seed) for n in num_envs]
    encoded = [
        _Batched(scenario, perception, n, steps, seed, batch_encode=True)
        for n in (num_envs if batch_encode else [])
    ]
    single_rates: list[float] = []
    single_stages: list[dict] = []
    ratios: list[list[float]] = [[] for _ in batched]
    enc_ratios: list[list[float]] = [[] for _ in encoded]
    enc_vs_batched: list[list[float]] = [[] for _ in encoded]
    for r in range(runs):
        one = bench_env(
            perception=perception, scenario=scenario, runs=1, steps=steps, seed=seed + r
        )
        single_rates.append(one["steps_per_s"])
        single_stages.append(one["ms_per_step_by_stage"])
        for k, b in enumerate(batched):
            ratios[k].append(b.run() / one["steps_per_s"])
            if encoded:
                rate = encoded[k].run()
                enc_ratios[k].append(rate / one["steps_per_s"])
                enc_vs_batched[k].append(rate / b.rates[-1])
    base = median(single_rates)
    out = {
        "benchmark": "env_vector",
        "perception": perception,
        "scenario": scenario,
        "runs": runs,
        "steps_per_run": steps,
        "single": {
            "steps_per_s": round(base, 1),
            "ms_per_step_by_stage": {
                k: round(median([s[k] for s in single_stages]), 3) for k in single_stages[0]
            },
        },
    }
    if subproc:
        sp = _subproc_rate(scenario, perception, runs, steps, seed)
        out["subproc2"] = {"steps_per_s": round(sp, 1), "x_single": round(sp / base, 2)}
    out["batched"] = [b.result(ratios[k]) for k, b in enumerate(batched)]
    if encoded:
        out["batched_encode"] = [
            {**b.result(enc_ratios[k]), "x_batched": round(median(enc_vs_batched[k]), 3)}
            for k, b in enumerate(encoded)
        ]
    out["target_x_single"] = 10
    out["machine"] = machine()
    return out
