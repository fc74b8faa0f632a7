"""Choose a trained tracker's run-time thresholds on a validation split.

A run time's thresholds (:class:`~jitgym.tracking.model.config.MotrRuleConfig`,
:class:`~jitgym.tracking.model.config.DetectionRuleConfig`) are inference settings (MOTR picks
them by hand per dataset). Here they are chosen by a small grid search on a *validation* split
(the synthetic generator's ``val`` split, its own seeds), by MOTA + IDF1, and stored in the
checkpoint's config; the test split is never looked at.

``jitgym track tune --checkpoint runs/track/jittrack/last.pt --val data/jit_high/val`` writes
``<checkpoint>.tuned.pt`` (or ``--out``) with the best runtime and prints the grid.
"""

from __future__ import annotations

import dataclasses
import itertools
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path

from jitgym.tracking.data.motchallenge import find_motchallenge_sequences
from jitgym.tracking.evaluation import evaluate
from jitgym.tracking.model.config import RuntimeConfig, check_runtime_changes
from jitgym.tracking.model.runtime import JitTrackTracker
from jitgym.tracking.shipped import frames_from_sequence, run_tracker

DEFAULT_GRIDS: dict[str, dict[str, tuple[float | int, ...]]] = {
    "motr": {
        "birth_score": (0.5, 0.6, 0.7),
        "death_score": (0.4, 0.5),
        "output_score": (0.5, 0.6, 0.7),
    },
    "detections": {
        "birth_score": (0.5, 0.6, 0.7),
        "miss_tolerance": (1, 2),
        "report_score": (0.3, 0.4),
        "seen_weight": (0.0, 0.5),
    },
}
"""Values tried per field of each rule (the rest stay as in the checkpoint); combinations with
death > birth are skipped."""


def runtime_grid(
    base: RuntimeConfig, grid: dict[str, Sequence[float | int | bool]] | None = None
) -> list[RuntimeConfig]:
    """Every valid combination of ``grid`` (default: ``base``'s rule's :data:`DEFAULT_GRIDS`)
    over ``base``; ValueError naming a field ``base``'s rule lacks."""
    grid = DEFAULT_GRIDS[base.rule] if grid is None else grid
    check_runtime_changes(dict(grid), base.rule)
    out = []
    keys = list(grid)
    for values in itertools.product(*(grid[k] for k in keys)):
        change = dict(zip(keys, values, strict=True))
        birth = change.get("birth_score", base.birth_score)
        if change.get("death_score", getattr(base, "death_score", 0.0)) > birth:
            continue
        out.append(dataclasses.replace(base, **change))
    return out


def score_runtime(
    tracker: JitTrackTracker, runtime: RuntimeConfig, sequence_dirs: Iterable[Path], gt_root: Path
) -> dict[str, float]:
    """MOTA, IDF1, HOTA and IDs of ``tracker`` under ``runtime`` on the given sequences."""
    tracker.runtime = runtime
    dirs = list(sequence_dirs)
    with tempfile.TemporaryDirectory() as tmp:
        for seq_dir in dirs:
            run_tracker(tracker, frames_from_sequence(seq_dir), Path(tmp) / f"{seq_dir.name}.txt")
        res = evaluate(gt_root, Path(tmp), [d.name for d in dirs]).combined
    return {"mota": res.mota, "idf1": res.idf1, "hota": res.hota, "id_switches": res.id_switches}


def tune_runtime(
    tracker: JitTrackTracker,
    val_root: str | Path,
    grid: dict[str, Sequence[float]] | None = None,
    max_sequences: int | None = None,
    first: int = 0,
) -> tuple[RuntimeConfig, list[dict]]:
    """Grid-search the runtime on ``max_sequences`` sequences of ``val_root`` from the
    ``first`` (0-based, in name order); returns the best (by MOTA + IDF1) and all rows."""
    val_root = Path(val_root)
    found = find_motchallenge_sequences(val_root)
    if not isinstance(first, int) or not 0 <= first < len(found):
        raise ValueError(
            f"first={first!r} must be an int in [0, {len(found) - 1}] ({val_root} holds "
            f"{len(found)} sequences)"
        )
    end = None if max_sequences is None else first + max_sequences
    dirs = found[first:end]
    rows = []
    best: tuple[float, RuntimeConfig] | None = None
    for runtime in runtime_grid(tracker.runtime, grid):
        scores = score_runtime(tracker, runtime, dirs, val_root)
        keys = grid or DEFAULT_GRIDS[runtime.rule]
        rows.append({**{k: getattr(runtime, k) for k in keys}, **scores})
        key = scores["mota"] + scores["idf1"]
        if best is None or key > best[0]:
            best = (key, runtime)
    if best is None:
        raise ValueError(f"the grid {grid} holds no valid runtime (death_score > birth_score?)")
    tracker.runtime = best[1]
    return best[1], rows


def tune_checkpoint(
    checkpoint: str | Path,
    val_root: str | Path,
    out: str | Path | None = None,
    max_sequences: int | None = 3,
    threads: int = 2,
    grid: dict[str, Sequence[float]] | None = None,
    first: int = 0,
) -> tuple[Path, RuntimeConfig, list[dict]]:
    """Tune ``checkpoint``'s runtime on ``val_root`` and save a copy with it (default
    ``<checkpoint stem>.tuned.pt``); the tuning grid goes into the copy's meta."""
    import torch

    from jitgym.tracking.model.checkpoint import load_checkpoint, save_checkpoint

    torch.set_num_threads(threads)
    checkpoint = Path(checkpoint)
    loaded = load_checkpoint(checkpoint)
    tracker = JitTrackTracker(loaded.model)
    best, rows = tune_runtime(tracker, val_root, grid, max_sequences, first)
    model = loaded.model
    model.config = model.config.replace(runtime=best)
    target = Path(out) if out is not None else checkpoint.with_suffix(".tuned.pt")
    meta = {
        **loaded.meta,
        "runtime_tuning": {
            "val": str(val_root),
            "first": first,
            "sequences": max_sequences,
            "grid": rows,
        },
    }
    save_checkpoint(target, model, meta=meta)
    return target, best, rows
