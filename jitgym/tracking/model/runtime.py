"""Frame-by-frame trackers over the frozen network: ``reset()``, ``update(rgb) -> list[Track]``.

Two run times, one class each, over one :class:`~.frozen_network.FrozenNetwork`:

* :class:`MotrRuleTracker` (:class:`~.config.MotrRuleConfig`): MOTR's published rule. Track
  queries report their own boxes and scores; births and deaths by score and miss tolerance as
  in MOTR's ``RuntimeTrackerBase``; nothing else.
* :class:`DetectionRuleTracker` (:class:`~.config.DetectionRuleConfig`): the rule the shipped
  checkpoints use. The track-free pass's detections are reported under the ids of the tracks
  they match (two matching rounds, ByteTrack-style), with camera-motion compensation, image
  velocities, appearance embeddings and a lost-track memory whose ids a small network revives.

:class:`JitTrackTracker` (the base) builds the one a run time names: ``JitTrackTracker(model)``
is the tracker of ``model.config.runtime``. Tracker state is a list of :class:`Tracklet`
objects, one per live track (and one per remembered lost track). Ids come from a counter owned
by the instance (1, 2, 3, …; never reused, restarted by ``reset``).

An :attr:`JitTrackTracker.observer` (a callable) receives a :class:`FrameEvent` after every
frame: the frame's detections, its reported tracks and the revival pairs it decided between.
Observing changes nothing the tracker computes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from jitgym.types import Track, iou_cxcywh

from .association import (
    association_scores,
    box_speed,
    embedding_distance,
    moved_boxes,
    revival_features,
    select_features,
)
from .camera_motion import warp_boxes
from .config import (
    REVIVAL_FEATURE_CATALOGUE,
    DetectionRuleConfig,
    MotrRuleConfig,
    RuntimeConfig,
)
from .frozen_network import FrozenNetwork
from .model import FrameOutput, JitTrackModel, TrackQueries


@dataclass(eq=False)
class Tracklet:
    """One track's state between frames (normalised cxcywh boxes).

    content (d,) and reference (4,): its track query for the next frame; box: its box this
    frame (the matched detection's, or the track query's own); seen_box: its last box without
    a miss (what the lost-track memory keeps; moved with the camera motion); misses:
    consecutive missed frames; velocity (2,): image velocity of its centre per frame;
    seen_frame: the frame of ``seen_box``; embedding (E,): running appearance embedding (NaN:
    none yet); colours (6,): running mean colours of its upper / lower part (NaN: unknown);
    lost_age: frames since it died (remembered lost tracks only).
    """

    id: int
    content: torch.Tensor
    reference: torch.Tensor
    box: np.ndarray
    seen_box: np.ndarray
    misses: int = 0
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(2, np.float64))
    seen_frame: int = 0
    embedding: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float64))
    colours: np.ndarray = field(default_factory=lambda: np.full(6, np.nan, np.float32))
    lost_age: int = 0


@dataclass(frozen=True)
class RevivalPairs:
    """The (birth, remembered lost track) pairs of one frame: ``born`` (N, 4) boxes,
    ``lost_ids`` (M,) and ``features`` (N, M, F) in :data:`~.config.REVIVAL_FEATURE_CATALOGUE`
    order."""

    born: np.ndarray
    lost_ids: list[int]
    features: np.ndarray


@dataclass(frozen=True)
class FrameEvent:
    """What an :attr:`JitTrackTracker.observer` receives after a frame.

    frame: its number since the reset (1-based); scores (Q,) and boxes (Q, 4, normalised
    cxcywh) of its detections (the track-free pass's; the MOTR rule's detection queries);
    tracks: what ``update`` returned; revival: the revival pairs decided between (None: no
    birth met a remembered lost track)."""

    frame: int
    scores: np.ndarray
    boxes: np.ndarray
    tracks: list[Track]
    revival: RevivalPairs | None = None


_PART_ROWS = ((0.2, 0.5), (0.55, 0.9))
"""Rows of the upper (shirt) and lower (trousers) part of a person box, as shares of its
height from the top (:func:`box_colours`)."""


def colour_sums(rgb: np.ndarray) -> np.ndarray:
    """Integral image (H + 1, W + 1, 3) of uint8 ``rgb``: entry (y, x) is the sum of the
    pixels above and left of it (int32 is exact up to 8.4 M pixels)."""
    return cv2.integral(np.ascontiguousarray(rgb))


def box_colours(rgb: np.ndarray, boxes: np.ndarray, sums: np.ndarray | None = None) -> np.ndarray:
    """Mean colour (N, 6) in [0, 1] of the upper (shirt) and lower (trousers) part of each
    person box: rows 20–50 % and 55–90 % of the box height, the middle half of its width.

    rgb: uint8 (H, W, 3); boxes: (N, 4) normalised cxcywh. A part that falls outside the
    image reads as NaN. ``sums``: :func:`colour_sums` of ``rgb`` when several calls read one
    frame. The pixel sums are exact integers, so the means are those of the pixels (to the
    last bit of ``patch.mean``); the part edges are computed in the boxes' precision.
    """
    height, width = rgb.shape[:2]
    b = np.reshape(boxes, (-1, 4))
    if not np.issubdtype(b.dtype, np.floating):
        b = b.astype(np.float64)
    out = np.full((len(b), 6), np.nan, dtype=np.float32)
    if len(b) == 0:
        return out
    if sums is None:
        sums = colour_sums(rgb)
    cx, cy, w, h = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    x0 = np.floor((cx - 0.25 * w) * width).astype(np.int64)
    x1 = np.maximum(np.ceil((cx + 0.25 * w) * width).astype(np.int64), x0 + 1)
    xa, xb = np.clip(x0, 0, width), np.clip(x1, 0, width)
    top = cy - 0.5 * h
    for part, (a, e) in enumerate(_PART_ROWS):
        y0 = np.floor((top + a * h) * height).astype(np.int64)
        y1 = np.maximum(np.ceil((top + e * h) * height).astype(np.int64), y0 + 1)
        ya, yb = np.clip(y0, 0, height), np.clip(y1, 0, height)
        ok = (yb > ya) & (xb > xa)
        if not ok.any():
            continue
        ya, yb, xa_k, xb_k = ya[ok], yb[ok], xa[ok], xb[ok]
        total = sums[yb, xb_k].astype(np.int64) - sums[ya, xb_k] - sums[yb, xa_k] + sums[ya, xa_k]
        count = ((yb - ya) * (xb_k - xa_k)).astype(np.float64)
        out[ok, 3 * part : 3 * part + 3] = total / count[:, None] / 255.0
    return out


def colour_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Largest per-part RGB distance (N, M) of :func:`box_colours` rows; unknown parts count
    as equal (a box cut by the image edge neither confirms nor rules out a person)."""
    diff = a[:, None, :] - b[None, :, :]  # (N, M, 6)
    parts = np.sqrt(np.nansum(diff.reshape(len(a), len(b), 2, 3) ** 2, axis=-1))
    return parts.max(-1) if parts.size else np.zeros((len(a), len(b)))


