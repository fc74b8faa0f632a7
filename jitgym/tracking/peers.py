"""Tracking-by-detection peers: SORT, ByteTrack, OC-SORT and BoT-SORT from ``trackers``.

Every peer runs on the same per-frame detections and writes a MOTChallenge result file, so
all trackers (and JitTrack) are scored by the same :func:`jitgym.tracking.evaluation.evaluate`.
The trackers use the ``trackers`` package's default parameters, with the sequence's frame
rate; BoT-SORT runs with its camera-motion compensation (sparse optical flow on the frames),
so it needs the images, the other three ignore them.

The detections come from a detector with ``detect_sequence(sequence) -> {frame: detections}``
(:class:`Detector`): :class:`NoisyGroundTruthDetector` perturbs the ground truth with
documented, seeded noise; :class:`ModelDetector` runs a JitTrack / MOTR checkpoint as a pure
detector (every frame decoded alone, without track queries, then score threshold and NMS), so
the peers can be compared with end-to-end JitTrack on the same network's boxes.

Output layout of :func:`run_peers` (``out_dir``)::

    detections/<seq>.txt      the detections every tracker saw (frame,-1,x,y,w,h,conf,-1,-1,-1)
    <tracker>/<seq>.txt       tracker results (frame,id,x,y,w,h,conf,-1,-1,-1), ids from 1
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from numbers import Real
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
import supervision as sv
import trackers

from jitgym.tracking.data.motchallenge import write_mot_detections, write_mot_results
from jitgym.tracking.data.sequence import MotSequence
from jitgym.types import iou_cxcywh, xywh_to_cxcywh, xywh_to_xyxy

__all__ = [
    "PEER_TRACKERS",
    "Detector",
    "FrameDetections",
    "ModelDetector",
    "NoisyDetectorConfig",
    "NoisyGroundTruthDetector",
    "TrackResult",
    "make_tracker",
    "model_output_to_detections",
    "nms_xywh",
    "PEER_TUNE_GRID",
    "run_peers",
    "run_tracker",
    "tune_peers",
]

PEER_TRACKERS: Mapping[str, type] = {
    "sort": trackers.SORTTracker,
    "bytetrack": trackers.ByteTrackTracker,
    "ocsort": trackers.OCSORTTracker,
    "botsort": trackers.BoTSORTTracker,
}
"""Peer name (as on the command line) -> ``trackers`` class."""

_NEEDS_FRAMES = frozenset({"botsort"})


@dataclass(frozen=True, eq=False)
class FrameDetections:
    """Detections of one frame.

    Attributes:
        box_xywh: (N, 4) float32 ``xywh`` pixels (top-left x, y, width, height).
        confidence: (N,) float32 scores in [0, 1].
        is_false_positive: (N,) bool, True for detections not made from a ground-truth box
            (known only for the noisy ground-truth detector; all False otherwise).
    """

    box_xywh: np.ndarray
    confidence: np.ndarray
    is_false_positive: np.ndarray


class Detector(Protocol):
    """A detection source for :func:`run_peers`."""

    def detect_sequence(self, sequence: MotSequence) -> dict[int, FrameDetections]:
        """Detections of every frame ``1 .. length`` of ``sequence``."""
        ...


@dataclass(frozen=True)
class NoisyDetectorConfig:
    """Noise model of :class:`NoisyGroundTruthDetector`.

    Per ground-truth box (independently): it is missed with probability ``miss_rate``;
    otherwise its detection is the box with Gaussian noise, ``x += N(0, (σ w)²)``,
    ``y += N(0, (σ h)²)``, ``w *= exp(N(0, σ²))``, ``h *= exp(N(0, σ²))`` with
    ``σ = box_noise_std``, clipped to the image, and a confidence drawn uniformly from
    ``true_positive_confidence``. Per frame, ``Poisson(false_positives_per_frame)`` false
    positives are added, each the size of a random ground-truth box of the sequence (5 % of the
    image size if there is none) at a uniform position inside the image, with confidence from
    ``false_positive_confidence``. Detections smaller than 1 px after clipping are dropped.

    Attributes:
        miss_rate: Probability of missing a box, in [0, 1).
        false_positives_per_frame: Mean number of false positives per frame, ≥ 0.
        box_noise_std: σ of the box noise as a fraction of the box size, ≥ 0.
        true_positive_confidence: (low, high) uniform confidence range of real detections.
        false_positive_confidence: (low, high) uniform confidence range of false positives.
    """

    miss_rate: float = 0.1
    false_positives_per_frame: float = 0.5
    box_noise_std: float = 0.05
    true_positive_confidence: tuple[float, float] = (0.6, 1.0)
    false_positive_confidence: tuple[float, float] = (0.1, 0.7)

    def __post_init__(self) -> None:
        if not 0.0 <= self.miss_rate < 1.0:
            raise ValueError(f"miss_rate must be in [0, 1), got {self.miss_rate}")
        if self.false_positives_per_frame < 0:
            raise ValueError(
                f"false_positives_per_frame must be ≥ 0, got {self.false_positives_per_frame}"
            )
        if self.box_noise_std < 0:
            raise ValueError(f"box_noise_std must be ≥ 0, got {self.box_noise_std}")
        for name in ("true_positive_confidence", "false_positive_confidence"):
            low, high = getattr(self, name)
            if not 0.0 <= low <= high <= 1.0:
                raise ValueError(f"{name} must satisfy 0 ≤ low ≤ high ≤ 1, got {(low, high)}")


class NoisyGroundTruthDetector:
    """Detections made from ground truth with seeded noise (see :class:`NoisyDetectorConfig`).

    Each sequence gets its own generator seeded from ``(seed, crc32(sequence name))``, so a
    sequence's detections do not depend on which other sequences are detected or in what order.

    Args:
        config: The noise model.
        seed: Base seed.
    """

    def __init__(self, config: NoisyDetectorConfig | None = None, seed: int = 0) -> None:
        if seed < 0:
            raise ValueError(f"seed must be ≥ 0 (numpy SeedSequence entropy), got {seed}")
        self.config = NoisyDetectorConfig() if config is None else config
        self.seed = seed

    def detect_sequence(self, sequence: MotSequence) -> dict[int, FrameDetections]:
        """Detections of every frame ``1 .. length`` of ``sequence``."""
        c = self.config
        rng = np.random.default_rng([self.seed, zlib.crc32(sequence.name.encode("utf-8"))])
        sizes = np.concatenate([sequence.boxes[t][:, 2:4] for t in sequence.frames]).reshape(-1, 2)
        if sizes.shape[0] == 0:
            sizes = np.array([[0.05 * sequence.width, 0.05 * sequence.height]], np.float32)
        out: dict[int, FrameDetections] = {}
        for t in sequence.frames:
            gt = sequence.boxes[t].astype(np.float64)
            detected = gt[rng.random(gt.shape[0]) >= c.miss_rate]
            sigma = c.box_noise_std
            noisy = detected.copy()
            noisy[:, 0] += rng.normal(0.0, 1.0, len(noisy)) * sigma * detected[:, 2]
            noisy[:, 1] += rng.normal(0.0, 1.0, len(noisy)) * sigma * detected[:, 3]
            noisy[:, 2] *= np.exp(rng.normal(0.0, sigma, len(noisy)))
            noisy[:, 3] *= np.exp(rng.normal(0.0, sigma, len(noisy)))
            tp_conf = rng.uniform(*c.true_positive_confidence, len(noisy))

            n_fp = int(rng.poisson(c.false_positives_per_frame))
            fp_size = sizes[rng.integers(0, sizes.shape[0], n_fp)].astype(np.float64)
            fp_size = np.minimum(fp_size, [sequence.width, sequence.height])
            fp_xy = rng.uniform(0.0, 1.0, (n_fp, 2)) * ([sequence.width, sequence.height] - fp_size)
            fp = np.concatenate([fp_xy, fp_size], axis=1).reshape(-1, 4)
            fp_conf = rng.uniform(*c.false_positive_confidence, n_fp)

            boxes = _clip_xywh(np.concatenate([noisy, fp]), sequence.width, sequence.height)
            confidence = np.concatenate([tp_conf, fp_conf])
            is_fp = np.concatenate([np.zeros(len(noisy), bool), np.ones(n_fp, bool)])
            keep = (boxes[:, 2] >= 1.0) & (boxes[:, 3] >= 1.0)
            out[t] = FrameDetections(
                box_xywh=boxes[keep].astype(np.float32),
                confidence=confidence[keep].astype(np.float32),
                is_false_positive=is_fp[keep],
            )
        return out


def _clip_xywh(box_xywh: np.ndarray, width: int, height: int) -> np.ndarray:
    """(N, 4) ``xywh`` boxes clipped to the image ``[0, width] x [0, height]`` pixels."""
    xyxy = xywh_to_xyxy(box_xywh)
    xyxy[:, [0, 2]] = np.clip(xyxy[:, [0, 2]], 0.0, width)
    xyxy[:, [1, 3]] = np.clip(xyxy[:, [1, 3]], 0.0, height)
    return np.concatenate([xyxy[:, :2], xyxy[:, 2:] - xyxy[:, :2]], axis=1)


def nms_xywh(box_xywh: np.ndarray, confidence: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Greedy class-agnostic non-maximum suppression.

    Boxes are visited by descending confidence (ties: lower index first); a box is kept unless
    it overlaps an already kept box by IoU > ``iou_threshold``.

    Args:
        box_xywh: (N, 4) ``xywh`` boxes (any common unit).
        confidence: (N,) scores.
        iou_threshold: Suppression IoU (1 or more keeps everything).

    Returns:
        (K,) int64 indices of the kept boxes, best score first.
    """
    boxes = xywh_to_cxcywh(np.asarray(box_xywh, dtype=np.float64).reshape(-1, 4))
    order = np.argsort(-np.asarray(confidence, dtype=np.float64), kind="stable")
    keep: list[int] = []
    while order.size:
        best, rest = order[0], order[1:]
        keep.append(int(best))
        iou = iou_cxcywh(boxes[best : best + 1], boxes[rest])[0]
        order = rest[iou <= iou_threshold]
    return np.array(keep, dtype=np.int64)


