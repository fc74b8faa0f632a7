"""``jitgym track ablation``: the paper's two ablation tables at one short budget per row.

Table 1 (components, cumulative): the MOTR baseline, + motion-inspired denoising (MIDT),
+ semantic query refinement (SQR), + motion-aware rectification (MAR): the first four rows of
:func:`~jitgym.tracking.model.config.ablation_rows`. Table 2 (denoising): the baseline, +
Gaussian denoising (DTS) and + MIDT from :func:`~jitgym.tracking.model.config.denoising_rows`.
The baseline and +MIDT are the same configs in both tables, so they are trained once.

Every row gets the same stage-2 budget (``steps``) from the same stage-1 detector, then runs
on the held-out test split and is scored with TrackEval (:mod:`jitgym.tracking.evaluation`).
Per row, under ``out/<slug>/``: ``last.pt`` (reused when it already holds ``steps`` steps of
this row), ``pred/<seq>.txt`` and ``scores.json``. ``out/results.json`` holds every row and
``out/tables.md`` the two markdown tables; with ``docs`` (a markdown file the user names) the
tables also replace the part of that file between :data:`MARK_START` and :data:`MARK_END`
(appended at the end when the markers are missing). With two or more test
sequences, each row's MOTA and IDF1 difference to the baseline comes with its 95 % interval
from a paired bootstrap over the sequences (:func:`~jitgym.tracking.comparison.paired_bootstrap`),
so a table shows which differences the choice of test sequences could make.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import shlex
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from tqdm import tqdm

MARK_START = "<!-- ablation:start -->"
MARK_END = "<!-- ablation:end -->"

TABLE1: tuple[tuple[str, str], ...] = (
    ("baseline", "baseline"),
    ("+MIDT", "+MIDT"),
    ("+MIDT+SQR", "+SQR"),
    ("+MIDT+SQR+MAR", "+MAR"),
)
"""(preset row name of ``ablation_rows()``, display label) of the component table."""

TABLE2: tuple[tuple[str, str], ...] = (
    ("baseline", "baseline"),
    ("+DTS", "+DTS"),
    ("+MIDT", "+MIDT"),
)
"""(preset row name of ``denoising_rows()``, display label) of the denoising table."""

TABLES = (
    ("Table 1: components (cumulative)", TABLE1),
    ("Table 2: denoising training", TABLE2),
)


def all_rows() -> list[str]:
    """Preset names of every row of both tables, each once, in table order."""
    out: list[str] = []
    for _, table in TABLES:
        out.extend(name for name, _ in table if name not in out)
    return out


def row_slug(name: str) -> str:
    """Folder name of a row: ``"+MIDT+SQR"`` -> ``"midt-sqr"``."""
    return name.lower().replace("+", "-").replace(" ", "-").strip("-")


def resolve_rows(names: list[str] | None) -> list[str]:
    """Preset names of the requested rows (preset names or display labels); all when None."""
    if names is None:
        return all_rows()
    by_label = {label: name for _, table in TABLES for name, label in table}
    known = all_rows()
    out: list[str] = []
    for text in names:
        name = text if text in known else by_label.get(text)
        if name is None:
            raise ValueError(f"unknown ablation row {text!r}; choose from {known} (or labels)")
        if name not in out:
            out.append(name)
    return out


def _check_tables() -> None:
    """The shared rows must be the same config in both tables (else they are not reused)."""
    from jitgym.tracking.model.config import ablation_rows, denoising_rows

    components, denoising = ablation_rows(), denoising_rows()
    for name, _ in TABLE1:
        if name not in components:
            raise RuntimeError(f"ablation_rows() has no row {name!r}: {sorted(components)}")
    for name, _ in TABLE2:
        if name not in denoising:
            raise RuntimeError(f"denoising_rows() has no row {name!r}: {sorted(denoising)}")
    for name in set(components) & set(denoising):
        if components[name] != denoising[name]:
            raise RuntimeError(f"row {name!r} differs between ablation_rows and denoising_rows")


def select_sequences(test: Path, sequences: str | list[str] | int | None) -> list[str]:
    """Sequence names to score: all of ``test``, the first N (an int or a digit string), or
    the given names (a list or a comma-separated string)."""
    from jitgym.tracking.data.motchallenge import find_motchallenge_sequences

    names = [p.name for p in find_motchallenge_sequences(test)]
    if sequences is None:
        return names
    if isinstance(sequences, str):
        text = sequences.strip()
        if text.isdigit():
            sequences = int(text)
        else:
            sequences = [s.strip() for s in text.split(",") if s.strip()]
    if isinstance(sequences, int):
        if not 1 <= sequences <= len(names):
            raise ValueError(f"--sequences {sequences}: {test} holds {len(names)} sequences")
        return names[:sequences]
    missing = [s for s in sequences if s not in names]
    if missing or not sequences:
        raise ValueError(f"sequences {missing or sequences} not in {test} (it holds {names})")
    return list(sequences)


def _checkpoint_state(path: Path, job: dict[str, Any]) -> str:
    """``"done"`` (reuse), ``"resume"`` (an interrupted run of this row) or ``"fresh"``.

    A checkpoint is this row's when its training config has the same preset, step budget,
    data root and stage-1 detector; otherwise the row is trained again from the start.
    """
    if not path.is_file():
        return "fresh"
    from jitgym.tracking.model.checkpoint import CheckpointError, read_header

    try:
        meta = read_header(path).get("meta", {})
    except CheckpointError:
        return "fresh"
    train_cfg = meta.get("train_config", {})
    same = (
        train_cfg.get("preset") == job["name"]
        and train_cfg.get("total_steps") == job["steps"]
        and train_cfg.get("data_root") == job["data_root"]
        and train_cfg.get("init_detector") == job["init_detector"]
    )
    if not same:
        return "fresh"
    return "done" if meta.get("step") == job["steps"] else "resume"


def _finite(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def run_row(job: dict[str, Any]) -> dict[str, Any]:
    """Train (or reuse) one row, track the test sequences and score them (a worker's job)."""
    import torch

    from jitgym.tracking.evaluation import evaluate
    from jitgym.tracking.shipped import frames_from_sequence, load_tracker, run_tracker
    from jitgym.tracking.train import TrainConfig, train

    name, steps, threads = job["name"], job["steps"], job["threads"]
    torch.set_num_threads(threads)
    row_dir = Path(job["out"]) / row_slug(name)
    last = row_dir / "last.pt"
    state = _checkpoint_state(last, job)
    t0 = time.perf_counter()
    if state != "done":
        cfg = TrainConfig(
            preset=name,
            data_root=job["data_root"],
            total_steps=steps,
            out_dir=str(row_dir),
            init_detector=job["init_detector"],
            threads=threads,
        )
        last = train(cfg, resume=state == "resume", progress=job["progress"])
    train_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    tracker = load_tracker(str(last), threads=threads)
    if job.get("runtime") is not None:
        from jitgym.tracking.model.config import runtime_from_dict
        from jitgym.tracking.model.runtime import JitTrackTracker

        tracker = JitTrackTracker(tracker.network, runtime_from_dict(job["runtime"]))
    tuned = None
    if job.get("tune_val") is not None:
        from jitgym.tracking.runtime_tuning import tune_runtime

        best, grid = tune_runtime(
            tracker,
            job["tune_val"],
            {"birth_score": tuple(job["tune_births"])},
            job["tune_sequences"],
        )
        tuned = {
            "birth_score": best.birth_score,
            "grid": grid,
            "tune_s": round(time.perf_counter() - t0, 1),
        }
        t0 = time.perf_counter()
    test = Path(job["test"])
    pred = row_dir / "pred"
    for stale in pred.glob("*.txt") if pred.is_dir() else ():
        stale.unlink()  # evaluate() rejects result files of sequences not scored
    frames = 0
    for seq in job["sequences"]:
        frames += run_tracker(tracker, frames_from_sequence(test / seq), pred / f"{seq}.txt")
    track_s = time.perf_counter() - t0
    results = evaluate(test, pred, job["sequences"])
    (row_dir / "scores.json").write_text(json.dumps(results.to_dict(), indent=2))
    s = results.combined
    high = None
    if results.jitter is not None:
        high = next(b for b in results.jitter.bins if b.name == "high")
    return {
        "name": name,
        "slug": row_slug(name),
        "checkpoint": str(last),
        "trained": state != "done",
        "train_s": round(train_s, 1),
        "track_ms_per_frame": round(1e3 * track_s / max(frames, 1), 2),
        "frames": frames,
        "hota": _finite(s.hota),
        "mota": _finite(s.mota),
        "idf1": _finite(s.idf1),
        "ids": s.id_switches,
        "gt_boxes": s.gt_boxes,
        "recall": _finite(s.recall),
        "precision": _finite(s.precision),
        "birth_score": tracker.runtime.birth_score,
        "tuning": tuned,
        "ids_per_1k_high_shake": None if high is None else _finite(high.id_switches_per_1000_gt),
        "high_shake_edge": None if results.jitter is None else results.jitter.edges[1],
        "shake_measure": None if results.jitter is None else results.jitter.measure,
        "scores": str(row_dir / "scores.json"),
        "pred": str(pred),
    }


VERSUS_METRICS = ("mota", "idf1")
"""The metrics each row is compared on against the baseline (:func:`compare_with_baseline`)."""


def compare_with_baseline(
    rows: dict[str, dict[str, Any]],
    test: str | Path,
    sequences: list[str],
    resamples: int = 2000,
    seed: int = 0,
) -> None:
    """Add ``row["vs_baseline"]`` to every row but the baseline: per metric of
    :data:`VERSUS_METRICS` the difference to the baseline, its 95 % interval and the share of
    draws in which the row is better, from a paired bootstrap over ``sequences`` (the rows'
    ``pred`` folders scored on ``test``). Nothing is added without a baseline row or with
    fewer than two sequences (the bootstrap needs two)."""
    from jitgym.tracking.comparison import paired_bootstrap
    from jitgym.tracking.evaluation import evaluate

    if "baseline" not in rows or len(sequences) < 2:
        return
    test = Path(test)
    base = evaluate(test, Path(rows["baseline"]["pred"]), sequences)
    for name, row in rows.items():
        if name == "baseline":
            continue
        other = evaluate(test, Path(row["pred"]), sequences)
        comparison = paired_bootstrap(
            other, base, resamples=resamples, seed=seed, names=(name, "baseline")
        )
        row["vs_baseline"] = {
            m: {
                "difference": _finite(c.difference),
                "low": _finite(c.low),
                "high": _finite(c.high),
                "better": _finite(c.a_better),
            }
            for m in VERSUS_METRICS
            for c in [comparison.metric(m)]
        }


def _fmt_versus(row: dict[str, Any], metric: str) -> str:
    """``+0.86 (−0.21 … +1.90)``, the row's difference to the baseline with its interval."""
    versus = (row.get("vs_baseline") or {}).get(metric)
    if versus is None or versus["difference"] is None:
        return "n/a"
    low, high = versus["low"], versus["high"]
    interval = "" if low is None or high is None else f" ({low:+.2f} … {high:+.2f})"
    return f"{versus['difference']:+.2f}{interval}"


def _fmt(value: Any, digits: int = 2) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, int):
        return str(value)
    return f"{value:.{digits}f}"