def _scores_boxes(out: FrameOutput) -> tuple[np.ndarray, np.ndarray]:
    """Last-layer scores (Q,) and normalised cxcywh boxes (Q, 4) of a frame output."""
    return out.logits[-1].sigmoid().float().cpu().numpy(), out.boxes[-1].float().cpu().numpy()


def _suppress(order: np.ndarray, boxes: np.ndarray, max_iou: float) -> np.ndarray:
    """Greedy NMS: of the indices ``order`` (best first) into ``boxes`` (N, 4 cxcywh), those
    not overlapping an earlier kept one by IoU > ``max_iou``."""
    order = np.asarray(order, dtype=np.int64)
    if order.size == 0:
        return order
    over = iou_cxcywh(boxes[order], boxes[order]) > max_iou  # symmetric, to the bit
    suppressed = np.zeros(len(order), dtype=bool)
    kept: list[int] = []
    for i in range(len(order)):
        if not suppressed[i]:
            kept.append(i)
            suppressed |= over[i]
    return order[kept]


def _match_iou(
    a: np.ndarray,
    b: np.ndarray,
    min_iou: float,
    a_seen: np.ndarray | None = None,
    w: float = 0.0,
    distance: np.ndarray | None = None,
    appearance_weight: float = 0.0,
    gate: float = 2.0,
) -> list[tuple[int, int]]:
    """One-to-one pairs (i, j) of boxes a (M, 4) and b (N, 4) maximising IoU (Hungarian),
    those with IoU ≥ ``min_iou``. With ``a_seen`` (M, 4) and weight ``w`` the IoU is the blend
    ``(1 - w) IoU(a, b) + w IoU(a_seen, b)``.

    With appearance ``distance`` (M, N; NaN: unknown) the assignment maximises the blend
    minus ``appearance_weight`` × distance over the admissible pairs only (blend ≥
    ``min_iou`` and distance ≤ ``gate`` where known)."""
    if len(a) == 0 or len(b) == 0:
        return []
    overlap = iou_cxcywh(a.reshape(-1, 4), b.reshape(-1, 4))
    if a_seen is not None and w > 0:
        overlap = (1.0 - w) * overlap + w * iou_cxcywh(a_seen.reshape(-1, 4), b.reshape(-1, 4))
    if distance is None:  # assign on IoU, then keep the pairs above min_iou
        rows, cols = linear_sum_assignment(-overlap)
        pairs = zip(rows, cols, strict=True)
        return [(int(r), int(c)) for r, c in pairs if overlap[r, c] >= min_iou]
    known = ~np.isnan(distance)
    ok = (overlap >= min_iou) & ~(known & (distance > gate))
    cost = np.where(ok, appearance_weight * np.where(known, distance, 0.0) - overlap, 1e6)
    rows, cols = linear_sum_assignment(cost)
    return [(int(r), int(c)) for r, c in zip(rows, cols, strict=True) if ok[r, c]]


def _overlaps(box: np.ndarray, others: np.ndarray, max_iou: float) -> bool:
    """Whether ``box`` (4,) overlaps any of ``others`` (K, 4) by IoU > ``max_iou``."""
    return len(others) > 0 and iou_cxcywh(box[None], others).max() > max_iou


def _pairwise_iou(boxes: np.ndarray) -> np.ndarray:
    """IoU (Q, Q) of normalised cxcywh boxes (Q, 4)."""
    return iou_cxcywh(boxes, boxes)


def _rows(tracklets: list[Tracklet], name: str, width: int, dtype: type) -> np.ndarray:
    """Attribute ``name`` of ``tracklets`` stacked (K, width)."""
    if not tracklets:
        return np.zeros((0, width), dtype=dtype)
    return np.stack([getattr(t, name) for t in tracklets])


