"""A hyperparameter sweep of ``train_rl.py`` runs with Ray Tune.

    python -m jitgym.scaling.sweep sweep.yaml [--address ADDR] [--overwrite]

Every combination of the ``grid`` values is one trial; a trial is one ordinary
``train_rl.py`` run (the script run as a subprocess, so its folder is what the script writes
alone: ``final/``, ``checkpoints/``, ``eval/``, ...) in ``OUT/trial_NNN``. Ray Tune schedules
the trials on the Ray cluster, ``cpus_per_trial`` CPUs each, and collects each run's last
evaluation from ``eval/evaluations.npz``. At the end the results table is printed and written
to ``OUT/results.csv`` and the best run's folder is named (highest ``metric``).

The configuration file (YAML or JSON)::

    out: runs/sweep/ppo-lr       # the sweep's folder (trial_000/, ..., results.csv)
    metric: eval_mean_reward     # or eval_success_rate: the last evaluation's, higher is better
    cpus_per_trial: 2            # Ray CPUs one run holds (match args.n_envs)
    script: train_rl.py          # optional (default: train_rl.py in the working directory)
    args:                        # train_rl.py options every trial shares (its Args fields)
      scenario: straight,turning
      total_timesteps: 100000
      eval_freq: 20000
    grid:                        # option -> values; every combination is one trial
      learning_rate: [1.0e-4, 3.0e-4]
      gamma: [0.98, 0.99]

``out`` is the sweep's, not an option of ``args`` or ``grid``. Option names and value types
are checked against ``train_rl.py``'s ``Args`` before any run starts. On a cluster of several
machines, ``out`` and the script must be at the same path on every node (a shared file
system).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import importlib.util
import itertools
import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from jitgym.errors import JitGymUserError
from jitgym.outputs import OutputFolder, write_text_atomic
from jitgym.scaling.ray_tasks import import_ray, ray_connection

METRICS = ("eval_mean_reward", "eval_success_rate")
"""What a sweep can rank runs by: the last evaluation's mean return or success rate."""
CONFIG_KEYS = ("out", "metric", "cpus_per_trial", "script", "args", "grid")
_TYPES = ("int", "float", "str", "bool")


@dataclass(frozen=True)
class SweepConfig:
    """A sweep read from its file (:func:`load_config`)."""

    out: Path
    script: Path
    """``train_rl.py``, absolute."""
    metric: str
    cpus_per_trial: float
    args: dict[str, Any]
    grid: dict[str, list[Any]]

    def trials(self) -> list[dict[str, Any]]:
        """The ``train_rl.py`` options of every trial (shared ``args`` under each grid point),
        in grid order (the last grid key varies fastest)."""
        keys = list(self.grid)
        return [
            {**self.args, **dict(zip(keys, values, strict=True))}
            for values in itertools.product(*(self.grid[k] for k in keys))
        ]


@dataclass(frozen=True)
class TrialResult:
    """One run of the sweep."""

    trial: str
    """``trial_NNN``, its folder's name."""
    params: dict[str, Any]
    """The grid values of this run."""
    eval_mean_reward: float
    eval_success_rate: float
    """NaN when the env reports no success."""
    timesteps: int
    """Env steps at the last evaluation."""
    run_dir: Path


@dataclass(frozen=True)
class SweepResult:
    trials: list[TrialResult]
    """In grid order."""
    best: TrialResult
    metric: str


def load_train_args(script: Path) -> type:
    """``train_rl.py``'s ``Args`` dataclass, loaded from the script file."""
    if not script.is_file():
        raise JitGymUserError(
            f"train_rl.py script {script} does not exist; give its path as `script:`"
        )
    name = "_jitgym_sweep_train_rl"
    spec = importlib.util.spec_from_file_location(name, script)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    if not dataclasses.is_dataclass(getattr(module, "Args", None)):
        raise JitGymUserError(f"{script} has no Args dataclass; is it train_rl.py?")
    return module.Args


def _check_value(option: str, value: Any, field: dataclasses.Field) -> None:
    """Refuse a value that is not of the field's annotated type (``int``, ``float | None``,
    ...; an annotation it does not know is left to the script's own parser)."""
    names = {part.strip() for part in str(field.type).split("|")}
    if not names <= {*_TYPES, "None"}:
        return
    ok = (
        (value is None and "None" in names)
        or ("bool" in names and isinstance(value, bool))
        or ("int" in names and isinstance(value, int) and not isinstance(value, bool))
        or ("float" in names and isinstance(value, (int, float)) and not isinstance(value, bool))
        or ("str" in names and isinstance(value, str))
    )
    if not ok:
        raise JitGymUserError(
            f"train_rl.py option {option} takes {field.type}, got {value!r} in the sweep file"
        )


