"""Helpers for training SB3 follow policies: the env stack, dataclass → argparse, the
rl-baselines3-zoo hyperparameter files, the throughput progress bar, saving.

``train_rl.py`` (the entry point) reads top to bottom; what it shares with the benchmark and the
tests lives here so it is written once.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import inspect
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import ProgressBarCallback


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
        # A field whose default is None ("int | None") is unset unless given; its docstring
        # says what applies then.
        default = "" if f.default is None else f" (default: {f.default!r})"
        help_text = docs.get(f.name, "") + default
        if f.type in (bool, "bool"):
            parser.add_argument(
                flag, action=argparse.BooleanOptionalAction, default=f.default, help=help_text
            )
        else:
            base = str(f.type).removesuffix(" | None")
            typ = {"int": int, "float": float, "str": str}.get(base, str)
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
        filename = None if monitor_dir is None else str(Path(monitor_dir) / str(rank))
        # SB3 writes the CSV header only when it overrides, so append to files that exist.
        append = (
            append_monitor and filename is not None and Path(filename + ".monitor.csv").exists()
        )
        env = Monitor(env, filename, info_keywords=("success",), override_existing=not append)
        env.reset(seed=seed + rank)
        env.action_space.seed(seed + rank)
        return env

    return _init


# ---- hyperparameter files (rl-baselines3-zoo) ---------------------------------------------------


def read_hyperparams(path: str | Path, env_id: str) -> dict[str, Any]:
    """The hyperparameters of an rl-baselines3-zoo style YAML file (``yaml.safe_load``): a
    mapping of hyperparameters, or the zoo's per-env file (env ids → mappings), of which the
    entry for ``env_id`` (with or without the ``jitgym:`` prefix) is taken.

    Raises:
        ValueError: the file is missing, is not YAML, or is not a mapping.
    """
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"--hyperparams {path}: cannot read it ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        first = str(exc).strip().splitlines()[0]
        raise ValueError(f"--hyperparams {path} is not YAML ({first})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(
            f"--hyperparams {path} must hold a mapping of hyperparameters, "
            f"got a {type(data).__name__}"
        )
    for key in (env_id, env_id.removeprefix("jitgym:"), f"jitgym:{env_id}"):
        if isinstance(data.get(key), dict):
            return dict(data[key])
    return data


def parse_python_literal(text: str, what: str) -> Any:
    """A Python expression as rl-baselines3-zoo writes ``policy_kwargs`` and ``normalize`` in
    its YAML files (``"dict(net_arch=[64, 64], activation_fn=nn.ReLU)"``), read without
    ``eval``: numbers, strings, booleans, None, lists, tuples (as lists), dicts, ``dict(...)``
    with keyword arguments, and torch classes written ``nn.X``, ``th.nn.X``, ``torch.nn.X``,
    ``th.optim.X`` or ``torch.optim.X`` (returned as their names, ``"torch.nn.ReLU"``, which
    :func:`torch_class` resolves).

    Raises:
        ValueError: ``text`` is not such an expression (``what`` names where it came from).
    """
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ValueError(f"{what}: {text!r} is not a Python expression ({exc.msg})") from None

    def refuse(node: ast.AST):
        return ValueError(
            f"{what}: {ast.unparse(node)!r} in {text!r} is not allowed (accepted: literals, "
            "lists, dicts, dict(key=value, ...) and torch classes such as nn.ReLU)"
        )

    def value(node: ast.AST) -> Any:
        if isinstance(node, ast.Constant):
            return node.value
        if (
            isinstance(node, ast.UnaryOp)
            and isinstance(node.op, (ast.USub, ast.UAdd))
            and isinstance(node.operand, ast.Constant)
            and isinstance(node.operand.value, (int, float))
        ):
            return -node.operand.value if isinstance(node.op, ast.USub) else node.operand.value
        if isinstance(node, (ast.List, ast.Tuple)):
            return [value(e) for e in node.elts]
        if isinstance(node, ast.Dict):
            if any(k is None for k in node.keys):
                raise refuse(node)
            return {value(k): value(v) for k, v in zip(node.keys, node.values, strict=True)}
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            if node.func.id == "dict" and not node.args and all(k.arg for k in node.keywords):
                return {k.arg: value(k.value) for k in node.keywords}
            raise refuse(node)
        if isinstance(node, ast.Attribute):
            name = _torch_name(ast.unparse(node))
            if name is not None:
                return name
        raise refuse(node)

    return value(tree.body)


_TORCH_MODULES = {
    "nn": "torch.nn",
    "th.nn": "torch.nn",
    "torch.nn": "torch.nn",
    "optim": "torch.optim",
    "th.optim": "torch.optim",
    "torch.optim": "torch.optim",
}


def _torch_name(dotted: str) -> str | None:
    """``"nn.ReLU"`` / ``"th.nn.ReLU"`` / ``"torch.nn.ReLU"`` → ``"torch.nn.ReLU"``; else None."""
    module, _, attr = dotted.rpartition(".")
    return f"{_TORCH_MODULES[module]}.{attr}" if module in _TORCH_MODULES and attr else None


def torch_class(name: str, what: str) -> type:
    """The torch module or optimiser class ``name`` names (``"nn.ReLU"``, ``"torch.optim.Adam"``,
    any of :func:`parse_python_literal`'s spellings).

    Raises:
        ValueError: ``name`` is not a class of ``torch.nn`` or ``torch.optim``.
    """
    import torch

    full = _torch_name(name)
    obj = None
    if full is not None:
        module, _, attr = full.rpartition(".")
        obj = getattr(importlib.import_module(module), attr, None)
    if not (isinstance(obj, type) and issubclass(obj, (torch.nn.Module, torch.optim.Optimizer))):
        raise ValueError(
            f"{what} must name a torch.nn module or torch.optim optimiser class "
            f"(e.g. nn.ReLU, torch.optim.Adam), got {name!r}"
        )
    return obj


def algorithm_arguments(cls: type) -> set[str]:
    """The constructor arguments of an SB3 / sb3-contrib algorithm class that a hyperparameter
    file or ``--algo-kwargs`` may set: all but the policy, the env, what ``train_rl.py`` sets
    itself (seed, device, logging) and the arguments that take Python objects (buffer classes,
    action noise: the zoo's ``noise_type`` / ``noise_std`` stand for the latter)."""
    managed = {
        "self", "policy", "env", "seed", "device", "tensorboard_log", "verbose",
        "_init_setup_model", "action_noise", "rollout_buffer_class", "replay_buffer_class",
    }  # fmt: skip
    return set(inspect.signature(cls.__init__).parameters) - managed


# ---- progress ---------------------------------------------------------------------------------


class ThroughputProgressBar(ProgressBarCallback):
    """SB3's progress bar (``learn(progress_bar=True)``'s, tqdm with rich) with the env steps per
    second, summed over the envs and counted since ``learn()`` started, as its description
    (rich's bar shows the description, not tqdm's postfix). ``steps_per_s`` reads it."""

    def __init__(self, refresh_s: float = 1.0) -> None:
        super().__init__()
        self.refresh_s = refresh_s
        self._t0 = self._shown = 0.0
        self._n0 = 0

    def _on_training_start(self) -> None:
        super()._on_training_start()
        self._t0 = self._shown = time.perf_counter()
        self._n0 = self.num_timesteps
        self.pbar.set_description_str("steps/s", refresh=False)

    @property
    def steps_per_s(self) -> float:
        elapsed = time.perf_counter() - self._t0
        return (self.num_timesteps - self._n0) / elapsed if elapsed > 0 else 0.0

    def _on_step(self) -> bool:
        super()._on_step()
        now = time.perf_counter()
        if now - self._shown >= self.refresh_s:
            self._shown = now
            self.pbar.set_description_str(f"{self.steps_per_s:,.0f} steps/s", refresh=False)
        return True

    def _on_training_end(self) -> None:
        self.pbar.set_description_str(f"{self.steps_per_s:,.0f} steps/s", refresh=False)
        super()._on_training_end()


# ---- saving -----------------------------------------------------------------------------------


def save_policy(folder: str | Path, model, venv, algo: str, extra: dict) -> Path:
    """Write ``model`` to ``folder`` in the safe policy format
    (:func:`jitgym.policies.export_policy`: ``policy.json``, ``policy.pt``, ``spaces.npz``,
    ``obs_norm.npz``; nothing unpickled when it is loaded), with what ``venv`` (the training
    ``VecEnv``) does to observations: its ``VecNormalize`` statistics and its
    ``VecFrameStack``'s number of stacked observations."""
    from jitgym.policies import export_policy

    return export_policy(model, folder, venv, {"algo": algo, **extra})


def read_monitor(monitor_dir: str | Path) -> dict[str, np.ndarray]:
    """Episodes of every ``*.monitor.csv`` in ``monitor_dir`` (one per env of a vectorised
    env), merged in the order they ended: ``r`` (return), ``l`` (length), ``success`` (1/0)
    and ``steps`` (env steps over all envs when the episode ended: the envs step together, so
    that is the env's own step count times the number of envs)."""
    import csv

    files = sorted(Path(monitor_dir).glob("*.monitor.csv"))
    rows: list[tuple[float, float, float, float]] = []
    for path in files:
        own_steps = 0.0
        with path.open() as handle:
            lines = [line for line in handle if not line.startswith("#")]
        header = lines[0].strip().split(",") if lines and lines[0].startswith("r,") else None
        reader = csv.DictReader(lines[1:] if header else lines,
                                fieldnames=header or ["r", "l", "t", "success"])  # fmt: skip
        for row in reader:
            own_steps += float(row["l"])
            success = 1.0 if row.get("success") == "True" else 0.0
            rows.append((own_steps * len(files), float(row["r"]), float(row["l"]), success))
    rows.sort()
    data = np.array(rows, dtype=np.float64).reshape(-1, 4)
    return {"steps": data[:, 0], "r": data[:, 1], "l": data[:, 2], "success": data[:, 3]}


def plot_training_curves(
    run_dirs: str | Path | list[str | Path],
    path: str | Path,
    window: int = 50,
    monitor_offsets: list[int] | None = None,
) -> Path:
    """Training curves of ``train_rl.py`` runs (one run, or the stages of a curriculum in
    order): the evaluation return on the held-out seeds (``eval/evaluations.npz``, mean ± std)
    and, from the monitor CSVs, the training episodes' return and success rate (moving averages
    over ``window`` episodes) against env steps. ``monitor_offsets``: per run, the env steps
    taken before its monitor CSVs' first episode (a stage resumed from another run's
    checkpoint starts at that checkpoint's steps; default 0)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [Path(run_dirs)] if isinstance(run_dirs, (str, Path)) else [Path(r) for r in run_dirs]
    offsets = monitor_offsets or [0] * len(runs)
    if len(offsets) != len(runs):
        raise ValueError(f"monitor_offsets has {len(offsets)} values for {len(runs)} runs")
    path = Path(path)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for i, (run_dir, offset) in enumerate(zip(runs, offsets, strict=True)):
        label = f" ({run_dir.name})" if len(runs) > 1 else ""
        ev_path = run_dir / "eval" / "evaluations.npz"
        if ev_path.exists():
            ev = np.load(ev_path)
            mean, std = ev["results"].mean(axis=1), ev["results"].std(axis=1)
            axes[0].plot(ev["timesteps"], mean, "o-", color=f"C{2 * i + 1}",
                         label=f"evaluation, held-out seeds{label}")  # fmt: skip
            axes[0].fill_between(ev["timesteps"], mean - std, mean + std,
                                 color=f"C{2 * i + 1}", alpha=0.2)  # fmt: skip
        mon = read_monitor(run_dir / "monitor")
        if len(mon["r"]) >= 1:
            k = max(1, min(window, len(mon["r"])))
            kernel = np.ones(k) / k
            steps = mon["steps"][k - 1 :] + offset
            axes[0].plot(steps, np.convolve(mon["r"], kernel, "valid"), color=f"C{2 * i}",
                         label=f"training, {k}-episode mean{label}")  # fmt: skip
            axes[1].plot(steps, 100 * np.convolve(mon["success"], kernel, "valid"),
                         color=f"C{2 * i}", label=run_dir.name)  # fmt: skip
        if i > 0:
            for ax in axes:
                ax.axvline(offset, color="gray", ls="--", lw=1)
    axes[0].set_xlabel("env steps")
    axes[0].set_ylabel("episode return")
    if axes[0].get_legend_handles_labels()[0]:  # a run too short to end an episode has none
        axes[0].legend(loc="lower right", fontsize=7)
    axes[1].set_xlabel("env steps")
    axes[1].set_ylabel("training success (%)")
    axes[1].set_ylim(0, 100)
    if len(runs) > 1:
        axes[1].legend(loc="lower right", fontsize=7)
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.xaxis.set_major_formatter(lambda x, _: f"{x / 1000:g}k")
    fig.suptitle("train_rl.py: " + " → ".join(r.name for r in runs))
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
    trust: bool = False,
) -> Path:
    """A policy folder (what :func:`save_policy` writes) from a ``CheckpointCallback`` pair:
    ``rl_model_<N>_steps.zip`` and ``rl_model_vecnormalize_<N>_steps.pkl`` of an ``algo`` run.
    Both files unpickle: ``trust=True`` is required (a warning names each file)."""
    from jitgym.policies.sb3 import _load_normalizer, algorithm_classes
    from jitgym.policies.trust import require_trust

    classes = algorithm_classes()
    if algo not in classes:
        raise ValueError(f"algo must be one of {sorted(classes)}, got {algo!r}")
    require_trust(model_zip, trust)
    model = classes[algo].load(Path(model_zip), device="cpu")
    normalizer = _load_normalizer(Path(vecnormalize_pkl), trust)
    from jitgym.policies import export_policy

    meta = {"algo": algo, "timesteps": int(model.num_timesteps), **(extra or {})}
    return export_policy(model, folder, normalizer, meta)
