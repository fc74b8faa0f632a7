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

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from scipy.optimize import linear_sum_assignment

from .config import RuntimeConfig
from .model import JitTrackModel, TrackQueries
from .track import Track


@dataclass
class _LiveTracks:
    """Aligned per-track state: queries (M rows), ids (M,), misses (M,)."""

    queries: TrackQueries
    ids: list[int] = field(default_factory=list)
    misses: list[int] = field(default_factory=list)


def _cross_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU (N, M) of normalised cxcywh boxes a (N, 4) and b (M, 4)."""
    ax0, ay0 = a[:, 0] - 0.5 * a[:, 2], a[:, 1] - 0.5 * a[:, 3]
    ax1, ay1 = a[:, 0] + 0.5 * a[:, 2], a[:, 1] + 0.5 * a[:, 3]
    bx0, by0 = b[:, 0] - 0.5 * b[:, 2], b[:, 1] - 0.5 * b[:, 3]
    bx1, by1 = b[:, 0] + 0.5 * b[:, 2], b[:, 1] + 0.5 * b[:, 3]
    iw = np.clip(np.minimum(ax1[:, None], bx1) - np.maximum(ax0[:, None], bx0), 0.0, None)
    ih = np.clip(np.minimum(ay1[:, None], by1) - np.maximum(ay0[:, None], by0), 0.0, None)
    inter = iw * ih
    union = (a[:, 2] * a[:, 3])[:, None] + b[:, 2] * b[:, 3] - inter
    return inter / np.maximum(union, 1e-12)


def _pairwise_iou(boxes: np.ndarray) -> np.ndarray:
    """IoU (Q, Q) of normalised cxcywh boxes (Q, 4)."""
    return _cross_iou(boxes, boxes)


class JitTrackTracker:
    """Runs a frozen :class:`JitTrackModel` on a stream of RGB frames.

    model: the network (put in eval mode here); runtime: birth / death / output thresholds
    (default: the model config's ``runtime``).
    """

    def __init__(self, model: JitTrackModel, runtime: RuntimeConfig | None = None) -> None:
        self.model = model.eval()
        self.runtime = runtime or model.config.runtime
        self._device = next(model.parameters()).device
        self._next_id = 1
        self._live = self._empty()
        self.frame_index = 0
        """Frames processed since the last reset."""

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        runtime: RuntimeConfig | None = None,
        map_location: str | torch.device = "cpu",
    ) -> JitTrackTracker:
        """Tracker from a checkpoint written by :func:`~.checkpoint.save_checkpoint`."""
        from .checkpoint import load_checkpoint

        return cls(load_checkpoint(path, map_location=map_location).model, runtime)

    def _empty(self) -> _LiveTracks:
        return _LiveTracks(TrackQueries.empty(self.model.d_model, self._device))

    def reset(self) -> None:
        """Forget all tracks and restart ids at 1 (call at the start of every sequence)."""
        self._next_id = 1
        self._live = self._empty()
        self.frame_index = 0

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

    @torch.inference_mode()
    def update(self, rgb: np.ndarray) -> list[Track]:
        """Track one frame.

        rgb: uint8 (H, W, 3) RGB, any size (resized to the model input). Returns the reported
        tracks with boxes in pixels of ``rgb`` (top-left x, y, width, height).
        """
        rc = self.runtime
        image = self._preprocess(rgb)  # validates rgb
        height, width = rgb.shape[:2]
        enc = self.model.encode(image)
        out = self.model.decode_frame(enc, 0, self._live.queries)
        scores = out.logits[-1].sigmoid().float().cpu().numpy()
        boxes = out.boxes[-1].float().cpu().numpy()
        n_det = out.num_det
        n_live = len(self._live.ids)
        track_q = np.arange(n_det, n_det + n_live)

        det = None  # the pure detection pass (detection_check)
        confirmed = np.ones(n_live, dtype=bool)
        snap: dict[int, np.ndarray] = {}
        if rc.detection_check:
            det = self.model.decode_frame(enc, 0, None)
            det_scores = det.logits[-1].sigmoid().float().cpu().numpy()
            det_boxes = det.boxes[-1].float().cpu().numpy()
            strong = np.flatnonzero(det_scores >= rc.confirm_score)
            if n_live and strong.size:
                # One-to-one: a detection confirms at most one track.
                overlap = _cross_iou(boxes[track_q], det_boxes[strong])  # (M, D)
                confirmed[:] = False
                rows, cols = linear_sum_assignment(-overlap)
                for r, c in zip(rows, cols, strict=True):
                    confirmed[r] = overlap[r, c] >= rc.confirm_iou
                    if overlap[r, c] >= rc.snap_iou:
                        snap[int(track_q[r])] = det_boxes[strong[c]]
            elif n_live:
                confirmed[:] = False

        survivors: list[tuple[int, int, int]] = []  # (query, id, misses)
        for m, (tid, miss) in enumerate(zip(self._live.ids, self._live.misses, strict=True)):
            s = scores[n_det + m]
            if s >= rc.birth_score and confirmed[m]:
                miss = 0
            elif s < rc.death_score or not confirmed[m]:
                miss += 1
            if miss < rc.miss_tolerance:
                survivors.append((n_det + m, tid, miss))
        iou = _pairwise_iou(boxes)
        # One object held by two tracks: the better-scoring one (the older on a tie) stays.
        survivors.sort(key=lambda r: (-scores[r[0]], r[1]))
        keep: list[int] = []
        ids: list[int] = []
        misses: list[int] = []
        for q, tid, miss in survivors:
            if keep and iou[q, keep].max() > rc.duplicate_iou:
                continue
            keep.append(q)
            ids.append(tid)
            misses.append(miss)

        # Births: from the detection queries of the same pass (MOTR), or from the pure
        # detection pass (detection_check).
        b_scores, b_boxes = (
            (scores[:n_det], boxes[:n_det])
            if det is None
            else (
                det_scores,
                det_boxes,
            )
        )
        births = np.flatnonzero(b_scores >= rc.birth_score)
        births = births[np.argsort(-b_scores[births], kind="stable")]  # best first
        born: list[int] = []
        for q in births:
            if len(keep) + len(born) >= rc.max_tracks:
                break
            taken = np.concatenate((boxes[keep], b_boxes[born])) if keep or born else None
            if taken is not None and _cross_iou(b_boxes[q : q + 1], taken).max() > rc.birth_iou:
                continue  # an object already tracked (or born this frame)
            born.append(int(q))
        if det is None:
            keep.extend(born)
        ids_born = list(range(self._next_id, self._next_id + len(born)))
        self._next_id += len(born)

        keep_t = torch.as_tensor(keep, dtype=torch.long, device=out.logits.device)
        if det is None:
            ids.extend(ids_born)
            misses.extend([0] * len(born))
            queries = self.model.propagate(out, keep_t)
            report = [(q, tid, scores[q], boxes[q]) for q, tid in zip(keep, ids, strict=True)]
        else:
            born_t = torch.as_tensor(born, dtype=torch.long, device=out.logits.device)
            queries = self.model.propagate_pair(out, keep_t, det, born_t)
            if snap:
                ref = queries.boxes.clone()
                for k, q in enumerate(keep):
                    if q in snap:
                        ref[k] = torch.as_tensor(snap[q], dtype=ref.dtype, device=ref.device)
                queries.boxes = ref
            report = [(q, tid, scores[q], boxes[q]) for q, tid in zip(keep, ids, strict=True)]
            report += [
                (q, tid, det_scores[q], det_boxes[q]) for q, tid in zip(born, ids_born, strict=True)
            ]
            ids = ids + ids_born
            misses = misses + [0] * len(born)
        self._live = _LiveTracks(queries, ids, misses)
        self.frame_index += 1

        reported: list[Track] = []
        scale = np.array([width, height, width, height], dtype=np.float32)
        for _q, tid, s, box in report:
            cx, cy, w, h = box
            xywh = np.array([cx - 0.5 * w, cy - 0.5 * h, w, h], dtype=np.float32) * scale
            if s >= rc.output_score and xywh[2] * xywh[3] >= rc.min_area_px:
                reported.append(Track(tid, xywh, float(s)))
        return reported