def load_config(path: str | Path, default_script: str | Path = "train_rl.py") -> SweepConfig:
    """Read and check a sweep file (see the module docstring); ``default_script`` is the
    ``train_rl.py`` of a file without ``script:``.

    Raises:
        JitGymUserError: an unknown key or option, a value of the wrong type, an empty grid,
            or runs that would make no evaluation (``eval_freq`` above ``total_timesteps``).
    """
    import yaml

    path = Path(path)
    if not path.is_file():
        raise JitGymUserError(f"sweep file {path} does not exist")
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as error:
        raise JitGymUserError(f"{path}: not YAML / JSON ({error})") from None
    if not isinstance(raw, dict):
        raise JitGymUserError(f"{path}: a sweep file is a mapping with keys {list(CONFIG_KEYS)}")
    unknown = sorted(set(raw) - set(CONFIG_KEYS))
    if unknown:
        raise JitGymUserError(f"{path}: unknown keys {unknown}; accepted: {list(CONFIG_KEYS)}")
    if not raw.get("out"):
        raise JitGymUserError(f"{path}: give `out:`, the sweep's folder")
    metric = raw.get("metric", METRICS[0])
    if metric not in METRICS:
        raise JitGymUserError(f"{path}: metric must be one of {list(METRICS)}, got {metric!r}")
    cpus = raw.get("cpus_per_trial", 1)
    if isinstance(cpus, bool) or not (isinstance(cpus, (int, float)) and cpus > 0):
        raise JitGymUserError(f"{path}: cpus_per_trial must be a number > 0, got {cpus!r}")
    args, grid = raw.get("args") or {}, raw.get("grid") or {}
    if not isinstance(args, dict) or not isinstance(grid, dict):
        raise JitGymUserError(f"{path}: `args` and `grid` are mappings of train_rl.py options")
    if not grid:
        raise JitGymUserError(f"{path}: `grid` is empty; give at least one option and its values")
    script = Path(raw.get("script", default_script)).resolve()
    fields = {f.name: f for f in dataclasses.fields(load_train_args(script))}
    for option in [*args, *grid]:
        if option == "out":
            raise JitGymUserError(f"{path}: `out` is the sweep's folder, not a per-run option")
        if option not in fields:
            raise JitGymUserError(
                f"{path}: {option!r} is not a train_rl.py option; options: {sorted(fields)}"
            )
    for option, values in grid.items():
        if not (isinstance(values, list) and values):
            raise JitGymUserError(f"{path}: grid {option} must be a non-empty list, got {values!r}")
    config = SweepConfig(
        out=Path(raw["out"]),
        script=script,
        metric=metric,
        cpus_per_trial=float(cpus),
        args=dict(args),
        grid={k: list(v) for k, v in grid.items()},
    )
    for options in config.trials():
        for option, value in options.items():
            _check_value(option, value, fields[option])
        total = options.get("total_timesteps", fields["total_timesteps"].default)
        every = options.get("eval_freq", fields["eval_freq"].default)
        if total is not None and every is not None and every > total:
            raise JitGymUserError(
                f"{path}: eval_freq {every} > total_timesteps {total}: the runs would make no "
                "evaluation to compare; lower eval_freq"
            )
    return config


def train_rl_argv(script: Path, options: dict[str, Any], run_dir: Path) -> list[str]:
    """The command line of one ``train_rl.py`` run with ``options`` into ``run_dir``."""
    argv = [sys.executable, str(script), "--out", str(run_dir), "--no-progress-bar"]
    for option, value in options.items():
        flag = "--" + option.replace("_", "-")
        if value is None:  # the script's default
            continue
        if isinstance(value, bool):
            argv.append(flag if value else "--no-" + option.replace("_", "-"))
        else:
            argv += [flag, str(value)]
    return argv


def run_metrics(run_dir: Path) -> dict[str, float]:
    """The last evaluation of a ``train_rl.py`` run folder (``eval/evaluations.npz``)."""
    import numpy as np

    path = run_dir / "eval" / "evaluations.npz"
    if not path.is_file():
        raise JitGymUserError(f"run {run_dir} made no evaluation ({path} is missing)")
    data = np.load(path)
    if not len(data["results"]):
        raise JitGymUserError(f"run {run_dir} made no evaluation ({path} is empty)")
    successes = data["successes"] if "successes" in data else []
    return {
        "eval_mean_reward": float(np.mean(data["results"][-1])),
        "eval_success_rate": float(np.mean(successes[-1])) if len(successes) else float("nan"),
        "timesteps": int(data["timesteps"][-1]),
    }


def _trial(config: dict[str, Any], plan: list[dict[str, Any]]) -> None:
    """Tune's function trainable: one ``train_rl.py`` run, then its last evaluation."""
    from ray import tune

    item = plan[config["index"]]
    run_dir, log = Path(item["run_dir"]), Path(item["log"])
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("w", encoding="utf-8") as out:
        code = subprocess.run(
            item["argv"], cwd=item["cwd"], stdout=out, stderr=subprocess.STDOUT
        ).returncode
    if code != 0:
        tail = log.read_text(encoding="utf-8", errors="replace").strip().splitlines()[-5:]
        raise RuntimeError(
            f"train_rl.py into {run_dir} exited with status {code} (log {log}): " + " | ".join(tail)
        )
    tune.report(run_metrics(run_dir))