def format_tables(summary: dict[str, Any]) -> str:
    """The marked markdown section (markers included) of a :func:`run_ablation` summary."""
    rows = summary["rows"]
    edge = next((r["high_shake_edge"] for r in rows.values() if r["high_shake_edge"]), None)
    measure = next((r["shake_measure"] for r in rows.values() if r["shake_measure"]), None)
    what = "rotation" if measure == "rotation_deg" else "displacement"
    unit = "°" if measure == "rotation_deg" else " px"
    high = (
        f"the high-shake bin is the top tercile of the frames' camera shake ({what} since the "
        f"previous frame > {edge:.2f}{unit})"
        if edge is not None
        else "no test sequence has shake.txt, so there is no high-shake bin"
    )
    detector = (
        f"from the stage-1 detector `{summary['init_detector']}`"
        if summary["init_detector"]
        else "from scratch (no stage-1 detector)"
    )
    n = len(summary["sequences"])
    versus = any(r.get("vs_baseline") for r in rows.values())
    lines = [
        MARK_START,
        "",
        f"Every row: {summary['steps']} stage-2 steps {detector}, trained on "
        f"`{summary['data_root']}/train`; scored on `{summary['test']}` "
        f"({n} sequence{'s' if n != 1 else ''}, {summary['frames']} frames) with TrackEval; "
        f"{high}. Run time: "
        + (
            f"the one stored in `{summary['runtime_from']}` for every row"
            if summary.get("runtime_from")
            else "each row's defaults"
        )
        + (
            " with " + ", ".join(f"`{k}` = {v!r}" for k, v in summary["runtime_changes"].items())
            if summary.get("runtime_changes")
            else ""
        )
        + (
            f", except the birth score, chosen per row from {summary['tune_births']} on the "
            f"first {summary['tune_sequences']} sequences of `{summary['tune_val']}` (column "
            "birth)"
            if summary.get("tune_val")
            else (
                " (birth {birth_score}, death {death_score}, output {output_score})".format(
                    **summary["runtime"]
                )
                if summary.get("runtime")
                else ""
            )
        )
        + f". Command: `{summary['command']}`",
        "",
    ]
    for title, table in TABLES:
        present = [(name, label) for name, label in table if name in rows]
        if not present:
            continue
        lines += [
            f"**{title}**",
            "",
            "| row | HOTA | MOTA | IDF1 | IDs | IDs/1k boxes high shake | recall | precision "
            "| birth |" + (" MOTA − baseline (95 %) | IDF1 − baseline (95 %) |" if versus else ""),
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
            + (" ---: | ---: |" if versus else ""),
        ]
        for name, label in present:
            r = rows[name]
            extra = ""
            if versus:
                extra = (
                    " — | — |"
                    if name == "baseline"
                    else f" {_fmt_versus(r, 'mota')} | {_fmt_versus(r, 'idf1')} |"
                )
            lines.append(
                f"| {label} | {_fmt(r['hota'])} | {_fmt(r['mota'])} | {_fmt(r['idf1'])} | "
                f"{_fmt(r['ids'])} | {_fmt(r['ids_per_1k_high_shake'])} | "
                f"{_fmt(r.get('recall'), 1)} | {_fmt(r.get('precision'), 1)} | "
                f"{_fmt(r.get('birth_score'), 2)} |" + extra
            )
        lines.append("")
    if versus:
        lines += [
            "The last two columns: each row's difference to the baseline with its 95 % interval "
            f"from a paired bootstrap over the {n} test sequences (`jitgym track compare`); "
            "they cover which sequences the split holds, not training noise.",
            "",
        ]
    lines.append(MARK_END)
    return "\n".join(lines)


