"""Helpers for training SB3 follow policies: the env stack, dataclass → argparse, the
rl-baselines3-zoo hyperparameter files, the throughput progress bar, saving, and the checkpoints
``--resume`` continues from (atomic writes, the RNG and env state beside them, the monitor logs
cut back to them).

``train_rl.py`` (the entry point) reads top to bottom; what it shares with the benchmark and the
tests lives here so it is written once.
"""

from __future__ import annotations

import ast
import base64
import dataclasses
import importlib
import inspect
import json
import os
import random
import re
import time
import warnings
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, ProgressBarCallback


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
    ``append_monitor``, as a resumed run does; its ``t`` column then continues from the file's
    ``t_start``)."""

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
        header = monitor_header(filename + ".monitor.csv") if append else None
        if header is not None:
            env.t_start = header["t_start"]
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


# ---- monitor logs -----------------------------------------------------------------------------

MONITOR_SUFFIX = ".monitor.csv"
"""The name SB3's ``Monitor`` / ``VecMonitor`` give their CSVs (``<rank>.monitor.csv``,
``batched.monitor.csv``): a ``#{"t_start": ..., "env_id": ...}`` line, the column line
``r,l,t,success``, then one row per finished episode (return, length, seconds since
``t_start``, success)."""


def monitor_header(path: str | Path) -> dict | None:
    """The JSON object on a monitor CSV's first line (``t_start`` as a float), or None when the
    file is absent or its first line is not one."""
    try:
        with open(path, encoding="utf-8") as handle:
            first = handle.readline()
    except OSError:
        return None
    if not first.startswith("#"):
        return None
    try:
        header = json.loads(first[1:])
        header["t_start"] = float(header["t_start"])
    except (ValueError, KeyError, TypeError):
        return None
    return header


def batched_monitor(venv, filename: str | Path, append: bool, info_keywords=("success",)):
    """SB3's ``VecMonitor`` over ``venv`` writing ``filename`` (``...monitor.csv``), appending to
    it when ``append`` and it exists (``VecMonitor`` itself always overwrites), its ``t`` column
    continuing from the file's ``t_start``."""
    from stable_baselines3.common.monitor import ResultsWriter
    from stable_baselines3.common.vec_env import VecMonitor

    monitor = VecMonitor(venv, None, info_keywords=info_keywords)
    header = monitor_header(filename) if append else None
    if header is not None:
        monitor.t_start = header["t_start"]
    spec = getattr(venv, "spec", None)
    monitor.results_writer = ResultsWriter(
        str(filename),
        header={"t_start": monitor.t_start, "env_id": str(getattr(spec, "id", None))},
        extra_keys=info_keywords,
        override_existing=header is None,
    )
    return monitor


def _monitor_lines(path: Path) -> tuple[bytes, list[int], int | None]:
    """A monitor CSV's bytes, the end offset of each complete line, and the index of the column
    line (None when it has none yet)."""
    data = path.read_bytes()
    ends, start = [], 0
    while (cut := data.find(b"\n", start)) >= 0:
        ends.append(cut + 1)
        start = cut + 1
    column = None
    for i, end in enumerate(ends):
        line = data[(ends[i - 1] if i else 0) : end]
        if not line.startswith(b"#"):
            column = i
            break
    return data, ends, column


def count_monitor_rows(path: str | Path) -> int:
    """The episodes (complete rows) a monitor CSV holds."""
    _, ends, column = _monitor_lines(Path(path))
    return 0 if column is None else len(ends) - column - 1


def monitor_rows_within(path: str | Path, steps: float) -> int:
    """How many leading rows of a monitor CSV ended within ``steps`` env steps of its env:
    the rows whose running sum of the ``l`` column is ≤ ``steps``."""
    path = Path(path)
    data, ends, column = _monitor_lines(path)
    if column is None:
        return 0
    lines = data[: ends[-1]].decode("utf-8").splitlines()[column:]
    at = lines[0].split(",").index("l")
    total, kept = 0.0, 0
    for line in lines[1:]:
        total += float(line.split(",")[at])
        if total > steps:
            break
        kept += 1
    return kept


