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
    env_id: str, env_kwargs: dict[str, Any], seed: int, rank: int, monitor_dir: str | None = None
):
    """A picklable factory: ``gymnasium.make`` (with the ``jitgym:`` prefix so subprocess workers
    import the package) wrapped in SB3's ``Monitor``."""

    def _init():
        from stable_baselines3.common.monitor import Monitor

        full_id = env_id if ":" in env_id else f"jitgym:{env_id}"
        env = gym.make(full_id, **env_kwargs)
        env = Monitor(
            env,
            None if monitor_dir is None else str(Path(monitor_dir) / str(rank)),
            info_keywords=("success",),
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