def torch_threads_beside_onnx(threads: int) -> int:
    """Torch's intra-op threads for a tracker on ``threads`` CPU threads with the onnx
    backend: one fewer (at least one). Torch then runs only the small rest of a step, and the
    camera-motion thread runs beside the encoder graph."""
    if threads < 1:
        raise ValueError(f"threads={threads} must be ≥ 1")
    return max(1, threads - 1)


class JitTrackTracker:
    """Runs a frozen :class:`JitTrackModel` on a stream of RGB frames.

    model: the network (put in eval mode), or a :class:`~.frozen_network.FrozenNetwork`;
    runtime: the run time (default: the model config's ``runtime``). ``JitTrackTracker(...)``
    builds the class of the run time's rule (:class:`MotrRuleTracker` or
    :class:`DetectionRuleTracker`). backend, threads: how the network runs
    (:class:`~.frozen_network.FrozenNetwork`; ignored when ``model`` is one).
    """

    config_type: ClassVar[type[RuntimeConfig]] = RuntimeConfig

    def __new__(cls, model, runtime: RuntimeConfig | None = None, *args, **kwargs):
        if cls is JitTrackTracker:
            rc = runtime if runtime is not None else _model_of(model).config.runtime
            trackers = {t.config_type.rule: t for t in (MotrRuleTracker, DetectionRuleTracker)}
            if not isinstance(rc, RuntimeConfig) or rc.rule not in trackers:
                raise TypeError(
                    f"runtime must be a MotrRuleConfig or a DetectionRuleConfig, got "
                    f"{type(rc).__name__}"
                )
            cls = trackers[rc.rule]
        return super().__new__(cls)

    def __init__(
        self,
        model: JitTrackModel | FrozenNetwork,
        runtime: RuntimeConfig | None = None,
        backend: str = "torch",
        threads: int | None = None,
    ) -> None:
        if isinstance(model, FrozenNetwork):
            self.network = model
        else:
            self.network = FrozenNetwork(model, backend, threads)
        self._emb_dim = self.network.embedding_dim
        self.runtime = runtime if runtime is not None else self.model.config.runtime
        self.torch_threads = None
        self.observer: Callable[[FrameEvent], None] | None = None
        """Called with a :class:`FrameEvent` after every frame (None: nobody observes)."""
        self.reset()

    # ---- construction and settings ----------------------------------------------------------

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        runtime: RuntimeConfig | None = None,
        map_location: str | torch.device = "cpu",
        backend: str = "torch",
        threads: int | None = None,
    ) -> JitTrackTracker:
        """Tracker from a checkpoint written by :func:`~.checkpoint.save_checkpoint`
        (``backend``, ``threads``: as for the constructor)."""
        from .checkpoint import load_checkpoint

        model = load_checkpoint(path, map_location=map_location).model
        return cls(model, runtime, backend=backend, threads=threads)

    @property
    def model(self) -> JitTrackModel:
        return self.network.model

    @property
    def backend(self) -> str:
        """``torch`` or ``onnx``: how the network's passes run (:class:`FrozenNetwork`)."""
        return self.network.backend

    @property
    def overlap_camera_motion(self) -> bool:
        """Whether the camera motion is estimated beside the encoder (same outputs)."""
        return self.network.overlap_camera_motion

    @overlap_camera_motion.setter
    def overlap_camera_motion(self, value: bool) -> None:
        self.network.overlap_camera_motion = bool(value)

    @property
    def runtime(self) -> RuntimeConfig:
        """The run-time settings; assigning one of this class's config type takes effect from
        the next frame."""
        return self._runtime

    @runtime.setter
    def runtime(self, value: RuntimeConfig) -> None:
        if not isinstance(value, self.config_type):
            raise TypeError(
                f"runtime must be a {self.config_type.__name__}, got {type(value).__name__}"
            )
        self._check_runtime(value)
        self._runtime = value

    def _check_runtime(self, value: RuntimeConfig) -> None:
        """ValueError where ``value`` needs what this network lacks."""

    @property
    def torch_threads(self) -> int | None:
        """Torch's intra-op threads during :meth:`update`, set for the step and restored after
        it (the rest of the process keeps its own setting); None: the process's setting. The
        env's tracker backend sets one thread beside the ONNX Runtime graphs, as
        :func:`~jitgym.tracking.shipped.load_tracker` does process-wide for a tracker given
        its threads."""
        return self._torch_threads

    @torch_threads.setter
    def torch_threads(self, value: int | None) -> None:
        if value is not None and not (isinstance(value, int) and value >= 1):
            raise ValueError(f"torch_threads must be an int >= 1 or None, got {value!r}")
        self._torch_threads = value

    @property
    def embedding_dim(self) -> int:
        """Size of the appearance embeddings (0: the model has no appearance head)."""
        return self._emb_dim

    @property
    def reads_camera_motion(self) -> bool:
        """Whether :meth:`update` estimates the camera motion (the run time's
        ``camera_motion``; MOTR's rule never does)."""
        return False

    @property
    def num_live_tracks(self) -> int:
        """Tracks alive (reported or within their miss tolerance)."""
        return len(self.tracklets)

    # ---- state ----------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget all tracks and restart ids at 1 (call at the start of every sequence)."""
        self._next_id = 1
        self.tracklets: list[Tracklet] = []
        """The live tracks (MOTR's rule: best-scoring first; the detection rule: kept ones
        in their order, then births)."""
        self.frame_index = 0
        """Frames processed since the last reset."""
        self.network.reset()

    def _new_id(self) -> int:
        tid = self._next_id
        self._next_id += 1
        return tid

    def _queries(self) -> TrackQueries:
        """The live tracks' queries (M rows, in :attr:`tracklets` order)."""
        if not self.tracklets:
            return self.network.empty_queries()
        return TrackQueries(
            torch.stack([t.content for t in self.tracklets]),
            torch.stack([t.reference for t in self.tracklets]),
        )

    # ---- the step -------------------------------------------------------------------------

    def update(self, rgb: np.ndarray) -> list[Track]:
        """Track one frame.

        rgb: uint8 (H, W, 3) RGB, any size (resized to the model input). Returns the reported
        tracks with boxes in pixels of ``rgb`` (top-left x, y, width, height). Torch runs the
        step on :attr:`torch_threads` threads when that is set.
        """
        want, have = self.torch_threads, torch.get_num_threads()
        if want is None or want == have:
            return self._update(rgb)
        torch.set_num_threads(want)
        try:
            return self._update(rgb)
        finally:
            torch.set_num_threads(have)

    @torch.inference_mode()
    def _update(self, rgb: np.ndarray) -> list[Track]:
        tracks, event = self._step(rgb)
        if self.observer is not None:
            self.observer(event)
        return tracks

    def _step(self, rgb: np.ndarray) -> tuple[list[Track], FrameEvent]:
        raise NotImplementedError

    def _report(
        self,
        ids: list[int],
        scores: np.ndarray,
        boxes: np.ndarray,
        show: np.ndarray,
        width: int,
        height: int,
    ) -> list[Track]:
        """Tracks ``ids`` with normalised cxcywh ``boxes`` (N, 4) where ``show`` and the box in
        pixels of the input frame covers at least ``min_area_px``."""
        reported: list[Track] = []
        scale = np.array([width, height, width, height], dtype=np.float32)
        for tid, s, keep, (cx, cy, w, h) in zip(ids, scores, show, boxes, strict=True):
            xywh = np.array([cx - 0.5 * w, cy - 0.5 * h, w, h], dtype=np.float32) * scale
            if keep and xywh[2] * xywh[3] >= self.runtime.min_area_px:
                reported.append(Track(tid, xywh, float(s)))
        return reported

    def _births(
        self, det_scores: np.ndarray, det_boxes: np.ndarray, kept_boxes: np.ndarray
    ) -> list[int]:
        """Detection-query indices that start tracks: score ≥ ``birth_score``, best first, not
        overlapping a kept track or an earlier birth by IoU > ``birth_iou``, up to
        ``max_tracks`` live tracks."""
        rc = self.runtime
        candidates = np.flatnonzero(det_scores >= rc.birth_score)
        candidates = candidates[np.argsort(-det_scores[candidates], kind="stable")]
        born: list[int] = []
        taken = [kept_boxes.reshape(-1, 4)]
        for q in candidates:
            if len(kept_boxes) + len(born) >= rc.max_tracks:
                break
            occupied = np.concatenate(taken)
            if len(occupied) and iou_cxcywh(det_boxes[q : q + 1], occupied).max() > rc.birth_iou:
                continue  # an object already tracked (or born this frame)
            born.append(int(q))
            taken.append(det_boxes[q : q + 1])
        return born


