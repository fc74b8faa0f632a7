"""Hungarian matching, focal / box losses, drift weights and the clip criterion."""

from __future__ import annotations

import dataclasses
import math

import pytest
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


def test_soft_targets_give_the_quality_focal_loss() -> None:
    logits = torch.tensor([0.3, -0.4])
    targets = torch.tensor([0.6, 0.0])
    alpha, gamma = 0.25, 2.0
    expected = 0.0
    for x, t in zip(logits.tolist(), targets.tolist(), strict=True):
        p = 1 / (1 + math.exp(-x))
        ce = -(t * math.log(p) + (1 - t) * math.log(1 - p))
        expected += (alpha if t > 0 else 1 - alpha) * abs(t - p) ** gamma * ce
    assert abs(float(sigmoid_focal_loss(logits, targets, alpha, gamma)) - expected) < 1e-6
    # The loss is smallest where the score equals the target quality.
    grid = torch.linspace(-3, 3, 601)
    losses = torch.stack([sigmoid_focal_loss(g[None], torch.tensor([0.6])) for g in grid])
    assert abs(float(grid[losses.argmin()].sigmoid()) - 0.6) < 0.01


def test_track_query_target_is_its_quality(monkeypatch) -> None:
    import jitgym.tracking.model.losses as losses_mod
    from jitgym.tracking.model.config import motr_baseline
    from jitgym.tracking.model.model import FrameOutput

    gt = torch.tensor([[0.5, 0.5, 0.2, 0.2]])
    # Detection query 0 is empty; track query 1 (object 4) sits half a box to the right:
    # IoU = 0.1 · 0.2 / (2 · 0.04 − 0.02) = 1/3 → target min(IoU / 0.5, 1) = 2/3.
    boxes = torch.tensor([[[0.1, 0.1, 0.05, 0.05], [0.6, 0.5, 0.2, 0.2]]])
    out = FrameOutput(
        torch.zeros(1, 2),
        boxes,
        torch.zeros(2, 8),
        torch.zeros(2, 8),
        1,
        boxes[0, :1],
        None,
        None,
        None,
        None,
    )
    seen = []
    original = losses_mod.sigmoid_focal_loss

    def spy(logits, targets, *args):
        seen.append(targets.clone())
        return original(logits, targets, *args)

    monkeypatch.setattr(losses_mod, "sigmoid_focal_loss", spy)
    monkeypatch.setattr(losses_mod, "heatmap_loss", lambda heat, b: torch.zeros(()))
    targets = losses_mod.FrameTargets(gt, torch.tensor([4]), torch.ones(1))
    losses_mod.ClipCriterion(motr_baseline()).frame_loss(out, targets, torch.tensor([4]))
    torch.testing.assert_close(seen[0], torch.tensor([0.0, 2.0 / 3.0]))
    hard = motr_baseline().replace(
        loss=dataclasses.replace(motr_baseline().loss, track_quality_iou=0.0)
    )
    losses_mod.ClipCriterion(hard).frame_loss(out, targets, torch.tensor([4]))
    torch.testing.assert_close(seen[1], torch.tensor([0.0, 1.0]))


def test_mean_one_drift_weights_keep_the_ratios_and_average_one() -> None:
    from jitgym.tracking.model.clip_forward import clip_targets
    from jitgym.tracking.model.config import jittrack

    w, h = jittrack().model.image_wh
    # object 1 still, object 2 moves its own size per frame (W = 2), object 3 new in frame 1
    clip = [
        {"boxes": [[0.5, 0.5, 10 / w, 10 / h], [0.2, 0.2, 10 / w, 10 / h]], "ids": [1, 2]},
        {
            "boxes": [
                [0.5, 0.5, 10 / w, 10 / h],
                [0.2 + 10 / w, 0.2, 10 / w, 10 / h],
                [0.8, 0.8, 0.1, 0.1],
            ],
            "ids": [1, 2, 3],
        },
    ]
    plain = clip_targets(clip, jittrack(), torch.device("cpu"))
    torch.testing.assert_close(
        torch.cat([t.drift for t in plain]), torch.tensor([1.0, 1.0, 1.0, 2.0, 1.0])
    )
    cfg = jittrack()
    cfg = cfg.replace(loss=dataclasses.replace(cfg.loss, drift_mean_one=True))
    mean_one = clip_targets(clip, cfg, torch.device("cpu"))
    torch.testing.assert_close(
        torch.cat([t.drift for t in mean_one]), torch.tensor([1.0, 1.0, 1.0, 2.0, 1.0]) / 1.2
    )
    # an empty clip stays empty; the switch is checked
    assert clip_targets([{"boxes": [], "ids": []}], cfg, torch.device("cpu"))[0].drift.numel() == 0
    with pytest.raises(ValueError, match="drift_mean_one=1 must be a bool"):
        dataclasses.replace(cfg.loss, drift_mean_one=1)
