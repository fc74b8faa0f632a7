"""Box conversions and overlaps of the network's training, on torch tensors. Boxes are ``(..., 4)``
tensors; "cxcywh" is centre x, centre y, width, height and "xyxy" is left, top, right, bottom, in
whatever unit the caller uses (normalised image units inside the model).

The numpy box operations (the run time's, the env's, the peers') are in :mod:`jitgym.types`.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = [
    "cxcywh_to_xyxy",
    "elementwise_giou",
    "elementwise_iou",
    "inverse_sigmoid",
    "pairwise_giou",
    "pairwise_iou",
    "xyxy_to_cxcywh",
]


def inverse_sigmoid(x: Tensor, eps: float = 1e-5) -> Tensor:
    """logit(x) with x clamped to [eps, 1 - eps]; same shape as ``x``."""
    x = x.clamp(eps, 1.0 - eps)
    return torch.log(x / (1.0 - x))


def cxcywh_to_xyxy(boxes: Tensor) -> Tensor:
    """(..., 4) cxcywh → (..., 4) xyxy."""
    cx, cy, w, h = boxes.unbind(-1)
    return torch.stack((cx - 0.5 * w, cy - 0.5 * h, cx + 0.5 * w, cy + 0.5 * h), dim=-1)


def xyxy_to_cxcywh(boxes: Tensor) -> Tensor:
    """(..., 4) xyxy → (..., 4) cxcywh."""
    x0, y0, x1, y1 = boxes.unbind(-1)
    return torch.stack((0.5 * (x0 + x1), 0.5 * (y0 + y1), x1 - x0, y1 - y0), dim=-1)


def _area(xyxy: Tensor) -> Tensor:
    return (xyxy[..., 2] - xyxy[..., 0]).clamp(min=0) * (xyxy[..., 3] - xyxy[..., 1]).clamp(min=0)


def pairwise_iou(a_xyxy: Tensor, b_xyxy: Tensor) -> tuple[Tensor, Tensor]:
    """IoU and union of every pair: a (N, 4), b (M, 4) xyxy → ((N, M), (N, M))."""
    area_a = _area(a_xyxy)
    area_b = _area(b_xyxy)
    lt = torch.maximum(a_xyxy[:, None, :2], b_xyxy[None, :, :2])
    rb = torch.minimum(a_xyxy[:, None, 2:], b_xyxy[None, :, 2:])
    wh = (rb - lt).clamp(min=0)
    inter = wh[..., 0] * wh[..., 1]
    union = area_a[:, None] + area_b[None, :] - inter
    return inter / union.clamp(min=1e-9), union


def pairwise_giou(a_xyxy: Tensor, b_xyxy: Tensor) -> Tensor:
    """Generalised IoU of every pair: a (N, 4), b (M, 4) xyxy → (N, M) in [-1, 1]."""
    iou, union = pairwise_iou(a_xyxy, b_xyxy)
    lt = torch.minimum(a_xyxy[:, None, :2], b_xyxy[None, :, :2])
    rb = torch.maximum(a_xyxy[:, None, 2:], b_xyxy[None, :, 2:])
    wh = (rb - lt).clamp(min=0)
    hull = (wh[..., 0] * wh[..., 1]).clamp(min=1e-9)
    # GIoU = IoU - |C \ (A ∪ B)| / |C|
    return iou - (hull - union) / hull


def elementwise_iou(a_xyxy: Tensor, b_xyxy: Tensor) -> Tensor:
    """IoU of matching rows: a, b (N, 4) xyxy → (N,)."""
    lt = torch.maximum(a_xyxy[:, :2], b_xyxy[:, :2])
    rb = torch.minimum(a_xyxy[:, 2:], b_xyxy[:, 2:])
    wh = (rb - lt).clamp(min=0)
    inter = wh[:, 0] * wh[:, 1]
    union = _area(a_xyxy) + _area(b_xyxy) - inter
    return inter / union.clamp(min=1e-9)


def elementwise_giou(a_xyxy: Tensor, b_xyxy: Tensor) -> Tensor:
    """GIoU of matching rows: a, b (N, 4) xyxy → (N,)."""
    lt = torch.maximum(a_xyxy[:, :2], b_xyxy[:, :2])
    rb = torch.minimum(a_xyxy[:, 2:], b_xyxy[:, 2:])
    wh = (rb - lt).clamp(min=0)
    inter = wh[:, 0] * wh[:, 1]
    union = (_area(a_xyxy) + _area(b_xyxy) - inter).clamp(min=1e-9)
    lt_c = torch.minimum(a_xyxy[:, :2], b_xyxy[:, :2])
    rb_c = torch.maximum(a_xyxy[:, 2:], b_xyxy[:, 2:])
    wh_c = (rb_c - lt_c).clamp(min=0)
    hull = (wh_c[:, 0] * wh_c[:, 1]).clamp(min=1e-9)
    return inter / union - (hull - union) / hull