class _PreEncoded:
    """A tracker's network during one :func:`update_batch` step: its frame's preprocessed
    image, encoding and camera-motion waiter given; everything else the network's."""

    def __init__(self, network: FrozenNetwork, rgb: np.ndarray, image, encoded, motion) -> None:
        self._network = network
        self._given = (rgb, image, encoded, motion)

    def __getattr__(self, name: str):
        return getattr(self._network, name)

    def preprocess(self, rgb: np.ndarray) -> torch.Tensor:
        return self._given[1] if rgb is self._given[0] else self._network.preprocess(rgb)

    def encode(self, image: torch.Tensor):
        if image is not self._given[1]:
            raise RuntimeError("update_batch: a tracker encoded another image than its frame's")
        return self._given[2]

    def start_camera_motion(self, rgb: np.ndarray) -> Callable[[], np.ndarray]:
        if rgb is not self._given[0] or self._given[3] is None:
            raise RuntimeError("update_batch: the camera motion was not started for this frame")
        return self._given[3]


def update_batch(
    trackers: Sequence[JitTrackTracker], frames: Sequence[np.ndarray]
) -> list[list[Track]]:
    """``[t.update(rgb) for t, rgb in zip(trackers, frames)]`` with the frames encoded in one
    network call (:meth:`~.frozen_network.FrozenNetwork.encode_batch` of the first tracker's
    network, so the trackers must hold the same weights; torch on its ``torch_threads``). Each
    tracker's camera motion starts before that call (on its own worker thread when it
    overlaps), the rest of each step is the tracker's own, in order. Batched float arithmetic
    may round differently from one-image encodings (the ONNX Runtime CPU graphs have given the
    same bits)."""
    if len(trackers) != len(frames):
        raise ValueError(f"{len(trackers)} trackers for {len(frames)} frames")
    if not trackers:
        return []
    first = trackers[0]
    want, have = first.torch_threads, torch.get_num_threads()
    if want is not None and want != have:
        torch.set_num_threads(want)
    try:
        with torch.inference_mode():
            images = [t.network.preprocess(rgb) for t, rgb in zip(trackers, frames, strict=True)]
            motions = [
                t.network.start_camera_motion(rgb) if t.reads_camera_motion else None
                for t, rgb in zip(trackers, frames, strict=True)
            ]
            encoded = first.network.encode_batch(torch.cat(images))
    finally:
        if want is not None and want != have:
            torch.set_num_threads(have)
    out = []
    for t, rgb, image, enc, motion in zip(trackers, frames, images, encoded, motions, strict=True):
        network = t.network
        t.network = _PreEncoded(network, rgb, image, enc, motion)
        try:
            out.append(t.update(rgb))
        finally:
            t.network = network
    return out


