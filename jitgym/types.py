"""The records passed between layers and the numpy box operations they share.

Nothing here imports from the rest of :mod:`jitgym`, so every layer may import it (sensors
produce :class:`CameraPose` and :class:`PersonGroundTruth`, the env builds a :class:`Frame`,
perception backends and trackers return :class:`Track` objects; perception, planning, the env
and the trackers measure overlaps with :func:`iou_cxcywh`, :func:`iou_xywh` or :func:`box_iou`).

Boxes are numpy arrays in any common unit (pixels, or image-normalised inside the tracker):
``xywh`` is top-left x, top-left y, width, height; ``cxcywh`` is centre x, centre y, width,
height; ``xyxy`` is left, top, right, bottom. The torch box operations of the network's training
live in :mod:`jitgym.tracking.model.box_ops`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "CameraPose",
    "Frame",
    "PersonGroundTruth",
    "Track",
    "box_iou",
    "center_distance_cxcywh",
    "iou_cxcywh",
    "iou_xywh",
    "xywh_to_cxcywh",
    "xywh_to_xyxy",
]


# ---- records ---------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Track:
    """One tracked object in one frame.

    id: identity, unique within the tracker instance that produced it (1-based, never reused).
    box_xywh_px: (4,) float32, top-left x, top-left y, width, height in pixels of the image
    passed to ``update``; stored read-only.
    score: confidence in [0, 1].
    """

    id: int
    box_xywh_px: np.ndarray
    score: float

    def __post_init__(self) -> None:
        box = np.array(self.box_xywh_px, dtype=np.float32).reshape(-1)
        if box.shape != (4,):
            raise ValueError(f"box_xywh_px must have 4 values, got shape {box.shape}")
        box.setflags(write=False)
        object.__setattr__(self, "box_xywh_px", box)
        object.__setattr__(self, "id", int(self.id))
        object.__setattr__(self, "score", float(self.score))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Track):
            return NotImplemented
        return (
            self.id == other.id
            and self.score == other.score
            and bool(np.array_equal(self.box_xywh_px, other.box_xywh_px))
        )

    def __hash__(self) -> int:
        return hash((self.id, self.score, self.box_xywh_px.tobytes()))


@dataclass(frozen=True)
class CameraPose:
    """Lens position (3,) world and rotation (3, 3) world←optical."""

    position: np.ndarray
    rotation: np.ndarray


@dataclass(frozen=True)
class PersonGroundTruth:
    """Per-person truth for one frame.

    ``visible_box``: bbox of the person's pixels in the segmentation mask (None if none visible).
    ``full_box``: bbox of the unoccluded silhouette (may extend past the image; None if behind).
    ``box3d``: bbox of the projected 3-D box corners (None if any corner is behind the camera).
    ``visibility``: visible pixels / silhouette pixels (0 when not seen), as MOTChallenge marks it.
    """

    body_id: int
    role: str
    visible_box: np.ndarray | None
    full_box: np.ndarray | None
    box3d: np.ndarray | None
    visibility: float
    depth_m: float


@dataclass(frozen=True)
class Frame:
    """What a perception backend may look at for one step.

    ``rgb``: uint8 (H, W, 3) onboard image, or None when the backend does not need one.
    ``ground_truth``: per-person truth (only the oracle may read it).
    """

    time_s: float
    rgb: np.ndarray | None
    camera_pose: CameraPose
    ground_truth: list[PersonGroundTruth] | None


# ---- box operations --------------------------------------------------------------------------
def xywh_to_xyxy(box_xywh: np.ndarray) -> np.ndarray:
    """(N, 4) ``xywh`` -> (N, 4) ``xyxy``; same dtype and unit as the input."""
    box = np.asarray(box_xywh)
    return np.concatenate([box[:, :2], box[:, :2] + box[:, 2:4]], axis=1)


def xywh_to_cxcywh(box_xywh: np.ndarray) -> np.ndarray:
    """(N, 4) ``xywh`` -> (N, 4) ``cxcywh``; same dtype and unit as the input."""
    box = np.asarray(box_xywh)
    return np.concatenate([box[:, :2] + 0.5 * box[:, 2:4], box[:, 2:4]], axis=1)


def _iou(
    a0: np.ndarray,
    a1: np.ndarray,
    a_wh: np.ndarray,
    b0: np.ndarray,
    b1: np.ndarray,
    b_wh: np.ndarray,
) -> np.ndarray:
    """IoU (N, M) of boxes given by their corners a0, a1 (N, 2), b0, b1 (M, 2) and sizes a_wh
    (N, 2), b_wh (M, 2): the one IoU every box format goes through. Areas are width × height
    (not corner differences), and a union under 1e-12 counts as 1e-12."""
    wh = np.clip(np.minimum(a1[:, None], b1[None]) - np.maximum(a0[:, None], b0[None]), 0, None)
    inter = wh[..., 0] * wh[..., 1]
    union = (a_wh[:, 0] * a_wh[:, 1])[:, None] + b_wh[:, 0] * b_wh[:, 1] - inter
    return inter / np.maximum(union, 1e-12)


def iou_cxcywh(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU (N, M) of ``cxcywh`` boxes a (N, 4) and b (M, 4)."""
    ah, bh = 0.5 * a[:, 2:], 0.5 * b[:, 2:]
    return _iou(a[:, :2] - ah, a[:, :2] + ah, a[:, 2:], b[:, :2] - bh, b[:, :2] + bh, b[:, 2:])


