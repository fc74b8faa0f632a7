"""Frame-by-frame JitTrack / MOTR tracker: ``reset()``, ``update(rgb) -> list[Track]``.

Track management follows MOTR's ``RuntimeTrackerBase``:

* a detection query with score ≥ ``birth_score`` starts a track with a fresh id;
* a track's miss counter resets when its score ≥ ``birth_score`` and grows when its score
  < ``death_score``; at ``miss_tolerance`` misses the track dies (its query is dropped);
* of two live tracks whose boxes overlap by IoU > ``duplicate_iou`` (one object held twice),
  the lower-scoring one dies; a detection overlapping a live track by IoU > ``birth_iou`` is
  not born;
* every live track's query is carried to the next frame through QIM (reference box = its
  predicted box), so a briefly occluded object can come back with its id;
* ``update`` reports the live tracks whose score ≥ ``output_score`` and whose box area ≥
  ``min_area_px`` (input pixels²).

Ids come from a counter owned by the instance (1, 2, 3, …; never reused, restarted by
``reset``). Denoising queries never exist at inference.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from scipy.optimize import linear_sum_assignment

from .appearance import box_crops
from .association import (
    association_scores,
    box_speed,
    embedding_distance,
    match_features,
    moved_boxes,
    revival_features,
    select_features,
)
from .box_ops import numpy_center_distance, numpy_iou_cxcywh
from .camera_motion import CameraMotion, warp_boxes
from .config import MATCH_FEATURE_CATALOGUE, REVIVAL_FEATURE_CATALOGUE, RuntimeConfig
from .model import FrameOutput, JitTrackModel, TrackQueries
from .onnx_network import OnnxNetwork, resolve_backend
from .track import Track


@dataclass
class _LiveTracks:
    """Aligned per-track state: queries (M rows), ids (M,), misses (M,), the box (M, 4) of
    each track's last frame without a miss (what the lost-track memory keeps), its mean colours
    (M, 6), its image velocity (M, 2; normalised centre per frame), the frame (M,) of its
    last box and its running appearance embedding (M, E; NaN rows: none yet, E = 0: the model
    has no appearance head)."""

    queries: TrackQueries
    ids: list[int] = field(default_factory=list)
    misses: list[int] = field(default_factory=list)
    seen_boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float32))
    appearance: np.ndarray = field(default_factory=lambda: np.zeros((0, 6), np.float32))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.float64))
    seen_frame: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    embedding: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.float64))

    def __post_init__(self) -> None:
        n = len(self.ids)
        if len(self.seen_boxes) == 0 and n:  # not given: the reference boxes
            self.seen_boxes = self.queries.boxes.float().cpu().numpy().reshape(-1, 4)
        if len(self.appearance) == 0 and n:  # not given: unknown
            self.appearance = np.full((n, 6), np.nan, dtype=np.float32)
        if len(self.velocity) == 0 and n:  # not given: at rest, seen at frame 0
            self.velocity = np.zeros((n, 2), dtype=np.float64)
            self.seen_frame = np.zeros(n, dtype=np.int64)
        if len(self.embedding) == 0 and n:  # not given: unknown
            self.embedding = np.full((n, self.embedding.shape[-1]), np.nan)
        sizes = {
            "queries": self.queries.num,
            "ids": n,
            "miss counters": len(self.misses),
            "seen boxes": len(self.seen_boxes),
            "appearances": len(self.appearance),
            "velocities": len(self.velocity),
            "seen frames": len(self.seen_frame),
            "embeddings": len(self.embedding),
        }
        if len(set(sizes.values())) != 1:
            raise ValueError(f"live-track state is not aligned: {sizes}")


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


def _scores_boxes(out) -> tuple[np.ndarray, np.ndarray]:
    """Last-layer scores (Q,) and normalised cxcywh boxes (Q, 4) of a frame output."""
    return out.logits[-1].sigmoid().float().cpu().numpy(), out.boxes[-1].float().cpu().numpy()


def _suppress(order: np.ndarray, boxes: np.ndarray, max_iou: float) -> np.ndarray:
    """Greedy NMS: of the indices ``order`` (best first) into ``boxes`` (N, 4 cxcywh), those
    not overlapping an earlier kept one by IoU > ``max_iou``."""
    order = np.asarray(order, dtype=np.int64)
    if order.size == 0:
        return order
    over = numpy_iou_cxcywh(boxes[order], boxes[order]) > max_iou  # symmetric, to the bit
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
    overlap = numpy_iou_cxcywh(a.reshape(-1, 4), b.reshape(-1, 4))
    if a_seen is not None and w > 0:
        overlap = (1.0 - w) * overlap + w * numpy_iou_cxcywh(
            a_seen.reshape(-1, 4), b.reshape(-1, 4)
        )
    if distance is None:  # run time v1.5: assign on IoU, then keep the pairs above min_iou
        rows, cols = linear_sum_assignment(-overlap)
        pairs = zip(rows, cols, strict=True)
        return [(int(r), int(c)) for r, c in pairs if overlap[r, c] >= min_iou]
    known = ~np.isnan(distance)
    ok = (overlap >= min_iou) & ~(known & (distance > gate))
    cost = np.where(ok, appearance_weight * np.where(known, distance, 0.0) - overlap, 1e6)
    rows, cols = linear_sum_assignment(cost)
    return [(int(r), int(c)) for r, c in zip(rows, cols, strict=True) if ok[r, c]]


def blend_boxes(a: np.ndarray, b: np.ndarray, weight: float) -> np.ndarray:
    """Normalised cxcywh box between ``a`` and ``b`` (4,): centres ``(1 − w) a + w b``, sizes
    the same blend of their logarithms (a geometric mean at ``w`` = ½)."""
    out = (1.0 - weight) * a + weight * b
    out[2:] = np.exp((1.0 - weight) * np.log(a[2:]) + weight * np.log(b[2:]))
    return out


def _overlaps(box: np.ndarray, others: np.ndarray, max_iou: float) -> bool:
    """Whether ``box`` (4,) overlaps any of ``others`` (K, 4) by IoU > ``max_iou``."""
    return len(others) > 0 and numpy_iou_cxcywh(box[None], others).max() > max_iou


def _pairwise_iou(boxes: np.ndarray) -> np.ndarray:
    """IoU (Q, Q) of normalised cxcywh boxes (Q, 4)."""
    return numpy_iou_cxcywh(boxes, boxes)


def torch_threads_beside_onnx(threads: int) -> int:
    """Torch's intra-op threads for a tracker on ``threads`` CPU threads with the onnx
    backend: one fewer (at least one). Torch then runs only the small rest of a step, and the
    camera-motion thread runs beside the encoder graph."""
    if threads < 1:
        raise ValueError(f"threads={threads} must be ≥ 1")
    return max(1, threads - 1)


def _matches_appearance(rc: RuntimeConfig) -> bool:
    """Whether ``rc``'s IoU-blend matching reads embeddings (``match_appearance`` or a gate)."""
    return rc.match_appearance > 0 or rc.match_appearance_gate < 2