def _model_of(model: JitTrackModel | FrozenNetwork) -> JitTrackModel:
    return model.model if isinstance(model, FrozenNetwork) else model


class MotrRuleTracker(JitTrackTracker):
    """MOTR's published run time (:class:`~.config.MotrRuleConfig`): each frame is decoded
    once with the track queries; the track queries report their own boxes and scores.

    Step: (1) each live track's miss counter resets when its score ≥ ``birth_score`` and grows
    when it is < ``death_score``; (2) tracks at ``miss_tolerance`` misses die, and of two live
    tracks overlapping by IoU > ``duplicate_iou`` the lower-scoring one dies (the older stays
    on a tie); (3) detection queries with score ≥ ``birth_score`` not overlapping a kept track
    or an earlier birth by IoU > ``birth_iou`` are born with new ids; (4) every surviving
    query is carried to the next frame by QIM (reference box: its predicted box); the tracks
    whose score ≥ ``output_score`` are reported."""

    config_type: ClassVar[type[RuntimeConfig]] = MotrRuleConfig

    def _step(self, rgb: np.ndarray) -> tuple[list[Track], FrameEvent]:
        rc = self.runtime
        image = self.network.preprocess(rgb)
        height, width = rgb.shape[:2]
        out = self.network.decode(self.network.encode(image), self._queries())
        scores, boxes = _scores_boxes(out)
        n_det = out.num_det
        det_scores, det_boxes = scores[:n_det], boxes[:n_det]
        track_scores, track_boxes = scores[n_det:], boxes[n_det:]

        # Step 1: miss counters.
        for t, s in zip(self.tracklets, track_scores, strict=True):
            if s >= rc.birth_score:
                t.misses = 0
            elif s < rc.death_score:
                t.misses += 1
        # Step 2: deaths, then one track per object.
        survivors = [m for m, t in enumerate(self.tracklets) if t.misses < rc.miss_tolerance]
        survivors.sort(key=lambda m: (-track_scores[m], self.tracklets[m].id))
        iou = _pairwise_iou(track_boxes)
        kept: list[int] = []
        for m in survivors:
            if not kept or iou[m, kept].max() <= rc.duplicate_iou:
                kept.append(m)
        # Step 3: births.
        born = self._births(det_scores, det_boxes, track_boxes[kept])
        # Step 4: next frame's queries.
        queries = self.network.propagate(out, [n_det + m for m in kept], out, born)
        tracklets = [self.tracklets[m] for m in kept]
        tracklets += [
            Tracklet(self._new_id(), None, None, det_boxes[q], det_boxes[q], seen_frame=0)
            for q in born
        ]
        for k, (t, box) in enumerate(
            zip(tracklets, np.concatenate((track_boxes[kept], det_boxes[born])), strict=True)
        ):
            t.content, t.reference, t.box = queries.content[k], queries.boxes[k], box
        self.tracklets = tracklets
        self.frame_index += 1

        report_scores = np.concatenate((track_scores[kept], det_scores[born]))
        report_boxes = np.concatenate((track_boxes[kept], det_boxes[born])).reshape(-1, 4)
        show = report_scores >= rc.output_score
        ids = [t.id for t in tracklets]
        tracks = self._report(ids, report_scores, report_boxes, show, width, height)
        return tracks, FrameEvent(self.frame_index, det_scores, det_boxes, tracks)