def iou_xywh(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU (N, M) of ``xywh`` boxes a (N, 4) and b (M, 4)."""
    return _iou(a[:, :2], a[:, :2] + a[:, 2:], a[:, 2:], b[:, :2], b[:, :2] + b[:, 2:], b[:, 2:])


_PAIR_IOU: dict = {}  # dtype -> the compiled scalar kernel, built on the first pair of it


def _pair_iou_kernel(dtype: np.dtype):
    """:func:`_iou` for one pair of ``xywh`` boxes of one float dtype, compiled with numba on
    first use (importing this module does not import numba): the same operations in the same
    order in the same dtype (numba keeps float32 arithmetic in float32 as numpy does, and the
    clip's 0 and the union's floor 1e-12 are constants of that dtype, as numpy's weak python
    scalars are), with numpy's NaN propagation in the minimum, maximum and clip: the same bits."""
    kernel = _PAIR_IOU.get(dtype)
    if kernel is None:
        import numba

        zero, eps = dtype.type(0.0), dtype.type(1e-12)

        @numba.njit(nogil=True)
        def pair_iou(a, b):  # pragma: no cover - compiled
            ax, ay, aw, ah = a[0], a[1], a[2], a[3]
            bx, by, bw, bh = b[0], b[1], b[2], b[3]
            ax1, ay1, bx1, by1 = ax + aw, ay + ah, bx + bw, by + bh
            x0 = ax if (ax > bx or ax != ax) else bx
            y0 = ay if (ay > by or ay != ay) else by
            x1 = ax1 if (ax1 < bx1 or ax1 != ax1) else bx1
            y1 = ay1 if (ay1 < by1 or ay1 != ay1) else by1
            w = x1 - x0
            h = y1 - y0
            w = w if (w > zero or w != w) else zero
            h = h if (h > zero or h != h) else zero
            inter = w * h
            union = aw * ah + bw * bh - inter
            return inter / (union if (union > eps or union != union) else eps)

        kernel = _PAIR_IOU[dtype] = pair_iou
    return kernel


_PAIR_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))


def box_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two ``xywh`` boxes (4,): :func:`iou_xywh` of the pair, to the bit.

    Two float32 or two float64 boxes (what the env, the oracle and the target lock pass, several
    times per step) take a compiled scalar kernel of the same arithmetic (about 1 µs instead of
    the pairwise call's tens); any other input (lists, integers, mixed dtypes) takes
    :func:`iou_xywh` itself."""
    a = np.asarray(a)
    b = np.asarray(b)
    kernel = _PAIR_IOU.get(a.dtype)
    if kernel is None and a.dtype in _PAIR_DTYPES:
        kernel = _pair_iou_kernel(a.dtype)
    if kernel is not None and b.dtype == a.dtype and a.shape == (4,) and b.shape == (4,):
        return float(kernel(a, b))
    return float(iou_xywh(a.reshape(1, 4), b.reshape(1, 4))[0, 0])


def center_distance_cxcywh(a: np.ndarray, b: np.ndarray, aspect: float = 1.0) -> np.ndarray:
    """Centre distance (N, M) of ``cxcywh`` boxes a (N, 4) and b (M, 4) in units of the larger
    box's size ``sqrt(w h)``; ``aspect`` is the image width / height when the boxes are
    normalised to [0, 1] on both axes (so that distances are measured in pixels' proportions)."""
    dx = (a[:, None, 0] - b[None, :, 0]) * aspect
    dy = a[:, None, 1] - b[None, :, 1]
    area = np.maximum((a[:, 2] * a[:, 3])[:, None], (b[:, 2] * b[:, 3])[None, :]) * aspect
    return np.hypot(dx, dy) / np.sqrt(np.maximum(area, 1e-12))
