"""Helpers for SB3 follow policies: the env stack, dataclass → argparse, and the policy wrapper.

``train_rl.py`` (the entry point) reads top to bottom; what it shares with the policy loader and
the benchmark lives here so it is written once.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np


def dataclass_parser(cls, description: str = ""):
    """An ``argparse`` parser whose options are ``cls``'s fields and whose help texts are the
    docstrings written under each field (CleanRL style)."""
    import argparse

    docs: dict[str, str] = {}
    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body
    for node, nxt in zip(body, body[1:] + [None], strict=True):
        if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr):
            if isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    parser = argparse.ArgumentParser(
        description=description or cls.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    for f in dataclasses.fields(cls):
        flag = "--" + f.name.replace("_", "-")
        help_text = f"{docs.get(f.name, '')} (default: {f.default!r})"
        if f.type in (bool, "bool"):
            parser.add_argument(
                flag, action=argparse.BooleanOptionalAction, default=f.default, help=help_text
            )
        else:
            typ = {"int": int, "float": float, "str": str}.get(str(f.type), str)
            parser.add_argument(flag, type=typ, default=f.default, help=help_text)
    return parser


def make_env_fn(
    env_id: str,
    env_kwargs: dict[str, Any],
    seed: int,
    rank: int,
    monitor_dir: str | None = None,
    append_monitor: bool = False,
):
    """A picklable factory: ``gymnasium.make`` (with the ``jitgym:`` prefix so subprocess workers
    import the package) wrapped in SB3's ``Monitor`` (appending to an existing monitor CSV when
    ``append_monitor``, as a resumed run does)."""

    def _init():
        from stable_baselines3.common.monitor import Monitor

        full_id = env_id if ":" in env_id else f"jitgym:{env_id}"
        env = gym.make(full_id, **env_kwargs)
        env = Monitor(
            env,
            None if monitor_dir is None else str(Path(monitor_dir) / str(rank)),
            info_keywords=("success",),
            override_existing=not append_monitor,
        )
        env.reset(seed=seed + rank)
        env.action_space.seed(seed + rank)
        return env

    return _init


class SB3FollowPolicy:
    """A saved SB3 model (``model.zip``) plus its observation normaliser, behind the shared
    ``reset()`` / ``predict(obs) -> action`` interface."""

    def __init__(self, folder: str | Path, name: str | None = None) -> None:
        from stable_baselines3 import PPO, SAC

        folder = Path(folder)
        meta_path = folder / "policy.json"
        if not meta_path.exists():
            raise FileNotFoundError(f"{folder} has no policy.json (not a saved JitGym SB3 policy)")
        self.meta = json.loads(meta_path.read_text())
        algo = {"ppo": PPO, "sac": SAC}[self.meta["algo"]]
        self.model = algo.load(folder / "model.zip", device="cpu")
        self.name = name or folder.name
        stats = np.load(folder / "obs_norm.npz")
        self._mean, self._var = stats["mean"], stats["var"]
        self._clip, self._eps = float(stats["clip"]), float(stats["epsilon"])

    def reset(self) -> None:
        pass

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        # VecNormalize: clip((obs − μ) / sqrt(σ² + ε), ±clip)
        z = (np.asarray(obs, dtype=np.float64) - self._mean) / np.sqrt(self._var + self._eps)
        return np.clip(z, -self._clip, self._clip).astype(np.float32)

    def predict(self, obs: np.ndarray) -> np.ndarray:
        action, _ = self.model.predict(self.normalize(obs), deterministic=True)
        return np.asarray(action, dtype=np.float32)


def save_policy(folder: str | Path, model, vec_normalize, algo: str, extra: dict) -> Path:
    """Write ``model.zip``, ``obs_norm.npz`` (the VecNormalize statistics) and ``policy.json``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    model.save(folder / "model.zip")
    rms = vec_normalize.obs_rms
    np.savez(
        folder / "obs_norm.npz",
        mean=rms.mean,
        var=rms.var,
        clip=vec_normalize.clip_obs,
        epsilon=vec_normalize.epsilon,
    )
    (folder / "policy.json").write_text(json.dumps({"algo": algo, **extra}, indent=2))
    return folder