def model_output_to_detections(
    scores: np.ndarray,
    boxes_cxcywh: np.ndarray,
    width: int,
    height: int,
    min_score: float,
    nms_iou: float,
) -> FrameDetections:
    """One frame's detections from the decoder's query scores and boxes.

    Queries with ``score ≥ min_score`` are kept; their boxes (normalised cx, cy, w, h of the
    model input) become ``xywh`` pixels of a ``width`` x ``height`` image, clipped to it; boxes
    under 1 px wide or high after clipping are dropped; then :func:`nms_xywh` at ``nms_iou``.
    The result is sorted by descending confidence.

    Args:
        scores: (Q,) query scores in [0, 1] (sigmoid of the class logits).
        boxes_cxcywh: (Q, 4) normalised boxes.
        width: Image width in pixels.
        height: Image height in pixels.
        min_score: Lowest kept score.
        nms_iou: NMS suppression IoU.
    """
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    boxes = np.asarray(boxes_cxcywh, dtype=np.float64).reshape(-1, 4)
    selected = scores >= min_score
    scores, boxes = scores[selected], boxes[selected]
    scale = np.array([width, height, width, height], dtype=np.float64)
    xywh = np.concatenate([boxes[:, :2] - 0.5 * boxes[:, 2:], boxes[:, 2:]], axis=1) * scale
    xywh = _clip_xywh(xywh, width, height)
    big = (xywh[:, 2] >= 1.0) & (xywh[:, 3] >= 1.0)
    xywh = xywh[big].astype(np.float32)
    confidence = scores[big].astype(np.float32)
    keep = nms_xywh(xywh, confidence, nms_iou)
    return FrameDetections(
        box_xywh=xywh[keep].reshape(-1, 4),
        confidence=confidence[keep],
        is_false_positive=np.zeros(len(keep), dtype=bool),
    )


