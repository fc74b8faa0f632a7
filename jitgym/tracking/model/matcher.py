"""Hungarian matching of detection-query predictions to new ground-truth objects.

Cost (Deformable DETR / MOTR): ``C = w_cls C_focal + w_l1 ‖b - b̂‖₁ - w_giou GIoU(b, b̂)`` with
the focal class cost ``C_focal = α (1-p)^γ (-log p) - (1-α) p^γ (-log(1-p))``.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from torch import Tensor

from .box_ops import cxcywh_to_xyxy, pairwise_giou


def match_cost(
    logits: Tensor,
    boxes: Tensor,
    gt_boxes: Tensor,
    *,
    cls_weight: float = 2.0,
    l1_weight: float = 5.0,
    giou_weight: float = 2.0,
    alpha: float = 0.25,
    gamma: float = 2.0,
) -> Tensor:
    """Matching cost (Q, N) of predictions logits (Q,), boxes (Q, 4) against gt_boxes (N, 4),
    all boxes normalised cxcywh."""
    p = logits.sigmoid()
    neg = (1 - alpha) * p**gamma * -torch.log(1 - p + 1e-8)
    pos = alpha * (1 - p) ** gamma * -torch.log(p + 1e-8)
    cost_cls = (pos - neg)[:, None]
    cost_l1 = torch.cdist(boxes, gt_boxes, p=1)
    cost_giou = -pairwise_giou(cxcywh_to_xyxy(boxes), cxcywh_to_xyxy(gt_boxes))
    return cls_weight * cost_cls + l1_weight * cost_l1 + giou_weight * cost_giou


@torch.no_grad()
def hungarian_match(
    logits: Tensor, boxes: Tensor, gt_boxes: Tensor, **cost_kwargs: float
) -> tuple[Tensor, Tensor]:
    """Minimum-cost one-to-one assignment (``scipy.optimize.linear_sum_assignment``).

    logits (Q,), boxes (Q, 4), gt_boxes (N, 4). Returns (query indices (K,), gt indices (K,))
    as int64 tensors on the inputs' device, K = min(Q, N), sorted by gt index.
    """
    device = logits.device
    if gt_boxes.shape[0] == 0 or logits.shape[0] == 0:
        empty = torch.zeros(0, dtype=torch.long, device=device)
        return empty, empty.clone()
    cost = match_cost(logits.float(), boxes.float(), gt_boxes.float(), **cost_kwargs)
    cost_np = np.nan_to_num(cost.cpu().numpy(), nan=1e6, posinf=1e6, neginf=-1e6)
    rows, cols = linear_sum_assignment(cost_np)
    order = np.argsort(cols)
    q = torch.as_tensor(rows[order], dtype=torch.long, device=device)
    g = torch.as_tensor(cols[order], dtype=torch.long, device=device)
    return q, g