def truncate_monitor(path: str | Path, rows: int) -> int:
    """Cut a monitor CSV back to its header and its first ``rows`` episodes (and any partial
    last line off), in place with one ``os.truncate``; returns the rows removed."""
    path = Path(path)
    _, ends, column = _monitor_lines(path)
    if column is None:  # no column line yet: keep the complete lines
        os.truncate(path, ends[-1] if ends else 0)
        return 0
    keep = min(rows, len(ends) - column - 1)
    os.truncate(path, ends[column + keep])
    return len(ends) - column - 1 - keep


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


# ---- checkpoints: written atomically, with the state --resume restores ------------------------

STATE_FORMAT = 1
"""The version of the checkpoint state files :func:`training_state` writes."""
_BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")
_CHECKPOINT_NAME = re.compile(
    r"rl_model_(?:(?:vecnormalize|replay_buffer|state)_)?(\d+)_steps\.(?:zip|pkl|npz|json)"
)


class CheckpointWarning(UserWarning):
    """``--resume`` skipped a checkpoint (a file missing or not loading), or continues from one
    without a state file (written by an older ``train_rl.py``, or a first checkpoint cut short
    before its state file)."""


class Checkpoint(NamedTuple):
    """The files of one checkpoint in a ``checkpoints/`` folder: SB3's ``CheckpointCallback``
    names, with the state file beside them. Not all need exist."""

    steps: int
    """env steps trained (summed over the envs) when it was written"""
    model: Path
    """``rl_model_<N>_steps.zip``: the SB3 model (it unpickles: load it only if trusted)"""
    vecnormalize: Path
    """``rl_model_vecnormalize_<N>_steps.pkl``: the ``VecNormalize`` statistics (a pickle)"""
    replay_buffer: Path
    """``rl_model_replay_buffer_<N>_steps.npz``: sac / td3 / tqc's replay buffer, its filled
    rows (:func:`save_replay_buffer`; nothing unpickled)"""
    state: Path
    """``rl_model_state_<N>_steps.json``: :func:`training_state`, written last"""


def checkpoint_files(folder: str | Path, steps: int) -> Checkpoint:
    """The paths of the checkpoint of ``steps`` steps in ``folder``."""
    folder = Path(folder)

    def path(kind: str, ext: str) -> Path:
        return folder / f"rl_model_{kind}{steps}_steps.{ext}"

    return Checkpoint(steps, path("", "zip"), path("vecnormalize_", "pkl"),
                      path("replay_buffer_", "npz"), path("state_", "json"))  # fmt: skip


def list_checkpoints(folder: str | Path) -> list[Checkpoint]:
    """The checkpoints of which ``folder`` holds at least one file, newest first."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = (_CHECKPOINT_NAME.fullmatch(p.name) for p in folder.iterdir())
    steps = {int(match.group(1)) for match in found if match}
    return [checkpoint_files(folder, n) for n in sorted(steps, reverse=True)]


def _json_data(value):
    """numpy arrays and tuples inside ``value`` as lists (JSON data)."""
    if isinstance(value, dict):
        return {k: _json_data(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_data(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def generator_state(generator: np.random.Generator) -> dict:
    """A numpy ``Generator``'s bit-generator state as JSON data (PCG64's 128-bit integers as
    they are; JSON integers have no size limit)."""
    return _json_data(generator.bit_generator.state)


def generator_from_state(state: dict) -> np.random.Generator:
    """The ``Generator`` whose state :func:`generator_state` gave.

    Raises:
        ValueError: ``state`` is not the state of one of numpy's bit generators.
    """
    name = state.get("bit_generator") if isinstance(state, dict) else None
    if name not in _BIT_GENERATORS:
        raise ValueError(f"not a numpy bit-generator state (accepted: {_BIT_GENERATORS}): {name!r}")
    bit = getattr(np.random, name)()
    try:
        bit.state = _numpy_state(state)
    except (TypeError, KeyError, OverflowError) as exc:
        raise ValueError(f"bad {name} state: {exc}") from None
    return np.random.Generator(bit)


def _numpy_state(state: dict) -> dict:
    """A state from JSON with MT19937's key as the uint32 array numpy asks for."""
    inner = state.get("state")
    if isinstance(inner, dict) and "key" in inner:
        return {**state, "state": {**inner, "key": np.asarray(inner["key"], dtype=np.uint32)}}
    return state


