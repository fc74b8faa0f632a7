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

from .config import RuntimeConfig
from .model import JitTrackModel, TrackQueries
from .track import Track


@dataclass
class _LiveTracks:
    """Aligned per-track state: queries (M rows), ids (M,), misses (M,)."""

    queries: TrackQueries
    ids: list[int] = field(default_factory=list)
    misses: list[int] = field(default_factory=list)


def _pairwise_iou(boxes: np.ndarray) -> np.ndarray:
    """IoU (Q, Q) of normalised cxcywh boxes (Q, 4)."""
    x0, y0 = boxes[:, 0] - 0.5 * boxes[:, 2], boxes[:, 1] - 0.5 * boxes[:, 3]
    x1, y1 = boxes[:, 0] + 0.5 * boxes[:, 2], boxes[:, 1] + 0.5 * boxes[:, 3]
    iw = np.clip(np.minimum(x1[:, None], x1) - np.maximum(x0[:, None], x0), 0.0, None)
    ih = np.clip(np.minimum(y1[:, None], y1) - np.maximum(y0[:, None], y0), 0.0, None)
    inter = iw * ih
    area = boxes[:, 2] * boxes[:, 3]
    return inter / np.maximum(area[:, None] + area - inter, 1e-12)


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

        survivors: list[tuple[int, int, int]] = []  # (query, id, misses)
        for m, (tid, miss) in enumerate(zip(self._live.ids, self._live.misses, strict=True)):
            s = scores[n_det + m]
            if s >= rc.birth_score:
                miss = 0
            elif s < rc.death_score:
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
        births = np.flatnonzero(scores[:n_det] >= rc.birth_score)
        births = births[np.argsort(-scores[births], kind="stable")]  # best first
        for q in births:
            if len(keep) >= rc.max_tracks:
                break
            if keep and iou[q, keep].max() > rc.birth_iou:
                continue  # an object already tracked (or born this frame)
            keep.append(int(q))
            ids.append(self._next_id)
            misses.append(0)
            self._next_id += 1

        keep_t = torch.as_tensor(keep, dtype=torch.long, device=out.logits.device)
        self._live = _LiveTracks(self.model.propagate(out, keep_t), ids, misses)
        self.frame_index += 1

        reported: list[Track] = []
        scale = np.array([width, height, width, height], dtype=np.float32)
        for q, tid in zip(keep, ids, strict=True):
            s = float(scores[q])
            cx, cy, w, h = boxes[q]
            xywh = np.array([cx - 0.5 * w, cy - 0.5 * h, w, h], dtype=np.float32) * scale
            if s >= rc.output_score and xywh[2] * xywh[3] >= rc.min_area_px:
                reported.append(Track(tid, xywh, s))
        return reported