def run_sweep(
    config: SweepConfig, *, address: str | None = None, overwrite: bool = False
) -> SweepResult:
    """Run every trial of ``config`` with Ray Tune (the cluster at ``address``, or a local Ray
    instance); writes ``results.csv`` and returns the runs in grid order and the best."""
    import_ray()
    from ray import tune

    trials = config.trials()
    cwd = str(Path.cwd())
    with OutputFolder(config.out, overwrite=overwrite, resume_flag=None) as out:
        out = out.resolve()
        plan = [
            {
                "run_dir": str(out / f"trial_{k:03d}"),
                "log": str(out / "logs" / f"trial_{k:03d}.log"),
                "argv": train_rl_argv(config.script, options, out / f"trial_{k:03d}"),
                "cwd": cwd,
            }
            for k, options in enumerate(trials)
        ]
        with ray_connection(address):
            tuner = tune.Tuner(
                tune.with_resources(
                    tune.with_parameters(_trial, plan=plan), {"cpu": config.cpus_per_trial}
                ),
                param_space={"index": tune.grid_search(list(range(len(trials))))},
                tune_config=tune.TuneConfig(metric=config.metric, mode="max"),
                run_config=tune.RunConfig(
                    name="tune",
                    storage_path=str(out),
                    verbose=0,
                    failure_config=tune.FailureConfig(max_failures=0),
                ),
            )
            grid = tuner.fit()
        by_index = {}
        for result in grid:
            if result.error is not None:
                raise RuntimeError(f"a sweep trial failed: {result.error}")
            by_index[result.config["index"]] = result.metrics
        rows = [
            TrialResult(
                trial=f"trial_{k:03d}",
                params={key: trials[k][key] for key in config.grid},
                eval_mean_reward=by_index[k]["eval_mean_reward"],
                eval_success_rate=by_index[k]["eval_success_rate"],
                timesteps=int(by_index[k]["timesteps"]),
                run_dir=Path(plan[k]["run_dir"]),
            )
            for k in range(len(trials))
        ]
        best = max(rows, key=lambda r: (getattr(r, config.metric), -int(r.trial[6:])))
        _write_results(out / "results.csv", rows, list(config.grid))
        return SweepResult(rows, best, config.metric)


def _write_results(path: Path, rows: list[TrialResult], keys: list[str]) -> None:
    import io

    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["trial", *keys, *METRICS, "timesteps", "run_dir"])
    for r in rows:
        writer.writerow(
            [r.trial, *(r.params[k] for k in keys), r.eval_mean_reward, r.eval_success_rate,
             r.timesteps, r.run_dir]
        )  # fmt: skip
    write_text_atomic(path, buffer.getvalue())


def format_table(result: SweepResult) -> str:
    """The sweep's runs as a Markdown table, the best marked."""
    keys = list(result.trials[0].params)
    lines = [
        "| trial | " + " | ".join(keys) + " | eval reward | eval success | steps |",
        "|" + " --- |" * (len(keys) + 4),
    ]
    for r in result.trials:
        mark = " (best)" if r is result.best else ""
        lines.append(
            f"| {r.trial}{mark} | "
            + " | ".join(str(r.params[k]) for k in keys)
            + f" | {r.eval_mean_reward:.2f} | {r.eval_success_rate:.2f} | {r.timesteps} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None, script: str | None = None) -> int:
    """The sweep's command line; ``script`` (``train_rl.py``'s own path, when it hands
    ``--sweep CONFIG`` here) is the default of the file's ``script:``. User errors print one
    line and return 2."""
    parser = argparse.ArgumentParser(
        prog="python -m jitgym.scaling.sweep",
        description="A grid sweep of train_rl.py runs with Ray Tune (docs/scaling.md).",
    )
    parser.add_argument("config", nargs="?", help="the sweep file (YAML or JSON)")
    parser.add_argument("--sweep", dest="sweep_file", help="the sweep file (train_rl.py's flag)")
    parser.add_argument("--backend", choices=["ray"], default="ray", help="where runs go: ray")
    parser.add_argument(
        "--address",
        default=None,
        help="the Ray cluster (host:port, ray://host:port or auto; default: a local instance)",
    )
    parser.add_argument("--overwrite", action="store_true", help="replace what OUT holds")
    parser.add_argument("--json", action="store_true", help="one JSON object on the last line")
    args = parser.parse_args(argv)
    path = args.sweep_file or args.config
    if path is None or (args.sweep_file and args.config):
        parser.error("give the sweep file once: CONFIG or --sweep CONFIG")
    try:
        config = load_config(path, script or "train_rl.py")
        result = run_sweep(config, address=args.address, overwrite=args.overwrite)
    except JitGymUserError as error:
        print(f"{parser.prog}: error: {error}", file=sys.stderr)
        return 2
    print(format_table(result))
    print(
        f"best: {result.best.run_dir} ({result.metric} {getattr(result.best, result.metric):.3f})"
    )
    if args.json:
        print(
            json.dumps(
                {
                    "best": str(result.best.run_dir),
                    "metric": result.metric,
                    "results": str(Path(config.out) / "results.csv"),
                    "trials": [
                        {**dataclasses.asdict(r), "run_dir": str(r.run_dir)} for r in result.trials
                    ],
                }
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