class TrainingState(NamedTuple):
    """What a checkpoint's state file holds, ready to restore (:func:`read_training_state`)."""

    num_timesteps: int
    python_rng: tuple
    """``random.getstate()``"""
    numpy_rng: dict
    """``numpy.random.get_state(legacy=False)``"""
    torch_rng: Any
    """``torch.get_rng_state()`` (CPU; the project trains on the CPU)"""
    action_space_rng: np.random.Generator
    """the model's action space's generator (off-policy warm-up actions)"""
    env_rngs: list[np.random.Generator]
    """each training env's ``np_random``: the scenes of its next episodes"""
    eval_env_rngs: list[np.random.Generator] | None
    """the evaluation env's, likewise"""
    monitor_rows: dict[str, int]
    """episodes each monitor CSV held (file name → rows)"""


def training_state(model, eval_env=None, monitor_dir: str | Path | None = None) -> dict:
    """The state a checkpoint needs beyond SB3's files, as JSON data: the step count, Python's,
    numpy's and torch's generators, the model's action space's generator, each training env's
    and evaluation env's ``np_random`` (the follow env draws every episode's scene and noise
    streams from it at reset, nothing while stepping) and the rows of each monitor CSV."""
    import torch

    version, internal, gauss = random.getstate()
    monitors = sorted(Path(monitor_dir).glob("*" + MONITOR_SUFFIX)) if monitor_dir else []
    return {
        "format": STATE_FORMAT,
        "num_timesteps": int(model.num_timesteps),
        "python_rng": [version, list(internal), gauss],
        # SB3 draws from numpy's global generator (replay-buffer sampling, action noise).
        "numpy_rng": _json_data(np.random.get_state(legacy=False)),  # noqa: NPY002
        "torch_rng": base64.b64encode(torch.get_rng_state().numpy().tobytes()).decode("ascii"),
        "action_space_rng": generator_state(model.action_space.np_random),
        "env_rng": [generator_state(g) for g in model.get_env().get_attr("np_random")],
        "eval_env_rng": None
        if eval_env is None
        else [generator_state(g) for g in eval_env.get_attr("np_random")],
        "monitor_rows": {p.name: count_monitor_rows(p) for p in monitors},
    }


def read_training_state(path: str | Path) -> TrainingState:
    """A state file :func:`training_state` wrote, every value checked (on scratch generators).

    Raises:
        ValueError: the file is not JSON or not such a state; the message names it.
    """
    import torch

    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(data, dict) or data.get("format") != STATE_FORMAT:
            raise ValueError(f"format must be {STATE_FORMAT}")
        version, internal, gauss = data["python_rng"]
        python_rng = (version, tuple(internal), gauss)
        random.Random().setstate(python_rng)
        numpy_rng = _numpy_state(data["numpy_rng"])
        np.random.RandomState().set_state(numpy_rng)
        raw = np.frombuffer(base64.b64decode(data["torch_rng"], validate=True), dtype=np.uint8)
        torch_rng = torch.from_numpy(raw.copy())
        torch.Generator().set_state(torch_rng)
        eval_rngs = data["eval_env_rng"]
        rows = data["monitor_rows"]
        if not all(isinstance(v, int) and v >= 0 for v in rows.values()):
            raise ValueError(f"monitor_rows must be counts, got {rows!r}")
        return TrainingState(
            num_timesteps=int(data["num_timesteps"]),
            python_rng=python_rng,
            numpy_rng=numpy_rng,
            torch_rng=torch_rng,
            action_space_rng=generator_from_state(data["action_space_rng"]),
            env_rngs=[generator_from_state(s) for s in data["env_rng"]],
            eval_env_rngs=None
            if eval_rngs is None
            else [generator_from_state(s) for s in eval_rngs],
            monitor_rows={str(k): v for k, v in rows.items()},
        )
    except (OSError, ValueError, TypeError, KeyError, AttributeError, RuntimeError) as exc:
        raise ValueError(f"{path} is not a checkpoint state file ({exc})") from None