def _check_unit_interval(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, Real) or not 0.0 <= float(value) <= 1.0:
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}")
    return float(value)


class ModelDetector:
    """Detections of a JitTrack / MOTR checkpoint used as a pure detector.

    Every frame ``t`` of a sequence is decoded alone: its image is read (BGR → RGB), resized to
    the model input (``config.model.image_wh``, ``cv2.INTER_AREA``, as the training clips are)
    and scaled to [0, 1]; the model encodes it and decodes the detection queries only (no track
    queries, so nothing is carried from frame to frame). :func:`model_output_to_detections`
    then keeps the queries scoring ``≥ min_score``, converts their boxes to ``xywh`` pixels of
    the sequence's image size (``sequence.width`` x ``sequence.height``), clips them, drops
    boxes under 1 px and applies class-agnostic NMS at ``nms_iou``. ``is_false_positive`` is
    all False (unknown).

    The default ``min_score`` of 0.1 is low on purpose: ByteTrack associates the detections
    below its high threshold in a second stage, and the other peers apply their own thresholds.

    Args:
        checkpoint: A shipped tracker name (``jittrack``, ``motr-baseline``; see
            :func:`jitgym.tracking.shipped.shipped_checkpoint`) or a checkpoint path.
        min_score: Lowest kept query score, in [0, 1].
        nms_iou: A box overlapping a better-scoring kept box by IoU > ``nms_iou`` is removed;
            in [0, 1] (1 disables NMS).
        threads: torch CPU threads, set process-wide with ``torch.set_num_threads``; an int
            ≥ 1, or None to leave torch's setting.

    Raises:
        ValueError: an argument out of range, an unknown shipped name, or a checkpoint that
            cannot be used (:class:`~jitgym.tracking.model.checkpoint.CheckpointError`).
        FileNotFoundError: a shipped name whose checkpoint file is missing.
    """

    def __init__(
        self,
        checkpoint: str | Path,
        min_score: float = 0.1,
        nms_iou: float = 0.7,
        threads: int | None = 2,
    ) -> None:
        import torch

        from jitgym.tracking.model.checkpoint import load_checkpoint
        from jitgym.tracking.shipped import SHIPPED_TRACKERS, shipped_checkpoint

        self.min_score = _check_unit_interval("min_score", min_score)
        self.nms_iou = _check_unit_interval("nms_iou", nms_iou)
        if threads is not None and (
            isinstance(threads, bool) or not isinstance(threads, int) or threads < 1
        ):
            raise ValueError(f"threads must be an int ≥ 1 or None, got {threads!r}")
        if threads is not None:
            torch.set_num_threads(threads)
        if isinstance(checkpoint, str) and checkpoint in SHIPPED_TRACKERS:
            self.checkpoint = shipped_checkpoint(checkpoint)
        else:
            self.checkpoint = Path(checkpoint)
        self.model = load_checkpoint(self.checkpoint, map_location="cpu").model.eval()

    def detect_sequence(self, sequence: MotSequence) -> dict[int, FrameDetections]:
        """Detections of every frame ``1 .. length`` of ``sequence`` (which needs its images).

        Raises:
            ValueError: the sequence was read without images.
            FileNotFoundError: an image that cannot be read.
        """
        import torch

        wh = self.model.config.model.image_wh
        out: dict[int, FrameDetections] = {}
        for t in sequence.frames:
            path = sequence.image_path(t)
            bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if bgr is None:
                raise FileNotFoundError(f"cannot read image {path} (frame {t} of {sequence.name})")
            rgb = cv2.cvtColor(cv2.resize(bgr, wh, interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB)
            image = torch.from_numpy(rgb).permute(2, 0, 1)[None].float().div_(255.0)
            with torch.inference_mode():
                enc = self.model.encode(image)
                decoded = self.model.decode_frame(enc, 0, None)
                scores = decoded.logits[-1].sigmoid().float().cpu().numpy()
                boxes = decoded.boxes[-1].float().cpu().numpy()
            out[t] = model_output_to_detections(
                scores, boxes, sequence.width, sequence.height, self.min_score, self.nms_iou
            )
        return out


def make_tracker(name: str, frame_rate: float, **overrides: Any) -> Any:
    """A fresh ``trackers`` tracker with the package defaults.

    Args:
        name: One of :data:`PEER_TRACKERS` (``sort``, ``bytetrack``, ``ocsort``, ``botsort``).
        frame_rate: Sequence frame rate in frames per second (scales the lost-track buffer).
        **overrides: Constructor arguments to change, e.g. ``lost_track_buffer=60``.
    """
    if name not in PEER_TRACKERS:
        raise ValueError(f"unknown tracker {name!r}; choose from {', '.join(PEER_TRACKERS)}")
    return PEER_TRACKERS[name](frame_rate=frame_rate, **overrides)


@dataclass(frozen=True, eq=False)
class TrackResult:
    """One tracker's output on one sequence, one row per tracked box.

    Attributes:
        frame: (K,) int64 1-based frames.
        track_id: (K,) int64 identities ≥ 1 (the ``trackers`` id + 1).
        box_xywh: (K, 4) float32 ``xywh`` pixels (the associated detection's box).
        confidence: (K,) float32 detection scores.
    """

    frame: np.ndarray
    track_id: np.ndarray
    box_xywh: np.ndarray
    confidence: np.ndarray

    def write(self, path: Path) -> None:
        """Write the rows as a MOTChallenge result file (``write_mot_results``)."""
        write_mot_results(path, self.frame, self.track_id, self.box_xywh, self.confidence)


def run_tracker(
    name: str,
    sequence: MotSequence,
    detections: Mapping[int, FrameDetections],
    **overrides: Any,
) -> TrackResult:
    """Run one peer over a sequence.

    Detections the tracker leaves unconfirmed (``tracker_id == -1``) are not reported.

    Args:
        name: Peer name (see :data:`PEER_TRACKERS`).
        sequence: The sequence; BoT-SORT reads its images for camera-motion compensation.
        detections: Frame -> detections, for every frame ``1 .. length`` (missing = none).
        **overrides: Tracker constructor arguments (see :func:`make_tracker`).

    Raises:
        ValueError: unknown tracker, or BoT-SORT on a sequence without images.
    """
    tracker = make_tracker(name, sequence.frame_rate, **overrides)
    if name in _NEEDS_FRAMES and not sequence.has_images:
        raise ValueError(
            f"{name} uses camera-motion compensation and needs frames, but sequence "
            f"{sequence.name} was read without images"
        )
    frames: list[np.ndarray] = []
    ids: list[np.ndarray] = []
    boxes: list[np.ndarray] = []
    scores: list[np.ndarray] = []
    empty = FrameDetections(
        np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros(0, bool)
    )
    for t in sequence.frames:
        found = detections.get(t, empty)
        sv_detections = sv.Detections(
            xyxy=xywh_to_xyxy(found.box_xywh.astype(np.float64)).reshape(-1, 4),
            confidence=found.confidence.astype(np.float64),
            class_id=np.zeros(len(found.confidence), dtype=int),
        )
        if name in _NEEDS_FRAMES:
            image = cv2.imread(str(sequence.image_path(t)), cv2.IMREAD_COLOR)
            if image is None:
                raise FileNotFoundError(f"cannot read image {sequence.image_path(t)}")
            tracked = tracker.update(sv_detections, frame=image)
        else:
            tracked = tracker.update(sv_detections)
        if len(tracked) == 0:
            continue
        confirmed = np.asarray(tracked.tracker_id) >= 0
        xyxy = np.asarray(tracked.xyxy, dtype=np.float64)[confirmed]
        frames.append(np.full(int(confirmed.sum()), t, dtype=np.int64))
        ids.append(np.asarray(tracked.tracker_id, dtype=np.int64)[confirmed] + 1)
        boxes.append(np.concatenate([xyxy[:, :2], xyxy[:, 2:] - xyxy[:, :2]], axis=1))
        confidence = tracked.confidence
        scores.append(
            np.ones(int(confirmed.sum()))
            if confidence is None
            else np.asarray(confidence, dtype=np.float64)[confirmed]
        )
    if not frames:
        return TrackResult(
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
            np.zeros((0, 4), np.float32),
            np.zeros(0, np.float32),
        )
    return TrackResult(
        frame=np.concatenate(frames),
        track_id=np.concatenate(ids),
        box_xywh=np.concatenate(boxes).astype(np.float32),
        confidence=np.concatenate(scores).astype(np.float32),
    )


PEER_TUNE_GRID: Mapping[str, Mapping[str, tuple[Any, ...]]] = {
    "sort": {"track_activation_threshold": (0.25, 0.5, 0.6), "minimum_consecutive_frames": (1, 3)},
    "bytetrack": {
        "track_activation_threshold": (0.5, 0.6, 0.7),
        "high_conf_det_threshold": (0.5, 0.6),
        "minimum_consecutive_frames": (1, 2),
    },
    "ocsort": {"high_conf_det_threshold": (0.5, 0.6), "minimum_consecutive_frames": (1, 3)},
    "botsort": {
        "track_activation_threshold": (0.5, 0.6, 0.7),
        "high_conf_det_threshold": (0.5, 0.6),
        "minimum_consecutive_frames": (1, 2),
    },
}
"""Thresholds tried per peer by :func:`tune_peers` (every combination; the package default of
each is among them), as JitTrack's run time is tuned by ``jitgym track tune``."""


def tune_peers(
    sequences: Sequence[MotSequence],
    gt_root: Path,
    tracker_names: Sequence[str],
    detector: Detector,
    grid: Mapping[str, Mapping[str, Sequence[Any]]] | None = None,
) -> dict[str, tuple[dict[str, Any], list[dict[str, Any]]]]:
    """Choose each peer's thresholds on validation sequences by MOTA + IDF1.

    Args:
        sequences: Validation sequences (their ground truth lies under ``gt_root``).
        gt_root: The validation split folder.
        tracker_names: Peers to tune, each in :data:`PEER_TRACKERS`.
        detector: The detection source the peers will run on (detections made once).
        grid: Peer -> constructor argument -> values (default :data:`PEER_TUNE_GRID`).

    Returns:
        Peer -> (best overrides, one row per combination with its MOTA, IDF1, HOTA, IDs).
    """
    import itertools
    import tempfile

    from jitgym.tracking.evaluation import evaluate

    grid = PEER_TUNE_GRID if grid is None else grid
    unknown = [n for n in tracker_names if n not in PEER_TRACKERS or n not in grid]
    if unknown or not tracker_names:
        raise ValueError(
            f"cannot tune trackers {unknown or list(tracker_names)}; choose from {sorted(grid)}"
        )
    detections = {seq.name: detector.detect_sequence(seq) for seq in sequences}
    names = [seq.name for seq in sequences]
    out: dict[str, tuple[dict[str, Any], list[dict[str, Any]]]] = {}
    for name in tracker_names:
        keys = list(grid[name])
        rows: list[dict[str, Any]] = []
        best: tuple[float, dict[str, Any]] | None = None
        for values in itertools.product(*(grid[name][k] for k in keys)):
            overrides = dict(zip(keys, values, strict=True))
            with tempfile.TemporaryDirectory() as tmp:
                for seq in sequences:
                    result = run_tracker(name, seq, detections[seq.name], **overrides)
                    result.write(Path(tmp) / f"{seq.name}.txt")
                res = evaluate(gt_root, Path(tmp), names).combined
            rows.append(
                {**overrides, "mota": res.mota, "idf1": res.idf1, "hota": res.hota,
                 "id_switches": res.id_switches}
            )  # fmt: skip
            if best is None or res.mota + res.idf1 > best[0]:
                best = (res.mota + res.idf1, overrides)
        assert best is not None  # every grid entry has at least one combination
        out[name] = (best[1], rows)
    return out


def run_peers(
    sequences: Sequence[MotSequence],
    out_dir: Path,
    tracker_names: Sequence[str],
    detector: Detector,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
) -> dict[str, Path]:
    """Detect every sequence once, run every named peer on the detections, write MOT files.

    Args:
        sequences: Sequences to track (with images when ``botsort`` is among the peers).
        out_dir: Output folder (layout in the module docstring).
        tracker_names: Peer names, each in :data:`PEER_TRACKERS`.
        detector: The detection source (:class:`NoisyGroundTruthDetector`,
            :class:`ModelDetector`, or anything with ``detect_sequence``).
        overrides: Peer -> constructor arguments (e.g. the thresholds :func:`tune_peers`
            chose); peers not named run with the package defaults.

    Returns:
        Tracker name -> its result folder (``out_dir / name``), ready for ``evaluate``.
    """
    unknown = [n for n in tracker_names if n not in PEER_TRACKERS]
    if unknown or not tracker_names:
        raise ValueError(
            f"unknown or no trackers {unknown or list(tracker_names)}; choose from "
            f"{', '.join(PEER_TRACKERS)}"
        )
    out_dir = Path(out_dir)
    result_dirs = {name: out_dir / name for name in tracker_names}
    for sequence in sequences:
        detections = detector.detect_sequence(sequence)
        det_frames = [np.full(len(d.confidence), t) for t, d in sorted(detections.items())]
        write_mot_detections(
            out_dir / "detections" / f"{sequence.name}.txt",
            np.concatenate(det_frames) if det_frames else np.zeros(0, np.int64),
            np.concatenate([d.box_xywh for _, d in sorted(detections.items())]).reshape(-1, 4),
            np.concatenate([d.confidence for _, d in sorted(detections.items())]),
        )
        for name in tracker_names:
            result = run_tracker(name, sequence, detections, **(overrides or {}).get(name, {}))
            result.write(result_dirs[name] / f"{sequence.name}.txt")
    return result_dirs
