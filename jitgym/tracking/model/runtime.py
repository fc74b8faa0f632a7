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

from .box_ops import numpy_iou_cxcywh
from .camera_motion import CameraMotion, warp_boxes
from .config import RuntimeConfig
from .model import JitTrackModel, TrackQueries
from .track import Track


@dataclass
class _LiveTracks:
    """Aligned per-track state: queries (M rows), ids (M,), misses (M,) and the box (M, 4) of
    each track's last frame without a miss (what the lost-track memory keeps)."""

    queries: TrackQueries
    ids: list[int] = field(default_factory=list)
    misses: list[int] = field(default_factory=list)
    seen_boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float32))

    def __post_init__(self) -> None:
        if len(self.seen_boxes) == 0 and self.ids:  # not given: the reference boxes
            self.seen_boxes = self.queries.boxes.float().cpu().numpy().reshape(-1, 4)
        if not (self.queries.num == len(self.ids) == len(self.misses) == len(self.seen_boxes)):
            raise ValueError(
                f"live-track state is not aligned: {self.queries.num} queries, "
                f"{len(self.ids)} ids, {len(self.misses)} miss counters, "
                f"{len(self.seen_boxes)} seen boxes"
            )


def _scores_boxes(out) -> tuple[np.ndarray, np.ndarray]:
    """Last-layer scores (Q,) and normalised cxcywh boxes (Q, 4) of a frame output."""
    return out.logits[-1].sigmoid().float().cpu().numpy(), out.boxes[-1].float().cpu().numpy()


def _pairwise_iou(boxes: np.ndarray) -> np.ndarray:
    """IoU (Q, Q) of normalised cxcywh boxes (Q, 4)."""
    return numpy_iou_cxcywh(boxes, boxes)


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
        self._forget_lost()
        self._camera_motion = CameraMotion()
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

    def _forget_lost(self) -> None:
        self._lost_ids: list[int] = []
        self._lost_boxes = np.zeros((0, 4), dtype=np.float32)
        self._lost_ages = np.zeros(0, dtype=np.int64)

    def _empty(self) -> _LiveTracks:
        return _LiveTracks(TrackQueries.empty(self.model.d_model, self._device))

    def reset(self) -> None:
        """Forget all tracks and restart ids at 1 (call at the start of every sequence)."""
        self._next_id = 1
        self._live = self._empty()
        self._forget_lost()
        self._camera_motion.reset()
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
        if rc.camera_motion:
            self._compensate_camera_motion(rgb)
        self._age_lost_tracks()
        enc = self.model.encode(image)
        out = self.model.decode_frame(enc, 0, self._live.queries)
        scores, boxes = _scores_boxes(out)
        n_det = out.num_det
        # Births come from this pass's detection queries (MOTR) or from a track-free pass.
        src = self.model.decode_frame(enc, 0, None) if rc.detection_check else out
        src_scores, src_boxes = (scores, boxes) if src is out else _scores_boxes(src)
        src_scores, src_boxes = src_scores[:n_det], src_boxes[:n_det]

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

        device = out.logits.device
        keep_t = torch.as_tensor([n_det + m for m in kept], dtype=torch.long, device=device)
        born_t = torch.as_tensor(born, dtype=torch.long, device=device)
        queries = self.model.propagate_pair(out, keep_t, src, born_t)
        for k, m in enumerate(kept):
            if m in snap:
                queries.boxes[k] = torch.as_tensor(snap[m], dtype=queries.boxes.dtype)
        self._live = _LiveTracks(queries, ids, misses, seen_boxes.astype(np.float32))
        self.frame_index += 1

        report_scores = np.concatenate((scores[n_det:][kept], src_scores[born]))
        report_boxes = np.concatenate((track_boxes[kept], src_boxes[born])).reshape(-1, 4)
        reported: list[Track] = []
        scale = np.array([width, height, width, height], dtype=np.float32)
        for tid, s, (cx, cy, w, h) in zip(ids, report_scores, report_boxes, strict=True):
            xywh = np.array([cx - 0.5 * w, cy - 0.5 * h, w, h], dtype=np.float32) * scale
            if s >= rc.output_score and xywh[2] * xywh[3] >= rc.min_area_px:
                reported.append(Track(tid, xywh, float(s)))
        return reported

    def _compensate_camera_motion(self, rgb: np.ndarray) -> None:
        """Move the live reference boxes (and the remembered lost tracks' boxes) by the image
        motion since the last frame (reference centres clipped to the image, sizes to
        (1e-3, 1]: the decoder takes references inside it)."""
        matrix = self._camera_motion.update(rgb)
        height, width = rgb.shape[:2]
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
        self._lost_ages = np.concatenate((self._lost_ages, np.zeros(len(dead), dtype=np.int64)))

    def _birth_ids(self, born_boxes: np.ndarray) -> list[int]:
        """Ids of this frame's births: a birth matched one to one (Hungarian on IoU, IoU ≥
        ``revive_iou``) to a remembered lost track takes its id back; the rest get new ids."""
        ids = [0] * len(born_boxes)
        if len(born_boxes) and self._lost_ids:
            overlap = numpy_iou_cxcywh(born_boxes.reshape(-1, 4), self._lost_boxes)
            rows, cols = linear_sum_assignment(-overlap)
            revived = [
                (r, c)
                for r, c in zip(rows, cols, strict=True)
                if overlap[r, c] >= self.runtime.revive_iou
            ]
            for r, c in revived:
                ids[r] = self._lost_ids[c]
            gone = {c for _, c in revived}
            self._keep_lost(np.array([c not in gone for c in range(len(self._lost_ids))], bool))
        for k, tid in enumerate(ids):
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