def restore_training_state(state: TrainingState, model, eval_env=None) -> None:
    """Set the generators :func:`training_state` saved: the global ones, the model's action
    space's and each env's ``np_random`` (``model``'s env and ``eval_env``), so that the next
    resets draw the scenes the checkpointed run would have drawn next."""
    import torch

    random.setstate(state.python_rng)
    np.random.set_state(state.numpy_rng)  # noqa: NPY002 - SB3's global generator
    torch.set_rng_state(state.torch_rng)
    model.action_space.np_random.bit_generator.state = state.action_space_rng.bit_generator.state
    for venv, rngs in ((model.get_env(), state.env_rngs), (eval_env, state.eval_env_rngs)):
        if venv is None or rngs is None:
            continue
        if len(rngs) != venv.num_envs:
            raise ValueError(
                f"the checkpoint holds {len(rngs)} env generators for {venv.num_envs} envs"
            )
        for i, generator in enumerate(rngs):
            venv.set_attr("np_random", generator, indices=[i])


class AtomicCheckpointCallback(BaseCallback):
    """Checkpoints for ``--resume`` in ``folder``: at the first rollout start at or past each
    multiple of ``every_steps`` env steps (so after the update that ended the rollout before:
    the weights hold every step counted), and at the end of training.

    Each file is written under a temporary name and renamed into place
    (:func:`jitgym.outputs.atomic_file`): the model ``.zip``, the ``VecNormalize`` ``.pkl``, the
    replay buffer ``.npz`` (``save_replay_buffer``, :func:`save_replay_buffer`), then the
    state file (:func:`training_state`), whose presence marks the checkpoint whole. Only the
    newest ``keep_replay_buffers`` checkpoints keep their replay buffer (up to the buffer's
    whole capacity each); older ones keep the model and statistics (for ``--init-from`` and
    export).
    ``start_steps``: the steps of the checkpoint this run continues from (not written again).
    """

    def __init__(
        self,
        folder: str | Path,
        every_steps: int,
        *,
        save_replay_buffer: bool = False,
        monitor_dir: str | Path | None = None,
        eval_env=None,
        start_steps: int | None = None,
        keep_replay_buffers: int = 2,
    ) -> None:
        super().__init__()
        self.folder = Path(folder)
        self.every_steps = every_steps
        self.save_replay_buffer = save_replay_buffer
        self.monitor_dir = monitor_dir
        self.eval_env = eval_env
        self.keep_replay_buffers = keep_replay_buffers
        self._saved = start_steps
        self._next = 0

    def _on_training_start(self) -> None:
        self._next = (self.num_timesteps // self.every_steps + 1) * self.every_steps

    def _on_rollout_start(self) -> None:
        if self.num_timesteps >= self._next:
            self.save()
            self._next = (self.num_timesteps // self.every_steps + 1) * self.every_steps

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        if self.num_timesteps != self._saved:
            self.save()

    def save(self) -> Checkpoint:
        """Write the checkpoint of the model's current step count."""
        from jitgym.outputs import atomic_file, write_text_atomic

        files = checkpoint_files(self.folder, int(self.num_timesteps))
        # A file of this step left by a stopped run's checkpoint that did not load: without
        # its old state file the mix of new and old files is never taken as whole.
        files.state.unlink(missing_ok=True)
        with atomic_file(files.model) as tmp:
            self.model.save(tmp)
        normalizer = self.model.get_vec_normalize_env()
        if normalizer is not None:
            with atomic_file(files.vecnormalize) as tmp:
                normalizer.save(tmp)
        if self.save_replay_buffer:
            with atomic_file(files.replay_buffer) as tmp:
                save_replay_buffer(self.model.replay_buffer, tmp)
        state = training_state(self.model, self.eval_env, self.monitor_dir)
        write_text_atomic(files.state, json.dumps(state) + "\n")
        self._saved = files.steps
        if self.save_replay_buffer:
            buffers = [c.replay_buffer for c in list_checkpoints(self.folder)]
            for old in [p for p in buffers if p.exists()][self.keep_replay_buffers :]:
                old.unlink()
        return files


_BUFFER_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def _buffer_arrays(buffer) -> dict[str, np.ndarray]:
    """An SB3 ``ReplayBuffer``'s / ``DictReplayBuffer``'s arrays by name (a Dict observation's
    as ``observations.<key>``); each is (buffer_size, n_envs, ...)."""
    arrays = {}
    for name in _BUFFER_FIELDS:
        value = getattr(buffer, name, None)
        if isinstance(value, dict):
            arrays.update({f"{name}.{key}": array for key, array in value.items()})
        elif value is not None:  # next_observations is None with optimize_memory_usage
            arrays[name] = value
    return arrays


def _filled_rows(buffer, name: str) -> int:
    """The rows of a buffer array that hold transitions (with ``optimize_memory_usage`` the
    observations hold the next observation of the last one too)."""
    if buffer.full:
        return buffer.buffer_size
    extra = name.startswith("observations") and getattr(buffer, "optimize_memory_usage", False)
    return min(buffer.pos + int(extra), buffer.buffer_size)


def save_replay_buffer(buffer, path: str | Path) -> None:
    """Write an SB3 replay buffer's filled rows to ``path`` (``.npz``, no pickle: loading it
    runs no code), with its ``buffer_size``, ``pos`` and ``full``. SB3's own
    ``save_replay_buffer`` pickles the whole capacity (≈ 0.4 GB for SB3's default 10⁶
    transitions of the follow env's 45 observation values) at every checkpoint."""
    arrays = {name: a[: _filled_rows(buffer, name)] for name, a in _buffer_arrays(buffer).items()}
    meta = {"buffer_size": buffer.buffer_size, "pos": buffer.pos, "full": buffer.full}
    np.savez(path, **arrays, **{k: np.asarray(v) for k, v in meta.items()})


def load_replay_buffer(buffer, path: str | Path) -> None:
    """Fill ``buffer`` (the model's, allocated as SB3 does) from :func:`save_replay_buffer`'s
    file, read with ``allow_pickle=False``.

    Raises:
        ValueError: the file is not such a buffer, or one of another size, layout or type.
    """
    target = _buffer_arrays(buffer)
    with np.load(path, allow_pickle=False) as data:
        names = set(data.files) - {"buffer_size", "pos", "full"}
        if names != set(target) or int(data["buffer_size"]) != buffer.buffer_size:
            raise ValueError(
                f"{path} is not a replay buffer of this layout ({sorted(names)}, size "
                f"{data['buffer_size'] if 'buffer_size' in data.files else '?'}; expected "
                f"{sorted(target)}, size {buffer.buffer_size})"
            )
        buffer.pos, buffer.full = int(data["pos"]), bool(data["full"])
        for name, array in target.items():
            saved = data[name]
            rows = _filled_rows(buffer, name)
            if saved.shape != (rows, *array.shape[1:]) or saved.dtype != array.dtype:
                raise ValueError(
                    f"{path}: {name} is {saved.dtype} {saved.shape}, expected {array.dtype} "
                    f"{(rows, *array.shape[1:])}"
                )
            array[:rows] = saved


class LoadedCheckpoint(NamedTuple):
    """A checkpoint whose files all loaded (:func:`load_newest_checkpoint`)."""

    files: Checkpoint
    model: Any
    """the SB3 model, without an env (``model.set_env`` gives it one), its replay buffer
    loaded when the checkpoint has one"""
    normalizer: Any
    """the ``VecNormalize`` without its ``VecEnv`` (``set_venv`` gives it one), or None"""
    state: TrainingState | None
    """None for a checkpoint without a state file"""


def load_checkpoint(
    files: Checkpoint,
    algo_cls: type,
    *,
    normalized: bool,
    replay_buffer: bool,
    state: bool,
    trust: bool,
    flag: str,
) -> LoadedCheckpoint:
    """Load a checkpoint's model, its ``VecNormalize`` statistics (``normalized``), its replay
    buffer (``replay_buffer``, :func:`load_replay_buffer`) and its state file (``state``).
    The model and the statistics unpickle: they are loaded only
    with ``trust`` (:func:`jitgym.policies.trust.require_trust`, ``flag`` naming the option),
    each with an ``UnsafeFileWarning`` naming it.

    Raises:
        UntrustedFileError: ``trust`` is false; nothing was read.
        ValueError: the files do not belong together (another step count), or the state file
            is not one; whatever SB3, pickle or torch raise for a missing or corrupt file.
    """
    import pickle

    from jitgym.policies.trust import require_trust

    require_trust(files.model, trust, flag)
    model = algo_cls.load(files.model, device="cpu")
    if int(model.num_timesteps) != files.steps:
        raise ValueError(f"{files.model.name} holds a model of {model.num_timesteps} steps")
    normalizer = None
    if normalized:
        require_trust(files.vecnormalize, trust, flag)
        with open(files.vecnormalize, "rb") as handle:
            normalizer = pickle.load(handle)
        if not hasattr(normalizer, "set_venv"):
            raise ValueError(f"{files.vecnormalize.name} holds no VecNormalize")
    if replay_buffer:
        load_replay_buffer(model.replay_buffer, files.replay_buffer)
    training = read_training_state(files.state) if state else None
    if training is not None and training.num_timesteps != files.steps:
        raise ValueError(f"{files.state.name} is the state of step {training.num_timesteps}")
    return LoadedCheckpoint(files, model, normalizer, training)


def load_newest_checkpoint(
    candidates: list[Checkpoint],
    algo_cls: type,
    *,
    normalized: bool,
    off_policy: bool,
    trust: bool,
    flag: str,
) -> LoadedCheckpoint | None:
    """The newest of ``candidates`` (newest first, :func:`list_checkpoints`) whose files are all
    there and all load: the model, the ``VecNormalize`` statistics when ``normalized``, and,
    when any candidate has a state file (every checkpoint this module writes has), the state
    file and (``off_policy``) the replay buffer. Each skipped one, and the one used instead,
    is named in a :class:`CheckpointWarning`. The pickles are loaded only with ``trust``
    (:func:`jitgym.policies.trust.require_trust`, ``flag`` naming the option), each with an
    ``UnsafeFileWarning``.

    Returns None when there are no candidates, or when none is whole and none failed to load
    (a run stopped while writing its first checkpoint: it starts over, with a warning).

    Raises:
        UntrustedFileError: ``trust`` is false.
        JitGymUserError: no candidate loads (a ``ValueError``); the message names each one and
            why.
    """
    from jitgym.errors import JitGymUserError
    from jitgym.policies.trust import UntrustedFileError

    with_state = any(c.state.is_file() for c in candidates)
    skipped: list[tuple[Checkpoint, str, bool]] = []  # (checkpoint, why, only incomplete)
    for files in candidates:
        needed = [files.model] + [files.vecnormalize] * normalized + [files.state] * with_state
        needed += [files.replay_buffer] * (with_state and off_policy)
        missing = [p.name for p in needed if not p.is_file()]
        if missing:
            skipped.append((files, f"{', '.join(missing)} missing", True))
            continue
        try:
            loaded = load_checkpoint(
                files, algo_cls, normalized=normalized, trust=trust, flag=flag,
                replay_buffer=off_policy and files.replay_buffer.is_file(), state=with_state,
            )  # fmt: skip
        except UntrustedFileError:
            raise
        except Exception as exc:  # a corrupt pickle or zip can raise anything
            skipped.append((files, f"{type(exc).__name__}: {exc}", False))
            continue
        if skipped:
            names = "; ".join(f"{c.model.name} ({why})" for c, why, _ in skipped)
            warnings.warn(
                f"--resume: skipped the newer checkpoint(s) {names}; continuing from "
                f"{files.model} instead",
                CheckpointWarning,
                stacklevel=2,
            )
        if loaded.state is None:
            warnings.warn(
                f"--resume: {files.model} has no state file ({files.state.name}): the env and "
                "RNG state are not restored (the envs are reseeded from the seed and the step "
                "count) and the monitor CSVs are cut by episode lengths",
                CheckpointWarning,
                stacklevel=2,
            )
        return loaded
    if not skipped:
        return None
    names = "; ".join(f"{c.model.name} ({why})" for c, why, _ in skipped)
    if all(incomplete for _, _, incomplete in skipped):
        warnings.warn(
            f"--resume: no whole checkpoint in {candidates[0].model.parent} ({names}); "
            "starting the run over",
            CheckpointWarning,
            stacklevel=2,
        )
        return None
    raise JitGymUserError(
        f"--resume: no checkpoint in {candidates[0].model.parent} loads: {names}; remove them "
        "to start the run over, or pass --overwrite"
    )