def write_docs(path: Path, section: str) -> None:
    """Replace the marked section of ``path`` (markers included), or append it."""
    text = path.read_text() if path.is_file() else ""
    start, end = text.find(MARK_START), text.find(MARK_END)
    if start != -1 and end > start:
        text = text[:start] + section + text[end + len(MARK_END) :]
    else:
        text = text.rstrip("\n") + ("\n\n" if text.strip() else "") + section + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def _command(**kw: Any) -> str:
    parts = ["jitgym", "track", "ablation", "--data-root", kw["data_root"], "--test", kw["test"]]
    if kw["sequences"] is not None:
        seqs = kw["sequences"]
        parts += ["--sequences", seqs if isinstance(seqs, str) else ",".join(map(str, seqs))]
    parts += ["--steps", str(kw["steps"])]
    if kw["init_detector"]:
        parts += ["--init-detector", kw["init_detector"]]
    parts += ["--threads", str(kw["threads"]), "--workers", str(kw["workers"])]
    parts += ["--out", kw["out"]]
    if kw["rows"] is not None:
        parts += ["--rows", ",".join(kw["rows"])]
    if kw.get("runtime_from") is not None:
        parts += ["--runtime-from", str(kw["runtime_from"])]
    if kw.get("runtime_changes"):
        parts += ["--runtime", json.dumps(kw["runtime_changes"], separators=(", ", ": "))]
    if kw.get("tune_val") is not None:
        parts += ["--tune-val", str(kw["tune_val"])]
        parts += ["--tune-births", ",".join(f"{b:g}" for b in kw["tune_births"])]
        parts += ["--tune-sequences", str(kw["tune_sequences"])]
    return shlex.join(str(p) for p in parts)


