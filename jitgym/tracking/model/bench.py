"""Inference speed of the tracker runtime (``jitgym bench tracker`` calls this).

Times :meth:`JitTrackTracker.update` end to end (uint8 frame in, tracks out: preprocessing,
encoder, decoder, QIM, bookkeeping) on synthetic frames of moving rectangles, after a warm-up,
with a fixed number of live track queries so the decoder sees a realistic query count even with
untrained weights.
"""

from __future__ import annotations

import dataclasses
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .allocator import keep_freed_memory
from .config import TrackerConfig, jittrack
from .model import JitTrackModel
from .onnx_network import resolve_backend
from .runtime import JitTrackTracker, Tracklet, torch_threads_beside_onnx


def synthetic_frames(
    n_frames: int, width: int, height: int, num_objects: int, rng: np.random.Generator
) -> list[np.ndarray]:
    """uint8 (H, W, 3) frames of coloured rectangles drifting over a gray background."""
    pos = rng.uniform([0.1 * width, 0.1 * height], [0.8 * width, 0.7 * height], (num_objects, 2))
    vel = rng.uniform(-3, 3, (num_objects, 2))
    size = rng.uniform([6, 12], [16, 36], (num_objects, 2))
    colour = rng.integers(0, 256, (num_objects, 3), dtype=np.uint8)
    frames = []
    for t in range(n_frames):
        img = np.full((height, width, 3), 128, dtype=np.uint8)
        for (x, y), (w, h), c in zip(pos + t * vel, size, colour, strict=True):
            x0, y0 = int(np.clip(x, 0, width - 1)), int(np.clip(y, 0, height - 1))
            img[y0 : y0 + int(h), x0 : x0 + int(w)] = c
        frames.append(img)
    return frames


def bench_tracker(
    config: TrackerConfig | None = None,
    n_frames: int = 30,
    threads: int = 2,
    *,
    warmup: int = 5,
    num_tracks: int = 8,
    checkpoint: str | Path | None = None,
    seed: int = 0,
    runs: int = 1,
    backend: str = "torch",
) -> dict[str, Any]:
    """Median / min / mean / p90 milliseconds per ``update`` at the model resolution.

    config: model to time with random weights (default :func:`jittrack`), ignored when
    ``checkpoint`` is given. threads: the tracker's CPU threads, set as
    :func:`~jitgym.tracking.shipped.load_tracker` sets them (torch's intra-op threads, one
    fewer with the onnx backend; restored after).
    num_tracks: live track queries injected before timing (kept alive for the whole run).
    runs: timed runs of ``n_frames`` in this process, each from a reset tracker with the same
    frames and newly drawn injected tracks; ``median_ms`` is then the median of the runs'
    medians (``run_medians_ms``), which is what the speed notes quote on a VM whose speed
    drifts, and min / mean / p90 are over all timed frames. backend: the network's runner
    (``torch``, ``onnx`` or ``auto``, see :class:`JitTrackTracker`; the ONNX graphs are
    exported before the timing). Returns a JSON-ready dict.
    """
    if n_frames < 1 or warmup < 0 or threads < 1 or num_tracks < 0 or runs < 1:
        raise ValueError(
            f"need n_frames ≥ 1, warmup ≥ 0, threads ≥ 1, num_tracks ≥ 0, runs ≥ 1; got "
            f"{n_frames}, {warmup}, {threads}, {num_tracks}, {runs}"
        )
    malloc_tuned = keep_freed_memory()  # as load_tracker does for every tracker in use
    backend = resolve_backend(backend)
    # Set as load_tracker sets them.
    torch_threads = torch_threads_beside_onnx(threads) if backend == "onnx" else threads
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(torch_threads)
    try:
        if checkpoint is not None:
            tracker = JitTrackTracker.from_checkpoint(checkpoint, backend=backend, threads=threads)
            model = tracker.model
        else:
            with torch.random.fork_rng(devices=[]):  # seeded init, global RNG left untouched
                torch.manual_seed(seed)
                model = JitTrackModel(config or jittrack())
            tracker = JitTrackTracker(model, backend=backend, threads=threads)
        cfg = model.config
        # Injected tracks must survive the run: no deaths; untrained models give no births.
        tracker.runtime = dataclasses.replace(tracker.runtime, miss_tolerance=10_000)
        rng = np.random.default_rng(seed)
        frames = synthetic_frames(
            warmup + n_frames, cfg.model.image_width, cfg.model.image_height, 4, rng
        )
        run_medians, times_ms = [], []
        for _ in range(runs):
            run_times = _timed_run(tracker, frames, warmup, num_tracks, rng)
            run_medians.append(statistics.median(run_times))
            times_ms += run_times
        ordered = sorted(times_ms)
        return {
            "median_ms": statistics.median(run_medians),
            "run_medians_ms": run_medians,
            "runs": runs,
            "min_ms": ordered[0],
            "mean_ms": statistics.fmean(times_ms),
            "p90_ms": ordered[min(len(ordered) - 1, int(0.9 * len(ordered)))],
            "frames": n_frames,
            "warmup": warmup,
            "threads": threads,
            "torch_threads": torch_threads,
            "backend": tracker.backend,
            "malloc_tuned": malloc_tuned,
            "image_wh": list(cfg.model.image_wh),
            "live_tracks_end": tracker.num_live_tracks,
            "parameters": sum(p.numel() for p in model.parameters()),
            "sqr": cfg.sqr,
            "mar": cfg.mar,
            "torch": torch.__version__,
        }
    finally:
        torch.set_num_threads(previous_threads)


def _timed_run(
    tracker: JitTrackTracker,
    frames: list[np.ndarray],
    warmup: int,
    num_tracks: int,
    rng: np.random.Generator,
) -> list[float]:
    """Milliseconds per ``update`` of the frames after the first ``warmup``, from a reset
    tracker holding ``num_tracks`` injected live tracks."""
    tracker.reset()
    if num_tracks:
        d = tracker.model.d_model
        content = torch.from_numpy(rng.standard_normal((num_tracks, d)).astype(np.float32))
        boxes = torch.from_numpy(
            rng.uniform([0.2, 0.2, 0.05, 0.1], [0.8, 0.8, 0.1, 0.2], (num_tracks, 4)).astype(
                np.float32
            )
        )
        tracker.tracklets = [
            Tracklet(
                k + 1,
                content[k],
                boxes[k],
                boxes[k].numpy(),
                boxes[k].numpy(),
                embedding=np.full(tracker.embedding_dim, np.nan),
            )
            for k in range(num_tracks)
        ]
        tracker._next_id = num_tracks + 1
    times_ms = []
    for i, frame in enumerate(frames):
        start = time.perf_counter()
        tracker.update(frame)
        if i >= warmup:
            times_ms.append((time.perf_counter() - start) * 1e3)
    return times_ms