class DetectionRuleTracker(JitTrackTracker):
    """The detection-reporting run time (:class:`~.config.DetectionRuleConfig`, the shipped
    checkpoints' rule): detections of the track-free pass reported under the ids of the track
    queries they match.

    Step: (0) move the references by the camera motion; decode the frame with the track queries
    and once without them; (1) match the confident detections to the live tracks, (2) the
    rest of the tracks to the weak detections; (3) unmatched tracks count a miss and die at
    ``miss_tolerance`` (into the lost-track memory); (4) unmatched confident detections are
    born, taking a remembered lost id back where the revival network scores the pair above
    ``revive_threshold``; (5) kept and born queries go to the next frame by QIM (a matched
    track's reference: its detection's box); matched tracks and births are reported with
    their detections' boxes and scores."""

    config_type: ClassVar[type[RuntimeConfig]] = DetectionRuleConfig

    def _check_runtime(self, value: DetectionRuleConfig) -> None:
        if self._emb_dim == 0 and value.reads_appearance:
            raise ValueError(
                f"match_appearance={value.match_appearance} / match_appearance_gate="
                f"{value.match_appearance_gate} need a model with an appearance head (this one "
                "has none: fit one with `jitgym track fit-appearance`); off: 0 / 2"
            )

    def reset(self) -> None:
        super().reset()
        self.lost: list[Tracklet] = []
        """Remembered lost tracks (``revive_frames``), in the order they died."""
        self._report_size: dict[int, tuple[float, float, int]] = {}
        """Per reported id: its smoothed log width, log height and the frame they were last
        updated (``report_size_momentum``)."""
        self._aspect = 1.0  # width / height of the frames (normalised boxes → pixel distances)
        self._rgb = np.zeros((1, 1, 3), dtype=np.uint8)
        self._rgb_sums: np.ndarray | None = None

    @property
    def reads_camera_motion(self) -> bool:
        return bool(self.runtime.camera_motion)

    @property
    def _revives(self) -> bool:
        return bool(self.runtime.revive_weights)

    @property
    def _reads_colour(self) -> bool:
        """Whether track colours are kept (the revival network or an observer reads them)."""
        return self._revives or self.observer is not None

    @property
    def _reads_embedding(self) -> bool:
        """Whether appearance embeddings are computed (the model has a head and the matching,
        the revival network or an observer reads them)."""
        rc = self.runtime
        return self._emb_dim > 0 and (
            rc.reads_appearance
            or (self._revives and "embedding_distance" in rc.revive_feature_names)
            or self.observer is not None
        )

    def _box_colours(self, boxes: np.ndarray) -> np.ndarray:
        """:func:`box_colours` of ``boxes`` in the frame being tracked."""
        if self._rgb_sums is None:
            self._rgb_sums = colour_sums(self._rgb)
        return box_colours(self._rgb, boxes, self._rgb_sums)

    def _step(self, rgb: np.ndarray) -> tuple[list[Track], FrameEvent]:
        rc = self.runtime
        net = self.network
        image = net.preprocess(rgb)  # validates rgb
        height, width = rgb.shape[:2]
        self._aspect = width / height
        self._rgb, self._rgb_sums = rgb, None  # the frame the colour cues read
        # Step 0: camera motion (beside the encoder), memory ages, both decodings.
        motion = net.start_camera_motion(rgb) if rc.camera_motion else None
        enc = net.encode(image)
        if motion is not None:
            self._compensate_camera_motion(motion(), width, height)
        self._age_lost_tracks()
        out, src = net.decode_checked(enc, self._queries(), rc.shared_detections)
        n_det = out.num_det
        track_boxes = _scores_boxes(out)[1][n_det:]
        det_scores, det_boxes = (a[:n_det] for a in _scores_boxes(src))
        tracks = self.tracklets

        # Steps 1 and 2: confident detections, then weak ones, to the live tracks.
        order = np.argsort(-det_scores, kind="stable")
        s = det_scores[order]
        high = _suppress(order[s >= rc.birth_score], det_boxes, rc.duplicate_iou)
        low = _suppress(order[(s >= rc.confirm_score) & (s < rc.birth_score)], det_boxes,
                        rc.duplicate_iou)  # fmt: skip
        det_embedding = self._embed_detections(src, det_boxes, np.concatenate((high, low)))
        track_embedding = _rows(tracks, "embedding", self._emb_dim, np.float64)
        match: dict[int, int] = {}  # live-track index → detection index
        for pool in (high, low):
            free = [m for m in range(len(tracks)) if m not in match]
            distance = None
            if rc.reads_appearance:
                distance = embedding_distance(track_embedding[free], det_embedding[pool])
            pairs = _match_iou(
                track_boxes[free],
                det_boxes[pool],
                rc.confirm_iou,
                self._seen_now(free),
                rc.seen_weight,
                distance,
                rc.match_appearance,
                rc.match_appearance_gate,
            )
            for r, c in pairs:
                match[free[r]] = int(pool[c])

        # Step 3: misses and deaths.
        taken = np.array([det_boxes[match[m]] for m in sorted(match)]).reshape(-1, 4)
        kept = []
        for m, t in enumerate(tracks):
            t.misses = 0 if m in match else t.misses + 1
            if t.misses < rc.miss_tolerance:
                kept.append(m)
        alive = set(kept)
        self._remember_lost([t for m, t in enumerate(tracks) if m not in alive])

        # Step 4: births, some under revived ids.
        used = set(match.values())
        born = [
            q for q in high if q not in used and not _overlaps(det_boxes[q], taken, rc.birth_iou)
        ]
        born = born[: max(rc.max_tracks - len(kept), 0)]
        born_embedding = det_embedding[born].reshape(len(born), self._emb_dim)
        born_ids, revived, revival = self._birth_ids(det_boxes[born], born_embedding)

        # Step 5: next frame's tracks.
        seen = [det_boxes[match[m]] if m in match else tracks[m].seen_box for m in kept]
        seen_boxes = np.concatenate((np.reshape(seen, (-1, 4)), det_boxes[born].reshape(-1, 4)))
        unseen = np.full((1, self._emb_dim), np.nan)
        observed = np.concatenate(
            [det_embedding[[match[m]]] if m in match else unseen for m in kept] + [born_embedding]
        )
        queries = net.propagate(out, [n_det + m for m in kept], src, born)
        for k, m in enumerate(kept):
            if m in match:
                queries.boxes[k] = torch.as_tensor(det_boxes[match[m]], dtype=queries.boxes.dtype)
        self._advance(kept, born, born_ids, revived, queries, seen_boxes, observed, det_boxes,
                      track_boxes, match)  # fmt: skip

        ids = [t.id for t in self.tracklets]
        shown = np.array([match.get(m, -1) for m in kept] + born, dtype=np.int64)
        d = np.maximum(shown, 0)  # unmatched live tracks are not reported
        report_scores, report_boxes = det_scores[d], det_boxes[d]
        show = (shown >= 0) & (report_scores >= rc.report_score)
        if rc.report_size_momentum > 0:
            self._smooth_sizes(ids, report_boxes, show)
        reported = self._report(ids, report_scores, report_boxes, show, width, height)
        event = FrameEvent(self.frame_index, det_scores, det_boxes, reported, revival)
        return reported, event

    def _advance(
        self,
        kept: list[int],
        born: list[int],
        born_ids: list[int],
        revived: list[Tracklet | None],
        queries: TrackQueries,
        seen_boxes: np.ndarray,
        observed: np.ndarray,
        det_boxes: np.ndarray,
        track_boxes: np.ndarray,
        match: dict[int, int],
    ) -> None:
        """Next frame's :attr:`tracklets`: the ``kept`` live ones, then the ``born`` ones
        (ids ``born_ids``; ``revived``: the lost track each takes back, or None), with their
        queries, seen boxes (K, 4) and the embeddings ``observed`` this frame (K, E; NaN:
        none) folded into their running means."""
        old = [self.tracklets[m] for m in kept]
        frame = self.frame_index + 1
        n_kept = len(old)
        misses = np.array([t.misses for t in old] + [0] * len(born), dtype=np.int64)
        fresh = np.flatnonzero(misses == 0)

        # Colours: a running mean (½ old + ½ new) refreshed where a track had no miss.
        colours = np.concatenate(
            (_rows(old, "colours", 6, np.float32), np.full((len(born), 6), np.nan, np.float32))
        )
        if self._reads_colour:
            new = self._box_colours(seen_boxes[fresh])
            was = colours[fresh]
            colours[fresh] = np.where(
                np.isnan(was), new, np.where(np.isnan(new), was, 0.5 * (was + new))
            )
        # Velocities: a kept track with no miss moves its velocity by velocity_gain towards its
        # box's displacement per frame since its last box; a birth starts at rest (a revived
        # track with its lost velocity).
        velocity = np.concatenate((
            _rows(old, "velocity", 2, np.float64),
            np.array([np.zeros(2) if r is None else r.velocity for r in revived]).reshape(-1, 2),
        ))  # fmt: skip
        seen_frame = np.array([t.seen_frame for t in old] + [frame] * len(born), dtype=np.int64)
        fresh_kept = fresh[fresh < n_kept]
        if fresh_kept.size:
            gain = self.runtime.velocity_gain
            if gain > 0:
                before = _rows(old, "seen_box", 4, np.float32)[fresh_kept, :2]
                gap = np.maximum(frame - seen_frame[fresh_kept], 1)[:, None]
                step = (seen_boxes[fresh_kept, :2] - before) / gap
                velocity[fresh_kept] += gain * (step - velocity[fresh_kept])
            seen_frame[fresh_kept] = frame
        # Embeddings: normalize(m · old + (1 − m) · observed); a revived track starts from its
        # lost one's.
        previous = np.concatenate((
            _rows(old, "embedding", self._emb_dim, np.float64),
            np.array([r.embedding if r is not None else np.full(self._emb_dim, np.nan)
                      for r in revived]).reshape(len(revived), self._emb_dim),
        ))  # fmt: skip
        embedding = previous
        if self._emb_dim:
            m = self.runtime.embedding_momentum
            with np.errstate(invalid="ignore", divide="ignore"):
                blend = m * previous + (1.0 - m) * observed
                blend /= np.linalg.norm(blend, axis=1, keepdims=True)
            embedding = np.where(
                np.isnan(previous), observed, np.where(np.isnan(observed), previous, blend)
            )

        boxes = [det_boxes[match[m]] if m in match else track_boxes[m] for m in kept]
        tracklets = old + [
            Tracklet(tid, None, None, det_boxes[q], det_boxes[q])
            for tid, q in zip(born_ids, born, strict=True)
        ]
        boxes += [det_boxes[q] for q in born]
        seen32 = seen_boxes.astype(np.float32)
        for k, t in enumerate(tracklets):
            t.content, t.reference = queries.content[k], queries.boxes[k]
            t.box, t.seen_box, t.misses = boxes[k], seen32[k], int(misses[k])
            t.velocity, t.seen_frame = velocity[k], int(seen_frame[k])
            t.embedding, t.colours = embedding[k], colours[k]
        self.tracklets = tracklets
        self.frame_index = frame

    def _embed_detections(
        self, src: FrameOutput, boxes: np.ndarray, rows: np.ndarray
    ) -> np.ndarray:
        """Appearance embeddings (Q, E) of this frame's detection queries: computed for
        ``rows`` (the candidates) when they are read, NaN elsewhere."""
        embedding = np.full((len(boxes), self._emb_dim), np.nan)
        rows = np.unique(rows)
        if not self._reads_embedding or rows.size == 0:
            return embedding
        colours = self._box_colours(boxes[rows])
        embedding[rows] = self.network.embed(
            src, rows, self._rgb, boxes[rows], colours, self.runtime.crop_batch_stats
        )
        return embedding

    def _seen_now(self, rows: list[int]) -> np.ndarray:
        """The last matched boxes (K, 4) of live tracks ``rows``, moved on by their velocities
        for the frames since (as they stand when this frame is matched)."""
        tracks = [self.tracklets[m] for m in rows]
        frames = self.frame_index + 1 - np.array([t.seen_frame for t in tracks], np.int64)
        return moved_boxes(
            _rows(tracks, "seen_box", 4, np.float32), _rows(tracks, "velocity", 2, np.float64),
            frames,
        )  # fmt: skip

    def _compensate_camera_motion(self, matrix: np.ndarray, width: int, height: int) -> None:
        """Move the live tracks' reference and last matched boxes, and the remembered lost
        tracks' boxes, by the image motion ``matrix`` (2, 3) since the last frame of a
        ``width`` × ``height`` image (reference centres clipped to the image, sizes to
        (1e-3, 1]: the decoder takes references inside it; the others are not clipped, so a
        person shaken out of view comes back)."""
        for group in (self.lost, self.tracklets):
            if group:
                warped = warp_boxes(_rows(group, "seen_box", 4, np.float32), matrix, width, height)
                for t, box in zip(group, warped, strict=True):
                    t.seen_box = box
        if self.tracklets:
            refs = torch.stack([t.reference for t in self.tracklets])
            warped = warp_boxes(refs.float().cpu().numpy(), matrix, width, height)
            warped[:, :2] = warped[:, :2].clip(0.0, 1.0)
            warped[:, 2:] = warped[:, 2:].clip(1e-3, 1.0)
            refs = torch.as_tensor(warped, dtype=refs.dtype, device=self.network.device)
            for t, ref in zip(self.tracklets, refs, strict=True):
                t.reference = ref

    # ---- lost-track memory (``revive_frames``) ----------------------------------------------

    def _age_lost_tracks(self) -> None:
        """One more frame for every remembered lost track; forget those past ``revive_frames``."""
        for t in self.lost:
            t.lost_age += 1
        self.lost = [t for t in self.lost if t.lost_age <= self.runtime.revive_frames]

    def _remember_lost(self, dead: list[Tracklet]) -> None:
        """Remember the tracks that died this frame (with their last box seen without a miss:
        a track's own prediction drifts while it misses)."""
        if self.runtime.revive_frames == 0:
            return
        for t in dead:
            t.lost_age = 0
        self.lost += dead

    def _birth_ids(
        self, born_boxes: np.ndarray, embeddings: np.ndarray
    ) -> tuple[list[int], list[Tracklet | None], RevivalPairs | None]:
        """Ids of this frame's births (N, 4 boxes; their appearance ``embeddings`` (N, E)),
        the lost track each revives (None: a new id) and the pairs decided between. Births and
        remembered lost tracks are matched one to one (Hungarian) maximising the revival
        network's score, the pairs above ``revive_threshold`` revived."""
        rc = self.runtime
        revived: list[Tracklet | None] = [None] * len(born_boxes)
        pairs = None
        if len(born_boxes) and self.lost and (self._revives or self.observer is not None):
            born_boxes = born_boxes.reshape(-1, 4)
            lost = self.lost
            lost_boxes = _rows(lost, "seen_box", 4, np.float32)
            lost_velocity = _rows(lost, "velocity", 2, np.float64)
            colour = None
            if self._reads_colour:
                colour = colour_distance(
                    self._box_colours(born_boxes), _rows(lost, "colours", 6, np.float32)
                )
            since = self.frame_index + 1 - np.array([t.seen_frame for t in lost], np.int64)
            features = revival_features(
                born_boxes,
                lost_boxes,
                np.array([t.lost_age for t in lost], np.int64),
                colour,
                self._aspect,
                predicted=moved_boxes(lost_boxes, lost_velocity, since),
                speed=box_speed(lost_velocity, lost_boxes, self._aspect),
                embedding=embedding_distance(
                    embeddings, _rows(lost, "embedding", self._emb_dim, np.float64)
                ),
            )
            pairs = RevivalPairs(born_boxes.copy(), [t.id for t in lost], features)
            if self._revives:
                chosen = select_features(
                    features, rc.revive_feature_names, REVIVAL_FEATURE_CATALOGUE
                )
                score = association_scores(chosen, rc.revive_weights, rc.revive_hidden)
                ok = score > rc.revive_threshold
                rows, cols = linear_sum_assignment(np.where(ok, -score, 1e6))
                for r, c in zip(rows, cols, strict=True):
                    if ok[r, c]:
                        revived[r] = lost[c]
                back = {id(t) for t in revived if t is not None}
                self.lost = [t for t in lost if id(t) not in back]
        ids = [t.id if t is not None else self._new_id() for t in revived]
        return ids, revived, pairs

    def _smooth_sizes(self, ids: list[int], boxes: np.ndarray, show: np.ndarray) -> None:
        """Replace the sizes of the shown ``boxes`` (N, 4 cxcywh, in place) by each id's
        running mean in log space (``report_size_momentum``; an id unseen for more than
        ``revive_frames`` frames starts again from its box)."""
        b = self.runtime.report_size_momentum
        frame = self.frame_index  # already advanced: this frame's number
        span = max(self.runtime.revive_frames, 1)
        rows = np.flatnonzero(show)
        if rows.size == 0:
            return
        smoothed = []
        # Python floats per box: a handful of numpy calls per box cost ~30 µs each here.
        for k, (lw, lh) in zip(
            rows.tolist(), np.log(np.maximum(boxes[rows, 2:], 1e-6)).tolist(), strict=True
        ):
            old = self._report_size.get(ids[k])
            if old is not None and frame - old[2] <= span:
                lw, lh = b * old[0] + (1.0 - b) * lw, b * old[1] + (1.0 - b) * lh
            self._report_size[ids[k]] = (lw, lh, frame)
            smoothed.append((lw, lh))
        boxes[rows, 2:] = np.exp(np.asarray(smoothed))
        if len(self._report_size) > 4 * self.runtime.max_tracks:  # forget long-gone ids
            horizon = frame - span
            self._report_size = {i: v for i, v in self._report_size.items() if v[2] >= horizon}