def _row_runtime(
    runtime_from: str | Path | None, changes: dict[str, Any] | None
) -> dict[str, Any] | None:
    """The run time every row is scored with, as a header dict (None: each row's own); ValueError
    naming a field the run time lacks or a value it rejects."""
    from jitgym.tracking.model.config import (
        MotrRuleConfig,
        check_runtime_changes,
        replace_runtime,
    )

    if runtime_from is None and not changes:
        return None
    base = MotrRuleConfig()
    if runtime_from is not None:
        from jitgym.tracking.model.checkpoint import load_checkpoint

        base = load_checkpoint(runtime_from).config.runtime
    changes = dict(changes or {})
    try:
        check_runtime_changes(changes)
    except ValueError as error:
        raise ValueError(f"runtime changes: {error}") from None
    changes = {k: tuple(v) if isinstance(v, list) else v for k, v in changes.items()}
    return replace_runtime(base, **changes).to_dict()  # validated here


def run_ablation(
    *,
    data_root: str | Path = "data/jit",
    test: str | Path = "data/jit_high/test",
    sequences: str | list[str] | int | None = None,
    steps: int = 1500,
    init_detector: str | Path | None = None,
    threads: int = 1,
    workers: int = 2,
    out: str | Path = "runs/ablation",
    docs: str | Path | None = None,
    rows: list[str] | None = None,
    runtime_from: str | Path | None = None,
    runtime_changes: dict[str, Any] | None = None,
    tune_val: str | Path | None = None,
    tune_births: tuple[float, ...] = (0.5, 0.6, 0.7, 0.8),
    tune_sequences: int = 3,
    progress: bool = True,
) -> dict[str, Any]:
    """Train, track and score every requested row; write ``out/results.json`` and the tables
    (``out/tables.md``, and the marked section of ``docs`` when given).

    ``runtime_from``: a checkpoint whose run-time thresholds (birth / death / output scores,
    e.g. those ``jitgym track tune`` chose for a shipped tracker) every row is scored with, so
    rows differ only in training; None: each row's own defaults. ``runtime_changes``:
    fields of the run time's config changed on top of that (or of the defaults) for every
    row, e.g. the parts of a shipped run time that were fitted to one network (its learned
    revival score, its appearance matching, which the rows' networks have no head for).

    ``workers > 1`` runs rows in that many spawned processes (each with ``threads`` torch
    threads); ``workers == 1`` runs them here, showing each training's progress bar.
    Returns the summary that ``results.json`` holds.
    """
    if not (isinstance(steps, int) and steps >= 1):
        raise ValueError(f"steps must be an int >= 1, got {steps!r}")
    if threads < 1 or workers < 1:
        raise ValueError(f"threads and workers must be >= 1, got {threads}, {workers}")
    if tune_val is not None:
        if not Path(tune_val).is_dir():
            raise FileNotFoundError(f"--tune-val {tune_val}: no such folder")
        if not tune_births or not all(0.0 < b < 1.0 for b in tune_births):
            raise ValueError(f"tune_births must be scores in (0, 1), got {tune_births!r}")
        if not (isinstance(tune_sequences, int) and tune_sequences >= 1):
            raise ValueError(f"tune_sequences must be an int >= 1, got {tune_sequences!r}")
    _check_tables()
    names = resolve_rows(rows)
    test = Path(test)
    seq_names = select_sequences(test, sequences)
    if init_detector is not None and not Path(init_detector).is_file():
        raise FileNotFoundError(f"--init-detector {init_detector}: no such file")
    runtime = _row_runtime(runtime_from, runtime_changes)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    command = _command(
        data_root=str(data_root),
        test=str(test),
        sequences=sequences,
        steps=steps,
        init_detector=None if init_detector is None else str(init_detector),
        threads=threads,
        workers=workers,
        out=str(out),
        rows=rows,
        runtime_from=runtime_from,
        runtime_changes=runtime_changes,
        tune_val=tune_val,
        tune_births=tune_births,
        tune_sequences=tune_sequences,
    )
    workers = min(workers, len(names))
    jobs = [
        {
            "name": name,
            "steps": steps,
            "threads": threads,
            "data_root": str(data_root),
            "init_detector": None if init_detector is None else str(init_detector),
            "test": str(test),
            "sequences": seq_names,
            "out": str(out),
            "runtime": runtime,
            "tune_val": None if tune_val is None else str(tune_val),
            "tune_births": list(tune_births),
            "tune_sequences": tune_sequences,
            "progress": progress and workers == 1,
        }
        for name in names
    ]
    done: dict[str, dict[str, Any]] = {}
    t0 = time.perf_counter()
    bar = tqdm(total=len(jobs), desc="ablation rows", unit="row", disable=not progress)
    if workers == 1:
        for job in jobs:
            bar.set_postfix(row=job["name"])
            done[job["name"]] = run_row(job)
            bar.update()
    else:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            futures = {pool.submit(run_row, job): job["name"] for job in jobs}
            for future in as_completed(futures):
                done[futures[future]] = future.result()
                bar.set_postfix(done=futures[future])
                bar.update()
    bar.close()
    compare_with_baseline(done, test, seq_names)
    summary = {
        "steps": steps,
        "data_root": str(data_root),
        "test": str(test),
        "sequences": seq_names,
        "frames": next(iter(done.values()))["frames"],
        "init_detector": None if init_detector is None else str(init_detector),
        "threads": threads,
        "workers": workers,
        "command": command,
        "runtime": runtime,
        "runtime_from": None if runtime_from is None else str(runtime_from),
        "runtime_changes": runtime_changes or None,
        "tune_val": None if tune_val is None else str(tune_val),
        "tune_births": None if tune_val is None else list(tune_births),
        "tune_sequences": None if tune_val is None else tune_sequences,
        "wall_s": round(time.perf_counter() - t0, 1),
        "tables": {
            "table1": [[n, label] for n, label in TABLE1 if n in done],
            "table2": [[n, label] for n, label in TABLE2 if n in done],
        },
        "rows": {name: done[name] for name in names},
        "results": str(out / "results.json"),
        "tables_md": str(out / "tables.md"),
        "docs": None if docs is None else str(docs),
    }
    (out / "results.json").write_text(json.dumps(summary, indent=2))
    tables = format_tables(summary)
    (out / "tables.md").write_text(tables + "\n")
    if docs is not None:
        write_docs(Path(docs), tables)
    return summary