def read_monitor(monitor_dir: str | Path) -> dict[str, np.ndarray]:
    """Episodes of every ``*.monitor.csv`` in ``monitor_dir``, merged and ordered by wall time:
    ``r`` (return), ``l`` (length), ``t`` (seconds since the first env started), ``success``
    (1/0) and ``steps`` (cumulative env steps over all envs at each episode's end)."""
    import csv

    rows: list[tuple[float, float, float, float]] = []
    for path in sorted(Path(monitor_dir).glob("*.monitor.csv")):
        with path.open() as handle:
            handle.readline()  # the JSON header
            for row in csv.DictReader(handle):
                success = 1.0 if row.get("success") == "True" else 0.0
                rows.append((float(row["t"]), float(row["r"]), float(row["l"]), success))
    rows.sort()
    data = np.array(rows, dtype=np.float64).reshape(-1, 4)
    return {
        "t": data[:, 0],
        "r": data[:, 1],
        "l": data[:, 2],
        "success": data[:, 3],
        "steps": np.cumsum(data[:, 2]),
    }


def plot_training_curves(
    run_dir: str | Path, path: str | Path, window: int = 50, monitor_offset_steps: int = 0
) -> Path:
    """Training curves of a ``train_rl.py`` run: the evaluation return on the held-out seeds
    (``eval/evaluations.npz``, mean ± std) and, from the monitor CSVs, the training episodes'
    return and success rate (moving averages over ``window`` episodes) against env steps.
    ``monitor_offset_steps``: env steps taken before the monitor CSVs' first episode (a run
    whose early monitor rows are gone)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir, path = Path(run_dir), Path(path)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    ev_path = run_dir / "eval" / "evaluations.npz"
    if ev_path.exists():
        ev = np.load(ev_path)
        mean, std = ev["results"].mean(axis=1), ev["results"].std(axis=1)
        axes[0].plot(ev["timesteps"], mean, "o-", color="C1", label="evaluation (held-out seeds)")
        axes[0].fill_between(ev["timesteps"], mean - std, mean + std, color="C1", alpha=0.2)
    mon = read_monitor(run_dir / "monitor")
    if len(mon["r"]) >= 1:
        k = max(1, min(window, len(mon["r"])))
        kernel = np.ones(k) / k
        steps = mon["steps"][k - 1 :] + monitor_offset_steps
        axes[0].plot(steps, np.convolve(mon["r"], kernel, "valid"), color="C0",
                     label=f"training episodes ({k}-episode mean)")  # fmt: skip
        axes[1].plot(steps, 100 * np.convolve(mon["success"], kernel, "valid"), color="C0")
    axes[0].set_xlabel("env steps")
    axes[0].set_ylabel("episode return")
    axes[0].legend(loc="lower right", fontsize=8)
    axes[1].set_xlabel("env steps")
    axes[1].set_ylabel("training success (%)")
    axes[1].set_ylim(0, 100)
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.xaxis.set_major_formatter(lambda x, _: f"{x / 1000:g}k")
    fig.suptitle(f"train_rl.py: {run_dir.name}")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def export_checkpoint(
    model_zip: str | Path,
    vecnormalize_pkl: str | Path,
    folder: str | Path,
    algo: str = "ppo",
    extra: dict | None = None,
) -> Path:
    """A policy folder (what :func:`save_policy` writes) from a ``CheckpointCallback`` pair:
    ``rl_model_<N>_steps.zip`` and ``rl_model_vecnormalize_<N>_steps.pkl`` of an ``algo`` run."""
    import pickle

    from stable_baselines3 import PPO, SAC

    classes = {"ppo": PPO, "sac": SAC}
    if algo not in classes:
        raise ValueError(f"algo must be one of {sorted(classes)}, got {algo!r}")
    model = classes[algo].load(Path(model_zip), device="cpu")
    with open(vecnormalize_pkl, "rb") as handle:
        vec_normalize = pickle.load(handle)
    meta = {"timesteps": int(model.num_timesteps), **(extra or {})}
    return save_policy(folder, model, vec_normalize, algo, meta)