class JitTrackTracker:
    """Runs a frozen :class:`JitTrackModel` on a stream of RGB frames.

    model: the network (put in eval mode here); runtime: birth / death / output thresholds
    (default: the model config's ``runtime``). backend: ``torch``, ``onnx`` or ``auto`` (onnx
    when installed), see :attr:`backend`; threads: with ``onnx``, the CPU threads of a step
    (:class:`~.onnx_network.OnnxNetwork`; None: torch's intra-op threads).
    """

    def __init__(
        self,
        model: JitTrackModel,
        runtime: RuntimeConfig | None = None,
        backend: str = "torch",
        threads: int | None = None,
    ) -> None:
        self.model = model.eval()
        self._emb_dim = model.config.model.appearance_dim if model.appearance is not None else 0
        self.runtime = runtime or model.config.runtime  # checked against the head here
        self._device = next(model.parameters()).device
        self.backend = resolve_backend(backend)
        """``torch`` (the module itself) or ``onnx``: the encoder, the checked decoding and the
        crop CNN run as ONNX Runtime graphs of the weights at construction
        (:mod:`.onnx_network`, CPU only; a step about 30 % shorter here, the same outputs to
        float rounding). The rest runs in torch either way. ``auto`` on a GPU model is
        ``torch``."""
        if self.backend == "onnx" and self._device.type != "cpu":
            if backend != "auto":
                raise ValueError(
                    f"backend='onnx' runs on the CPU; this model is on {self._device} "
                    "(use backend='torch' or move the model to the CPU)"
                )
            self.backend = "torch"
        if threads is not None and threads < 1:
            raise ValueError(f"threads={threads} must be ≥ 1 (or None: torch's threads)")
        self._network: JitTrackModel | OnnxNetwork = model
        if self.backend == "onnx":
            self._network = OnnxNetwork(model, threads or torch.get_num_threads())
        self._det_embedding = np.zeros((0, self._emb_dim))
        self._next_id = 1
        self._live = self._empty()
        self._forget_lost()
        self._camera_motion = CameraMotion()
        self.overlap_camera_motion = True
        """Estimate the camera motion on a second thread while the frame is encoded (the two
        are independent; OpenCV and torch release the GIL). The outputs are the same either
        way; with 1 or 2 torch threads the step was 3–9 % shorter (``docs/tracker.md``, Speed).
        An instance's worker thread ends when the instance is collected."""
        self._motion_worker: ThreadPoolExecutor | None = None
        self._aspect = 1.0  # width / height of the frames (normalised boxes → pixel distances)
        self._rgb = np.zeros((1, 1, 3), dtype=np.uint8)
        self._rgb_sums: np.ndarray | None = None
        self._report_size: dict[int, tuple[float, float, int]] = {}
        """Per reported id: its smoothed log width, log height and the frame they were last
        updated (``report_size_momentum``)."""
        self.frame_index = 0
        """Frames processed since the last reset."""
        self.torch_threads = None
        self.match_log: list[dict] | None = None
        """Set to a list to record, for every matching round with tracks and detections,
        ``{"frame", "track_ids" (M,), "boxes" (D, 4 cxcywh), "features" (M, D, F)}`` (the pairs
        a learned matching decides between)."""
        self.revival_log: list[dict] | None = None
        """Set to a list to record, for every frame with births and remembered lost tracks,
        ``{"frame", "born" (N, 4 cxcywh), "lost_ids" (M,), "features" (N, M, F)}`` (the
        pairs a revival decides between; :mod:`jitgym.tracking.association_fit` fits on them)."""

    @property
    def runtime(self) -> RuntimeConfig:
        """The run-time settings (birth / death / matching rules). Assigning a new
        :class:`RuntimeConfig` takes effect from the next frame; one whose matching reads
        appearance embeddings (``match_appearance`` > 0 or ``match_appearance_gate`` < 2)
        raises ValueError on a model without an appearance head."""
        return self._runtime

    @runtime.setter
    def runtime(self, value: RuntimeConfig) -> None:
        if not isinstance(value, RuntimeConfig):
            raise TypeError(f"runtime must be a RuntimeConfig, got {type(value).__name__}")
        if self._emb_dim == 0 and _matches_appearance(value):
            raise ValueError(
                f"match_appearance={value.match_appearance} / match_appearance_gate="
                f"{value.match_appearance_gate} need a model with an appearance head (this one "
                "has none: fit one with `jitgym track fit-appearance`); off: 0 / 2"
            )
        self._runtime = value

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
    def _reads_colour(self) -> bool:
        """Whether track colours are kept (a revival or matching rule, or a log, reads them)."""
        rc = self.runtime
        return (
            rc.revive_colour > 0
            or bool(rc.revive_weights or rc.match_weights)
            or self.revival_log is not None
            or self.match_log is not None
        )

    @property
    def _matches_appearance(self) -> bool:
        """Whether the IoU-blend matching reads embeddings (``match_appearance`` or a gate)."""
        return _matches_appearance(self.runtime)

    @property
    def _reads_embedding(self) -> bool:
        """Whether appearance embeddings are computed (the model has a head and the matching,
        a learned score or a log reads them)."""
        rc = self.runtime
        return self._emb_dim > 0 and (
            self._matches_appearance
            or bool(rc.revive_weights and "embedding_distance" in rc.revive_feature_names)
            or bool(rc.match_weights and "embedding_distance" in rc.match_feature_names)
            or self.revival_log is not None
            or self.match_log is not None
        )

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

    def _forget_lost(self) -> None:
        self._lost_ids: list[int] = []
        self._lost_boxes = np.zeros((0, 4), dtype=np.float32)
        self._lost_ages = np.zeros(0, dtype=np.int64)
        self._lost_appearance = np.zeros((0, 6), dtype=np.float32)
        self._lost_velocity = np.zeros((0, 2), dtype=np.float64)
        self._lost_seen_frame = np.zeros(0, dtype=np.int64)
        self._lost_embedding = np.zeros((0, self._emb_dim))
        self._birth_velocity = np.zeros((0, 2))
        """Velocities (N, 2) of this frame's births (set by :meth:`_birth_ids`)."""
        self._birth_embedding = np.zeros((0, self._emb_dim))
        """Embeddings (N, E) this frame's births start from (a revived track's lost one)."""

    def _empty(self) -> _LiveTracks:
        return _LiveTracks(
            TrackQueries.empty(self.model.d_model, self._device),
            embedding=np.zeros((0, self._emb_dim)),
        )

    def reset(self) -> None:
        """Forget all tracks and restart ids at 1 (call at the start of every sequence)."""
        self._next_id = 1
        self._live = self._empty()
        self._forget_lost()
        self._camera_motion.reset()
        self._report_size = {}
        self.frame_index = 0

    @property
    def embedding_dim(self) -> int:
        """Size of the appearance embeddings (0: the model has no appearance head)."""
        return self._emb_dim

    @property
    def num_live_tracks(self) -> int:
        """Tracks alive (reported or within their miss tolerance)."""
        return len(self._live.ids)

    def _preprocess(self, rgb: np.ndarray) -> torch.Tensor:
        if (
            not isinstance(rgb, np.ndarray)
            or rgb.dtype != np.uint8
            or rgb.ndim != 3
            or rgb.shape[2] != 3
        ):
            shape = getattr(rgb, "shape", None)
            dtype = getattr(rgb, "dtype", type(rgb).__name__)
            raise ValueError(f"rgb must be a uint8 (H, W, 3) array, got {dtype} {shape}")
        m = self.model.config.model
        img = torch.from_numpy(np.ascontiguousarray(rgb)).to(self._device)
        img = img.permute(2, 0, 1)[None].float().div_(255.0)
        if img.shape[-2:] != (m.image_height, m.image_width):
            img = F.interpolate(
                img,
                size=(m.image_height, m.image_width),
                mode="bilinear",
                align_corners=False,
                antialias=True,
            )
        return img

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
        rc = self.runtime
        image = self._preprocess(rgb)  # validates rgb
        height, width = rgb.shape[:2]
        self._aspect = width / height
        self._rgb = rgb  # the frame being tracked (the colour cues read it)
        self._rgb_sums = None  # its colour_sums, made on first use
        motion = None
        if rc.camera_motion and self.overlap_camera_motion:
            if self._motion_worker is None:
                self._motion_worker = ThreadPoolExecutor(1, thread_name_prefix="camera-motion")
            motion = self._motion_worker.submit(self._camera_motion.update, rgb)
        # The encoder reads only the image, so it runs before (or beside) the track updates.
        enc = self._network.encode(image)
        if rc.camera_motion:
            matrix = motion.result() if motion is not None else self._camera_motion.update(rgb)
            self._compensate_camera_motion(matrix, width, height)
        self._age_lost_tracks()
        # Births come from this pass's detection queries (MOTR) or from a track-free decoding
        # of the frame (the detection check), both decoded in one pass.
        if rc.detection_check:
            out, src = self._network.decode_frame_checked(
                enc, 0, self._live.queries, shared_detections=rc.shared_detections
            )
        else:
            out = src = self.model.decode_frame(enc, 0, self._live.queries)
        scores, boxes = _scores_boxes(out)
        n_det = out.num_det
        src_scores, src_boxes = (scores, boxes) if src is out else _scores_boxes(src)
        src_scores, src_boxes = src_scores[:n_det], src_boxes[:n_det]
        if rc.report_detections:
            track_boxes = boxes[n_det:]
            return self._update_by_detections(
                out, src, scores[n_det:], track_boxes, src_scores, src_boxes, width, height
            )

        track_boxes = boxes[n_det:]
        confirmed = np.ones(len(self._live.ids), dtype=bool)
        snap: dict[int, np.ndarray] = {}  # live-track index → next reference box
        if rc.detection_check:
            confirmed, snap = self._check_tracks(track_boxes, src_scores, src_boxes)
        kept = self._surviving_tracks(scores[n_det:], track_boxes, confirmed)
        born = self._births(src_scores, src_boxes, track_boxes[kept])
        self._remember_lost(kept)
        ids = [self._live.ids[m] for m in kept] + self._birth_ids(src_boxes[born])
        misses = [self._live.misses[m] for m in kept] + [0] * len(born)
        seen = [track_boxes[m] if self._live.misses[m] == 0 else self._live.seen_boxes[m]
                for m in kept]  # fmt: skip
        seen_boxes = np.concatenate((np.reshape(seen, (-1, 4)), src_boxes[born].reshape(-1, 4)))

        self._advance(out, src, kept, born, ids, misses, seen_boxes, snap)

        report_scores = np.concatenate((scores[n_det:][kept], src_scores[born]))
        report_boxes = np.concatenate((track_boxes[kept], src_boxes[born])).reshape(-1, 4)
        show = report_scores >= rc.output_score
        return self._report(ids, report_scores, report_boxes, show, width, height)

    def _box_colours(self, boxes: np.ndarray) -> np.ndarray:
        """:func:`box_colours` of ``boxes`` in the frame being tracked."""
        if self._rgb_sums is None:
            self._rgb_sums = colour_sums(self._rgb)
        return box_colours(self._rgb, boxes, self._rgb_sums)

    def _advance(
        self,
        out: FrameOutput,
        src: FrameOutput,
        kept: list[int],
        born: list[int],
        ids: list[int],
        misses: list[int],
        seen_boxes: np.ndarray,
        snap: dict[int, np.ndarray],
        observed: np.ndarray | None = None,
    ) -> None:
        """Next frame's live tracks: the ``kept`` track queries of ``out`` and the ``born``
        detection queries of ``src`` updated by QIM (reference = predicted box, or the box in
        ``snap`` for a kept live-track index), with their ids, misses and seen boxes, and
        their embeddings updated by this frame's ``observed`` ones (K, E; NaN rows: none)."""
        device = out.logits.device
        keep_t = torch.as_tensor([out.num_det + m for m in kept], dtype=torch.long, device=device)
        born_t = torch.as_tensor(born, dtype=torch.long, device=device)
        queries = self._network.propagate_pair(out, keep_t, src, born_t)
        for k, m in enumerate(kept):
            if m in snap:
                queries.boxes[k] = torch.as_tensor(snap[m], dtype=queries.boxes.dtype)
        self._live = _LiveTracks(
            queries,
            ids,
            misses,
            seen_boxes.astype(np.float32),
            self._next_appearance(kept, misses, seen_boxes),
            *self._next_motion(kept, misses, seen_boxes),
            self._next_embedding(kept, observed),
        )
        self.frame_index += 1

    def _next_embedding(self, kept: list[int], observed: np.ndarray | None) -> np.ndarray:
        """Embeddings (K, E) of next frame's tracks (``kept`` live ones, then births): the
        running mean ``normalize(m · old + (1 − m) · observed)`` (``embedding_momentum``),
        the observed one where there was none, the old one where nothing was observed."""
        old = np.concatenate(
            (self._live.embedding[kept].reshape(len(kept), self._emb_dim), self._birth_embedding)
        )
        self._birth_embedding = np.zeros((0, self._emb_dim))
        if observed is None or self._emb_dim == 0:
            return old
        m = self.runtime.embedding_momentum
        with np.errstate(invalid="ignore", divide="ignore"):
            blend = m * old + (1.0 - m) * observed
            blend /= np.linalg.norm(blend, axis=1, keepdims=True)
        return np.where(np.isnan(old), observed, np.where(np.isnan(observed), old, blend))

    def _next_motion(
        self, kept: list[int], misses: list[int], seen_boxes: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Velocities (K, 2) and seen frames (K,) of next frame's tracks (``kept`` live ones,
        then births): a kept track whose box was refreshed this frame (no miss) moves its
        velocity by ``velocity_gain`` towards its box's displacement per frame since its last
        box; births take :attr:`_birth_velocity` (a revived track's lost velocity, else 0)."""
        frame = self.frame_index + 1
        velocity = np.concatenate((self._live.velocity[kept].reshape(-1, 2), self._birth_velocity))
        seen_frame = np.concatenate((
            self._live.seen_frame[kept],
            np.full(len(self._birth_velocity), frame, dtype=np.int64),
        ))  # fmt: skip
        if len(velocity) != len(misses):
            raise AssertionError("births and their velocities are not aligned")
        fresh = np.flatnonzero(np.asarray(misses[: len(kept)]) == 0)
        if fresh.size:
            gain = self.runtime.velocity_gain
            if gain > 0:
                old = self._live.seen_boxes[np.asarray(kept)[fresh], :2]
                gap = np.maximum(frame - seen_frame[fresh], 1)[:, None]
                step = (seen_boxes[fresh, :2] - old) / gap
                velocity[fresh] += gain * (step - velocity[fresh])
            seen_frame[fresh] = frame
        self._birth_velocity = np.zeros((0, 2))
        return velocity, seen_frame

    def _seen_now(self, rows: list[int]) -> np.ndarray:
        """The last matched boxes (K, 4) of live tracks ``rows``, moved on by their velocities
        for the frames since (as they stand when this frame is matched)."""
        live = self._live
        return moved_boxes(
            live.seen_boxes[rows], live.velocity[rows], self.frame_index + 1 - live.seen_frame[rows]
        )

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

    def _update_by_detections(
        self,
        out: FrameOutput,
        src: FrameOutput,
        track_scores: np.ndarray,
        track_boxes: np.ndarray,
        det_scores: np.ndarray,
        det_boxes: np.ndarray,
        width: int,
        height: int,
    ) -> list[Track]:
        """The ``report_detections`` step (see :class:`~.config.RuntimeConfig`): detections
        (N, ...) of the track-free pass are reported under the ids of the tracks (M scores and
        predicted boxes) they match; an unmatched track whose own score reaches
        ``coast_score`` coasts on its predicted box."""
        rc = self.runtime
        n_live = len(self._live.ids)
        # Last matched boxes moved to this frame (read by report_centre_blend only).
        moved = self._seen_now(list(range(n_live))) if rc.report_centre_blend > 0 else None
        order = np.argsort(-det_scores, kind="stable")
        high = _suppress(order[det_scores[order] >= rc.birth_score], det_boxes, rc.duplicate_iou)
        low = order[(det_scores[order] >= rc.confirm_score) & (det_scores[order] < rc.birth_score)]
        low = _suppress(low, det_boxes, rc.duplicate_iou)
        self._embed_detections(src, det_boxes, np.concatenate((high, low)))
        match: dict[int, int] = {}  # live-track index → detection index
        for pool in (high, low):
            free = [m for m in range(n_live) if m not in match]
            if rc.match_weights or self.match_log is not None:
                pairs = self._match_learned(track_boxes, det_scores, det_boxes, free, pool)
            if not rc.match_weights:
                distance = None
                if self._matches_appearance:
                    distance = embedding_distance(
                        self._live.embedding[free], self._det_embedding[pool]
                    )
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
        # Matched tracks are always kept (no miss), so these are the kept tracks' boxes.
        taken = np.array([det_boxes[match[m]] for m in sorted(match)]).reshape(-1, 4)
        kept = []
        coasting: set[int] = set()  # unmatched kept tracks that live on by their own score
        for m in range(n_live):
            self._live.misses[m] = miss = 0 if m in match else self._live.misses[m] + 1
            if miss < rc.miss_tolerance:
                kept.append(m)
            elif (
                miss <= rc.coast_frames
                and track_scores[m] >= rc.coast_score
                and not _overlaps(track_boxes[m], taken, rc.birth_iou)  # not on a matched box
            ):
                kept.append(m)
                coasting.add(m)
        used = set(match.values())
        unmatched = [q for q in high if q not in used]
        born = [q for q in unmatched if not _overlaps(det_boxes[q], taken, rc.birth_iou)]
        born = born[: max(rc.max_tracks - len(kept), 0)]
        self._remember_lost(kept)
        weak = self._weak_revival_candidates(det_scores, det_boxes, used, taken, born)
        weak = weak[: max(rc.max_tracks - len(kept) - len(born), 0)]
        candidates = born + weak
        cand_embedding = self._det_embedding[candidates].reshape(len(candidates), self._emb_dim)
        cand_ids = self._birth_ids(det_boxes[candidates], cand_embedding, revive_only=len(born))
        # A weak detection that revived nothing is dropped (it never starts an id).
        keep = [k for k, tid in enumerate(cand_ids) if tid != 0]
        born = [candidates[k] for k in keep]
        born_embedding = cand_embedding[keep]
        self._birth_velocity = self._birth_velocity[keep]
        self._birth_embedding = self._birth_embedding[keep]
        ids = [self._live.ids[m] for m in kept] + [cand_ids[k] for k in keep]
        misses = [self._live.misses[m] for m in kept] + [0] * len(born)
        seen = [det_boxes[match[m]] if m in match else self._live.seen_boxes[m] for m in kept]
        seen_boxes = np.concatenate((np.reshape(seen, (-1, 4)), det_boxes[born].reshape(-1, 4)))
        unseen = np.full((1, self._emb_dim), np.nan)
        observed = np.concatenate(
            [self._det_embedding[[match[m]]] if m in match else unseen for m in kept]
            + [born_embedding]
        )

        snap = {m: det_boxes[match[m]] for m in kept if m in match}
        self._advance(out, src, kept, born, ids, misses, seen_boxes, snap, observed)

        shown = np.array([match.get(m, -1) for m in kept] + born, dtype=np.int64)
        d = np.maximum(shown, 0)  # unmatched live tracks are not reported
        report_scores, report_boxes = det_scores[d], det_boxes[d]
        show = (shown >= 0) & (report_scores >= rc.report_score)
        t_blend, c_blend = rc.report_track_blend, rc.report_centre_blend
        for k, m in enumerate(kept):
            if m in match and t_blend > 0:
                report_boxes[k] = blend_boxes(report_boxes[k], track_boxes[m], t_blend)
            if m in match and c_blend > 0:
                report_boxes[k, :2] = (1.0 - c_blend) * report_boxes[k, :2] + c_blend * moved[m, :2]
        if rc.coast_report and coasting:
            for k, m in enumerate(kept):
                if m in coasting:  # reported on its own predicted box and score
                    report_scores[k], report_boxes[k], show[k] = track_scores[m], track_boxes[m], 1
        if rc.report_size_momentum > 0:
            self._smooth_sizes(ids, report_boxes, show)
        return self._report(ids, report_scores, report_boxes, show, width, height)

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

    def _weak_revival_candidates(
        self,
        det_scores: np.ndarray,
        det_boxes: np.ndarray,
        used: set[int],
        taken: np.ndarray,
        born: list[int],
    ) -> list[int]:
        """Detections that may only revive a lost id (``revive_low_score``): score in
        [``revive_low_score``, ``birth_score``), best first, not matched to a live track, not
        overlapping a kept track's or a birth's box by IoU > ``birth_iou`` (nor each other by
        IoU > ``duplicate_iou``); none while no lost track is remembered."""
        rc = self.runtime
        if rc.revive_low_score >= 1.0 or not self._lost_ids:
            return []
        order = np.argsort(-det_scores, kind="stable")
        s = det_scores[order]
        weak = _suppress(order[(s >= rc.revive_low_score) & (s < rc.birth_score)], det_boxes,
                         rc.duplicate_iou)  # fmt: skip
        occupied = np.concatenate((taken.reshape(-1, 4), det_boxes[born].reshape(-1, 4)))
        return [
            int(q)
            for q in weak
            if q not in used and not _overlaps(det_boxes[q], occupied, rc.birth_iou)
        ]

    def _embed_detections(self, src: FrameOutput, boxes: np.ndarray, rows: np.ndarray) -> None:
        """Appearance embeddings (Q, E) of this frame's detection queries into
        :attr:`_det_embedding`: computed for ``rows`` (the candidates) when they are read,
        NaN elsewhere."""
        self._det_embedding = np.full((len(boxes), self._emb_dim), np.nan)
        rows = np.unique(rows)
        if not self._reads_embedding or rows.size == 0:
            return
        hidden = src.hidden[torch.as_tensor(rows, device=src.hidden.device)]
        colours = torch.as_tensor(self._box_colours(boxes[rows]), device=hidden.device)
        head = self.model.appearance
        crops = torch.as_tensor(box_crops(self._rgb, boxes[rows])) if head.reads_crops else None
        batch_stats = self.runtime.crop_batch_stats
        if isinstance(self._network, OnnxNetwork):
            embedding = self._network.embed(hidden, colours, crops, batch_stats)
        else:
            embedding = head(hidden, colours, crops, batch_stats)
        self._det_embedding[rows] = embedding.float().cpu().numpy()

    def _match_learned(
        self,
        track_boxes: np.ndarray,
        det_scores: np.ndarray,
        det_boxes: np.ndarray,
        free: list[int],
        pool: np.ndarray,
    ) -> list[tuple[int, int]]:
        """One-to-one pairs (row of ``free``, row of ``pool``) maximising the learned matching
        score (those above ``match_threshold``); records the pairs in :attr:`match_log`."""
        rc = self.runtime
        if not free or len(pool) == 0:
            return []
        colour = colour_distance(self._box_colours(det_boxes[pool]), self._live.appearance[free])
        features = match_features(
            track_boxes[free],
            self._live.seen_boxes[free],
            det_boxes[pool],
            det_scores[pool],
            colour.T,
            self._aspect,
            moved=self._seen_now(free),
            embedding=embedding_distance(self._live.embedding[free], self._det_embedding[pool]),
        )
        if self.match_log is not None:
            self.match_log.append(
                {
                    "frame": self.frame_index + 1,
                    "track_ids": [self._live.ids[m] for m in free],
                    "boxes": det_boxes[pool].copy(),
                    "features": features,
                }
            )
        if not rc.match_weights:
            return []
        chosen = select_features(features, rc.match_feature_names, MATCH_FEATURE_CATALOGUE)
        score = association_scores(chosen, rc.match_weights)
        ok = score > rc.match_threshold
        rows, cols = linear_sum_assignment(np.where(ok, -score, 1e6))
        return [(int(r), int(c)) for r, c in zip(rows, cols, strict=True) if ok[r, c]]

    def _next_appearance(
        self, kept: list[int], misses: list[int], seen_boxes: np.ndarray
    ) -> np.ndarray:
        """Colours (K, 6) of next frame's tracks (``kept`` live ones, then births): a running
        mean (½ old + ½ new) refreshed from this frame where a track had no miss; NaN rows
        while ``revive_colour`` is off (nothing reads them)."""
        app = np.concatenate((
            self._live.appearance[kept].reshape(-1, 6),
            np.full((len(misses) - len(kept), 6), np.nan, dtype=np.float32),
        ))  # fmt: skip
        if not self._reads_colour:
            return app
        fresh = np.flatnonzero(np.asarray(misses) == 0)
        new = self._box_colours(seen_boxes[fresh])
        old = app[fresh]
        app[fresh] = np.where(np.isnan(old), new, np.where(np.isnan(new), old, 0.5 * (old + new)))
        return app

    def _compensate_camera_motion(self, matrix: np.ndarray, width: int, height: int) -> None:
        """Move the live reference boxes (and the remembered lost tracks' boxes) by the image
        motion ``matrix`` (2, 3) since the last frame of a ``width`` × ``height`` image
        (reference centres clipped to the image, sizes to (1e-3, 1]: the decoder takes
        references inside it)."""
        # Not clipped: a person shaken out of view comes back.
        if self._lost_boxes.size:
            self._lost_boxes = warp_boxes(self._lost_boxes, matrix, width, height)
        if self._live.seen_boxes.size:
            self._live.seen_boxes = warp_boxes(self._live.seen_boxes, matrix, width, height)
        queries = self._live.queries
        if queries.num:
            warped = warp_boxes(queries.boxes.float().cpu().numpy(), matrix, width, height)
            warped[:, :2] = warped[:, :2].clip(0.0, 1.0)
            warped[:, 2:] = warped[:, 2:].clip(1e-3, 1.0)
            queries.boxes = torch.as_tensor(warped, dtype=queries.boxes.dtype, device=self._device)

    # ---- lost-track memory (``revive_frames``) ----------------------------------------------

    def _age_lost_tracks(self) -> None:
        """One more frame for every remembered lost track; forget those past ``revive_frames``."""
        self._lost_ages = self._lost_ages + 1
        self._keep_lost(self._lost_ages <= self.runtime.revive_frames)

    def _keep_lost(self, keep: np.ndarray) -> None:
        """Keep the remembered lost tracks where the bool mask ``keep`` is true."""
        self._lost_ids = [i for i, k in zip(self._lost_ids, keep, strict=True) if k]
        self._lost_boxes, self._lost_ages = self._lost_boxes[keep], self._lost_ages[keep]
        self._lost_appearance = self._lost_appearance[keep]
        self._lost_velocity = self._lost_velocity[keep]
        self._lost_seen_frame = self._lost_seen_frame[keep]
        self._lost_embedding = self._lost_embedding[keep]

    def _remember_lost(self, kept: list[int]) -> None:
        """Remember the live tracks that died this frame (id and last box seen without a miss:
        a track's own prediction drifts while it misses)."""
        if self.runtime.revive_frames == 0:
            return
        dead = sorted(set(range(len(self._live.ids))) - set(kept))
        if not dead:
            return
        self._lost_ids += [self._live.ids[m] for m in dead]
        dead_boxes = self._live.seen_boxes[dead].reshape(-1, 4)
        self._lost_boxes = np.concatenate((self._lost_boxes, dead_boxes))
        dead_app = self._live.appearance[dead].reshape(-1, 6)
        self._lost_embedding = np.concatenate((self._lost_embedding, self._live.embedding[dead]))
        self._lost_appearance = np.concatenate((self._lost_appearance, dead_app))
        self._lost_velocity = np.concatenate((self._lost_velocity, self._live.velocity[dead]))
        self._lost_seen_frame = np.concatenate((self._lost_seen_frame, self._live.seen_frame[dead]))
        self._lost_ages = np.concatenate((self._lost_ages, np.zeros(len(dead), dtype=np.int64)))

    def _birth_ids(
        self,
        born_boxes: np.ndarray,
        embeddings: np.ndarray | None = None,
        revive_only: int | None = None,
    ) -> list[int]:
        """Ids of this frame's births (their appearance ``embeddings`` (N, E) if known): a
        birth matched one to one (Hungarian) to a remembered lost track (by the learned
        revival score, or the hand gates: IoU ≥ ``revive_iou`` or, with ``revive_distance``,
        centres that close) takes its id back; the rest get new ids. Rows from
        ``revive_only`` on are weak detections (``revive_low_score``): revived where the
        learned score exceeds ``revive_low_threshold``, id 0 where nothing is revived."""
        rc = self.runtime
        n_new = len(born_boxes) if revive_only is None else revive_only
        ids = [0] * len(born_boxes)
        self._birth_velocity = np.zeros((len(born_boxes), 2))
        self._birth_embedding = np.full((len(born_boxes), self._emb_dim), np.nan)
        if len(born_boxes) and self._lost_ids:
            born_boxes = born_boxes.reshape(-1, 4)
            colour = None
            if self._reads_colour:
                colour = colour_distance(self._box_colours(born_boxes), self._lost_appearance)
            if rc.revive_weights or self.revival_log is not None:
                since = self.frame_index + 1 - self._lost_seen_frame
                features = revival_features(
                    born_boxes,
                    self._lost_boxes,
                    self._lost_ages,
                    colour,
                    self._aspect,
                    predicted=moved_boxes(self._lost_boxes, self._lost_velocity, since),
                    speed=box_speed(self._lost_velocity, self._lost_boxes, self._aspect),
                    embedding=embedding_distance(embeddings, self._lost_embedding),
                )
            if self.revival_log is not None:
                self.revival_log.append(
                    {
                        "frame": self.frame_index + 1,
                        "born": born_boxes.copy(),
                        "lost_ids": list(self._lost_ids),
                        "features": features,
                    }
                )
            if rc.revive_weights:
                chosen = select_features(
                    features, rc.revive_feature_names, REVIVAL_FEATURE_CATALOGUE
                )
                score = association_scores(chosen, rc.revive_weights, rc.revive_hidden)
                ok = score > rc.revive_threshold
                ok[n_new:] = score[n_new:] > rc.revive_low_threshold
                cost = -score
            else:
                overlap = numpy_iou_cxcywh(born_boxes, self._lost_boxes)
                ok = overlap >= rc.revive_iou
                cost = -overlap
                if rc.revive_distance > 0:
                    dist = numpy_center_distance(born_boxes, self._lost_boxes, self._aspect)
                    ok |= dist < rc.revive_distance
                    cost = dist - overlap
                if rc.revive_colour > 0:
                    ok &= colour < rc.revive_colour
                    cost = cost + colour
            rows, cols = linear_sum_assignment(np.where(ok, cost, 1e6))
            revived = [(r, c) for r, c in zip(rows, cols, strict=True) if ok[r, c]]
            for r, c in revived:
                ids[r] = self._lost_ids[c]
                self._birth_velocity[r] = self._lost_velocity[c]
                self._birth_embedding[r] = self._lost_embedding[c]
            gone = {c for _, c in revived}
            self._keep_lost(np.array([c not in gone for c in range(len(self._lost_ids))], bool))
        for k, tid in enumerate(ids[:n_new]):
            if tid == 0:
                ids[k] = self._next_id
                self._next_id += 1
        return ids

    def _check_tracks(
        self, track_boxes: np.ndarray, det_scores: np.ndarray, det_boxes: np.ndarray
    ) -> tuple[np.ndarray, dict[int, np.ndarray]]:
        """Detection check: match tracks (M, 4) one to one with the confident detections by
        IoU; returns which tracks are confirmed and, for those matched by IoU ≥ ``snap_iou``,
        the detection box to use as the next reference."""
        rc = self.runtime
        confirmed = np.zeros(len(track_boxes), dtype=bool)
        snap: dict[int, np.ndarray] = {}
        strong = np.flatnonzero(det_scores >= rc.confirm_score)
        if len(track_boxes) == 0 or strong.size == 0:
            return confirmed, snap
        overlap = numpy_iou_cxcywh(track_boxes, det_boxes[strong])  # (M, D)
        rows, cols = linear_sum_assignment(-overlap)
        for r, c in zip(rows, cols, strict=True):
            confirmed[r] = overlap[r, c] >= rc.confirm_iou
            if overlap[r, c] >= rc.snap_iou:
                snap[int(r)] = det_boxes[strong[c]]
        return confirmed, snap

    def _surviving_tracks(
        self, track_scores: np.ndarray, track_boxes: np.ndarray, confirmed: np.ndarray
    ) -> list[int]:
        """Live-track indices that stay alive (updating their miss counters in place), best
        first; of two tracks holding one object (IoU > ``duplicate_iou``) the better-scoring
        one (the older on a tie) stays."""
        rc = self.runtime
        survivors = []
        for m, miss in enumerate(self._live.misses):
            s = track_scores[m]
            if s >= rc.birth_score and confirmed[m]:
                miss = 0
            elif s < rc.death_score or not confirmed[m]:
                miss += 1
            self._live.misses[m] = miss
            if miss < rc.miss_tolerance:
                survivors.append(m)
        survivors.sort(key=lambda m: (-track_scores[m], self._live.ids[m]))
        iou = _pairwise_iou(track_boxes)
        kept: list[int] = []
        for m in survivors:
            if kept and iou[m, kept].max() > rc.duplicate_iou:
                continue
            kept.append(m)
        return kept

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
            if (
                len(occupied)
                and numpy_iou_cxcywh(det_boxes[q : q + 1], occupied).max() > rc.birth_iou
            ):
                continue  # an object already tracked (or born this frame)
            born.append(int(q))
            taken.append(det_boxes[q : q + 1])
        return born