def add_ablation_command(subparsers: argparse._SubParsersAction) -> None:
    """Register ``track ablation``."""
    p = subparsers.add_parser(
        "ablation",
        help="the paper's ablation tables (components, denoising) at one short budget",
        description=(
            "Train every ablation row (baseline, +MIDT, +SQR, +MAR; baseline, +DTS, +MIDT; the "
            "shared rows once) for the same number of stage-2 steps, run it on the test split, "
            "score it with TrackEval and write OUT/results.json and the markdown tables "
            "(OUT/tables.md; --docs FILE also puts them between the ablation markers of FILE)"
        ),
    )
    p.add_argument("--data-root", default="data/jit", help="folder holding the train split")
    p.add_argument("--test", default="data/jit_high/test", help="held-out split to score on")
    p.add_argument(
        "--sequences", default=None, help="a count (first N) or comma-separated names to score"
    )
    p.add_argument("--steps", type=int, default=1500, help="stage-2 steps per row")
    p.add_argument("--init-detector", default=None, help="shared stage-1 detector.pt")
    p.add_argument("--threads", type=int, default=1, help="torch threads per training")
    p.add_argument("--workers", type=int, default=2, help="rows trained in parallel processes")
    p.add_argument("--out", default="runs/ablation", help="run folder (one subfolder per row)")
    p.add_argument(
        "--docs",
        default=None,
        help="also write the tables into this markdown file, between its ablation markers "
        "(e.g. docs/paper.md); default: only OUT/tables.md",
    )
    p.add_argument(
        "--rows", default=None, help="comma-separated subset of rows (names or table labels)"
    )
    p.add_argument(
        "--runtime-from",
        default=None,
        help="score every row with this checkpoint's run-time thresholds (e.g. a tuned one)",
    )
    p.add_argument(
        "--runtime",
        metavar="JSON",
        default=None,
        help="JSON object of run-time config fields changed for every row (after --runtime-from), "
        'e.g. \'{"revive_weights": [], "match_appearance": 0}\'',
    )
    p.add_argument(
        "--tune-val",
        default=None,
        help="validation split on which each row's birth score is chosen before scoring",
    )
    p.add_argument(
        "--tune-births",
        default="0.5,0.6,0.7,0.8",
        help="comma-separated birth scores tried per row with --tune-val",
    )
    p.add_argument(
        "--tune-sequences", type=int, default=3, help="validation sequences used per row"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--json", action="store_true", help="one JSON object on the last line")
    p.set_defaults(func=_run_ablation_command)


def _run_ablation_command(args: argparse.Namespace) -> int:
    rows = None if args.rows is None else [r.strip() for r in args.rows.split(",") if r.strip()]
    try:
        births = tuple(float(b) for b in args.tune_births.split(",") if b.strip())
    except ValueError:
        print(
            f"jitgym track ablation: error: --tune-births {args.tune_births!r}: "
            "expected comma-separated numbers such as 0.5,0.6,0.7",
            file=sys.stderr,
        )
        return 2
    try:
        changes = None
        if args.runtime is not None:
            from jitgym.tracking.train_commands import _json_object

            changes = _json_object("--runtime", args.runtime)
        summary = run_ablation(
            data_root=args.data_root,
            test=args.test,
            sequences=args.sequences,
            steps=args.steps,
            init_detector=args.init_detector,
            threads=args.threads,
            workers=args.workers,
            out=args.out,
            docs=args.docs,
            rows=rows,
            runtime_from=args.runtime_from,
            runtime_changes=changes,
            tune_val=args.tune_val,
            tune_births=births,
            tune_sequences=args.tune_sequences,
            progress=not args.no_progress,
        )
    except (FileNotFoundError, ValueError) as error:
        print(f"jitgym track ablation: error: {error}", file=sys.stderr)
        return 2
    print(format_tables(summary))
    written = [summary["results"], summary["tables_md"]] + (
        [summary["docs"]] if summary["docs"] else []
    )
    print("wrote " + ", ".join(written))
    if args.json:
        print(json.dumps(summary))
    return 0
