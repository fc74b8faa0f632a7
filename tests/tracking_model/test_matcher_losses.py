"""Hungarian matching, focal / box losses, drift weights and the clip criterion."""

from __future__ import annotations

import math

import torch

from jitgym.tracking.model.box_ops import cxcywh_to_xyxy, elementwise_giou, pairwise_giou
from jitgym.tracking.model.losses import drift_weights, sigmoid_focal_loss
from jitgym.tracking.model.matcher import hungarian_match


def test_hungarian_picks_the_obvious_assignment() -> None:
    gt = torch.tensor([[0.2, 0.2, 0.1, 0.1], [0.7, 0.6, 0.2, 0.3]])
    boxes = torch.tensor(
        [
            [0.71, 0.6, 0.2, 0.3],  # ≈ gt 1
            [0.5, 0.5, 0.1, 0.1],  # nothing
            [0.2, 0.21, 0.1, 0.1],  # ≈ gt 0
        ]
    )
    logits = torch.zeros(3)
    q, g = hungarian_match(logits, boxes, gt)
    assert q.tolist() == [2, 0] and g.tolist() == [0, 1]
    # Identical boxes: the more confident query wins.
    q, _ = hungarian_match(torch.tensor([-3.0, 3.0]), gt[:1].repeat(2, 1), gt[:1])
    assert q.tolist() == [1]
    q, g = hungarian_match(logits, boxes, gt[:0])
    assert q.numel() == 0 and g.numel() == 0


def test_focal_loss_matches_its_definition() -> None:
    logits = torch.tensor([2.0, -1.0, 0.5])
    targets = torch.tensor([1.0, 0.0, 0.0])
    alpha, gamma = 0.25, 2.0
    expected = 0.0
    for x, t in zip(logits.tolist(), targets.tolist(), strict=True):
        p = 1 / (1 + math.exp(-x))
        p_t = p if t else 1 - p
        a_t = alpha if t else 1 - alpha
        expected += -a_t * (1 - p_t) ** gamma * math.log(p_t)
    assert abs(float(sigmoid_focal_loss(logits, targets, alpha, gamma)) - expected) < 1e-6


def test_giou_on_hand_boxes() -> None:
    a = cxcywh_to_xyxy(torch.tensor([[0.5, 0.5, 0.2, 0.2]]))
    b = cxcywh_to_xyxy(torch.tensor([[0.7, 0.5, 0.2, 0.2]]))  # touching: IoU 0, hull = union
    torch.testing.assert_close(elementwise_giou(a, a), torch.tensor([1.0]))
    torch.testing.assert_close(elementwise_giou(a, b), torch.tensor([0.0]), atol=1e-6, rtol=0)
    far = cxcywh_to_xyxy(torch.tensor([[0.9, 0.5, 0.2, 0.2]]))  # gap of 0.2: GIoU = -1/3
    torch.testing.assert_close(pairwise_giou(a, far), torch.tensor([[-1.0 / 3.0]]))


def test_drift_weight_grows_with_displacement_relative_to_size() -> None:
    wh = (200, 100)
    prev = torch.tensor([[0.5, 0.5, 0.1, 0.2], [0.2, 0.2, 0.1, 0.2]])
    # object 7 moved 20 px right (size sqrt(20·20) = 20 px → d/s = 1); object 8 is new
    now = torch.tensor([[0.6, 0.5, 0.1, 0.2], [0.3, 0.3, 0.1, 0.2]])
    w = drift_weights(prev, torch.tensor([7, 9]), now, torch.tensor([7, 8]), wh, 1.0, 2.0)
    torch.testing.assert_close(w, torch.tensor([2.0, 1.0]))
    far = now.clone()
    far[0, 0] = 0.9  # 80 px: d/s = 4, capped at 2
    w = drift_weights(prev, torch.tensor([7, 9]), far, torch.tensor([7, 8]), wh, 0.5, 2.0)
    torch.testing.assert_close(w, torch.tensor([2.0, 1.0]))
    assert torch.equal(
        drift_weights(None, None, now, torch.tensor([7, 8]), wh, 1, 2), torch.ones(2)
    )
