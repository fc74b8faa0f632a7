"""Shipped tracker checkpoints and running a tracker over a sequence or a video.

``load_tracker(name)`` returns a fresh tracker (``reset()``, ``update(rgb) -> list[Track]``,
:mod:`jitgym.tracking.model.runtime`) from ``jitgym/assets/trackers/<name>.pt`` under the run
time the file stores; ``load_tracker(name, rule="motr")`` the same weights under MOTR's own
track-query rule. Each checkpoint has a model card ``<name>.md`` beside it.
"""

from __future__ import annotations

from collections.abc import Iterator
from importlib import resources
from pathlib import Path

import cv2
import numpy as np

SHIPPED_TRACKERS = ("jittrack", "motr-baseline")
TRACKER_RULES = ("shipped", "motr")
"""Run times :func:`load_tracker` can put a checkpoint under: the one the file stores, or
MOTR's track-query rule (:class:`~jitgym.tracking.model.config.MotrRuleConfig` with its
defaults, the rule training evaluates with)."""


def shipped_checkpoint(name: str) -> Path:
    """Path of the shipped checkpoint ``name``; raises if the name or the file is unknown."""
    if name not in SHIPPED_TRACKERS:
        raise ValueError(f"unknown tracker {name!r}; shipped: {list(SHIPPED_TRACKERS)}")
    path = Path(str(resources.files("jitgym").joinpath("assets", "trackers", f"{name}.pt")))
    if not path.exists():
        raise FileNotFoundError(
            f"no shipped checkpoint for {name!r} at {path}; train one with "
            f"`jitgym track train --preset {name}` and copy runs/track/{name}/last.pt there"
        )
    return path


def tracker_path(name_or_path: str) -> Path:
    """The checkpoint a shipped name (jittrack, motr-baseline) or a path names."""
    return (
        shipped_checkpoint(name_or_path) if name_or_path in SHIPPED_TRACKERS else Path(name_or_path)
    )


def load_tracker(
    name_or_path: str, threads: int | None = 2, backend: str = "auto", rule: str = "shipped"
):
    """A fresh tracker from a shipped name (jittrack, motr-baseline) or a checkpoint path,
    under the run time the file stores (``rule="shipped"``) or MOTR's track-query rule
    (``rule="motr"``: :class:`~jitgym.tracking.model.runtime.MotrRuleTracker`, no run-time
    add-ons).

    Process-wide settings made here: torch's intra-op threads (``threads``, one fewer with
    the onnx backend, see :func:`~jitgym.tracking.model.runtime.torch_threads_beside_onnx`;
    None leaves them) and glibc's heap thresholds
    (:func:`~jitgym.tracking.model.allocator.keep_freed_memory`, off with
    ``JITGYM_MALLOC_TUNING=0``), which take about a fifth off a tracker step.
    backend: ``auto`` (ONNX Runtime when installed, as it is with the package), ``onnx`` or
    ``torch``; see :class:`~jitgym.tracking.model.runtime.JitTrackTracker`.
    """
    import torch

    from jitgym.tracking.model.allocator import keep_freed_memory
    from jitgym.tracking.model.onnx_network import resolve_backend
    from jitgym.tracking.model.runtime import JitTrackTracker, torch_threads_beside_onnx

    if rule not in TRACKER_RULES:
        raise ValueError(f"unknown tracker rule {rule!r}; accepted: {list(TRACKER_RULES)}")
    keep_freed_memory()
    backend = resolve_backend(backend)
    if threads is not None:
        # With the graphs on ONNX Runtime torch runs only the small rest of a step, beside
        # the camera-motion thread: one thread fewer for it too.
        torch.set_num_threads(torch_threads_beside_onnx(threads) if backend == "onnx" else threads)
    path = tracker_path(name_or_path)
    runtime = None
    if rule == "motr":
        from jitgym.tracking.model.config import MotrRuleConfig

        runtime = MotrRuleConfig()
    return JitTrackTracker.from_checkpoint(path, runtime, backend=backend, threads=threads)


def frames_from_sequence(seq_dir: Path) -> Iterator[np.ndarray]:
    """RGB uint8 frames of a MOTChallenge sequence folder, in order. ``gt/gt.txt`` is not
    needed (plain footage has none): ``seqinfo.ini`` and the images are.

    Raises:
        FileNotFoundError: the folder, its ``seqinfo.ini`` or an image is missing.
        ValueError: a malformed ``seqinfo.ini``, or an image that does not decode (named).
    """
    from jitgym.tracking.data.motchallenge import read_motchallenge_sequence

    seq = read_motchallenge_sequence(seq_dir, classes=None, require_gt=False)
    for t in seq.frames:
        path = seq.image_path(t)
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"frame {t} of {seq_dir} does not decode as an image: {path}")
        yield bgr[:, :, ::-1].copy()


def frames_from_video(path: Path) -> Iterator[np.ndarray]:
    """RGB uint8 frames of a video file, in order.

    Raises:
        FileNotFoundError: ``path`` is not a file.
        ValueError: OpenCV cannot open it as a video (empty, corrupt or an unknown format),
            or it yields no frame.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"video not found: {path}")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise ValueError(f"cannot open video {path}: empty, corrupt or not a video format")
    try:
        n = 0
        while True:
            ok, bgr = cap.read()
            if not ok:
                break
            n += 1
            yield bgr[:, :, ::-1].copy()
        if n == 0:
            raise ValueError(f"no frame could be decoded from video {path} (empty or corrupt)")
    finally:
        cap.release()


def run_tracker(
    tracker, frames, out_txt: Path, video_path: Path | None = None, fps: float = 10.0
) -> int:
    """Track ``frames`` (iterable of RGB uint8), write MOT result rows to ``out_txt`` and, if
    given, an annotated MP4. Returns the number of frames.

    Both files are written under temporary names and renamed into place once every frame is
    tracked (:func:`jitgym.outputs.atomic_file`): an error in a frame (e.g. one that does not
    decode) leaves neither a partial MP4 nor a partial result file.

    Raises:
        ValueError: ``frames`` is empty (or an error the frames raise).
    """
    from jitgym.outputs import atomic_file, write_text_atomic
    from jitgym.viz import VideoWriter

    tracker.reset()
    rows: list[str] = []
    if video_path is None:
        n = _track_frames(tracker, frames, rows, None)
    else:
        with atomic_file(video_path) as tmp, VideoWriter(tmp, fps) as video:
            n = _track_frames(tracker, frames, rows, video)
    write_text_atomic(out_txt, "".join(r + "\n" for r in rows))
    return n


def _track_frames(tracker, frames, rows: list[str], video) -> int:
    """Track every frame into ``rows`` (and draw it into ``video``); the number of frames."""
    from jitgym.viz import draw_box, upscale

    n = 0
    for n, rgb in enumerate(frames, start=1):
        tracks = tracker.update(rgb)
        for tr in tracks:
            x, y, w, h = (float(v) for v in tr.box_xywh_px)
            rows.append(f"{n},{tr.id},{x:.2f},{y:.2f},{w:.2f},{h:.2f},{tr.score:.4f},-1,-1,-1")
        if video is not None:
            scale = 2 if rgb.shape[1] < 640 else 1
            frame = upscale(rgb, scale)
            for tr in tracks:
                hue = (tr.id * 47) % 180
                color = cv2.cvtColor(np.uint8([[[hue, 200, 255]]]), cv2.COLOR_HSV2RGB)[0, 0]
                draw_box(
                    frame, tr.box_xywh_px, tuple(int(c) for c in color), str(tr.id), scale=scale
                )
            video.write(frame)
    if n == 0:
        raise ValueError("no frames to track")
    return n
