"""Training losses of a clip (MOTR's ClipMatcher with JitTrack's objective).

Label assignment per frame and decoder layer: a track query keeps its identity (target = its
object's box; background if the object left or the track is a false one); new objects (not
held by any track query) are matched by the Hungarian algorithm to the detection queries.
A track query's classification target is quality-aware, ``min(IoU / q, 1)`` with
``q = LossConfig.track_quality_iou`` (its box's IoU with its object, detached), so its score
says whether it still sits on its object.

Objective (collective average over the clip: per-frame sums divided by the number of supervised
objects in the clip, ``N_obj = Σ_t N_t``), summed over decoder layers:

    L = L_drift + w_nuc L_nuc + w_dn L_dn + w_hm L_hm
    L_drift = w_cls L_focal + W_drift (w_l1 L_l1 + w_giou L_giou)     (per-object W_drift)
    L_nuc = mean over frames with track queries of ‖B_m‖_*
    L_dn = 1/K Σ_i ‖b_i - b_i^gt‖²₂ over the K denoising queries of the clip (every layer)
    L_hm = CenterNet heatmap loss / N_obj

``W_drift = 1 + α min(d / s, cap)`` (``LossConfig.drift_alpha``, ``drift_cap``) with ``d`` the
pixel displacement of the object's centre since the previous clip frame and ``s = sqrt(w h)``
its pixel size; 1 for objects new in the clip and when ``drift_loss`` is off.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor

from .box_ops import cxcywh_to_xyxy, elementwise_giou, elementwise_iou
from .config import TrackerConfig
from .denoising import DenoisingQueries, denoising_loss_sum
from .heatmap import heatmap_loss
from .mar import nuclear_norm_loss
from .matcher import hungarian_match
from .model import FrameOutput

LOSS_NAMES = (
    "loss_cls", "loss_bbox", "loss_giou", "loss_heatmap", "loss_dn", "loss_nuc", "loss_free",
)  # fmt: skip
"""Keys of the component losses in the dict :meth:`ClipCriterion.combine` returns (plus
``"loss"``, the weighted total, and diagnostics ``num_objects``, ``num_matched``)."""


def sigmoid_focal_loss(
    logits: Tensor, targets: Tensor, alpha: float = 0.25, gamma: float = 2.0
) -> Tensor:
    """Summed sigmoid focal loss; logits, targets (same shape, targets in [0, 1]) → scalar.

    Hard targets give the focal loss of RetinaNet, ``α_t (1 - p_t)^γ CE``. Soft targets (the
    quality-aware track scores) give the quality focal loss of GFL, ``|t - p|^γ CE(p, t)``, with
    ``α`` on the positives (t > 0) and ``1 - α`` on the negatives; both agree on t ∈ {0, 1}.
    """
    p = logits.sigmoid()
    ce = F.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    loss = ce * (targets - p).abs() ** gamma
    if alpha >= 0:
        loss = torch.where(targets > 0, alpha, 1 - alpha) * loss
    return loss.sum()


def drift_weights(
    prev_boxes: Tensor | None,
    prev_ids: Tensor | None,
    boxes: Tensor,
    ids: Tensor,
    image_wh: tuple[int, int],
    alpha: float,
    cap: float,
) -> Tensor:
    """W_drift (N,) of the objects of a frame.

    boxes (N, 4) normalised cxcywh with ids (N,); prev_boxes (P, 4) / prev_ids (P,) of the
    previous clip frame or None. ``W = 1 + α min(‖Δc‖_px / sqrt(w_px h_px), cap)``; 1 where the
    object is absent from the previous frame.
    """
    weights = torch.ones(boxes.shape[0], dtype=boxes.dtype, device=boxes.device)
    if prev_boxes is None or prev_ids is None or boxes.shape[0] == 0 or prev_ids.numel() == 0:
        return weights
    match = ids[:, None] == prev_ids[None, :]  # (N, P)
    present = match.any(1)
    if not present.any():
        return weights
    prev_idx = match.float().argmax(1)
    scale = boxes.new_tensor(image_wh)
    disp = ((boxes[:, :2] - prev_boxes[prev_idx, :2]) * scale).norm(dim=-1)
    size = (boxes[:, 2:] * scale).prod(-1).clamp(min=1e-6).sqrt()
    w = 1.0 + alpha * (disp / size).clamp(max=cap)
    return torch.where(present, w, weights)


@dataclass
class FrameTargets:
    """Ground truth of one frame: boxes (N, 4) normalised cxcywh, ids (N,) int64, drift
    weights (N,) (ones when the drift loss is off)."""

    boxes: Tensor
    ids: Tensor
    drift: Tensor


@dataclass
class FrameMatch:
    """Last-layer assignment of one frame, used by QIM.

    query (K,) indices into ``[det, track]``, gt (K,) indices into the frame's objects, iou (K,)
    IoU of the predicted box with its object; unmatched_det (U,) detection queries left over.
    """

    query: Tensor
    gt: Tensor
    iou: Tensor
    unmatched_det: Tensor


@dataclass
class FrameLoss:
    """Unnormalised per-frame loss sums (see :meth:`ClipCriterion.combine`)."""

    sums: dict[str, Tensor]
    num_objects: int
    num_dn: int
    has_tracks: bool
    match: FrameMatch = field(repr=False)
    free: bool = False
    """A track-free decoding's detection loss (``LossConfig.free_det_weight``): its class,
    L1 and GIoU sums go to ``loss_free`` only."""


class ClipCriterion:
    """Per-frame label assignment and losses, combined into the clip's loss dict."""

    def __init__(self, config: TrackerConfig) -> None:
        self.config = config

    def _cost_kwargs(self) -> dict[str, float]:
        lc = self.config.loss
        return {
            "cls_weight": lc.cls_weight,
            "l1_weight": lc.l1_weight,
            "giou_weight": lc.giou_weight,
            "alpha": lc.focal_alpha,
            "gamma": lc.focal_gamma,
        }

    def frame_loss(
        self,
        out: FrameOutput,
        targets: FrameTargets,
        track_ids: Tensor,
        dn: DenoisingQueries | None = None,
        free: bool = False,
    ) -> FrameLoss:
        """Losses of one frame.

        out: the frame's :class:`FrameOutput`; targets: its ground truth; track_ids (M,) object
        id of each track query (-1 for a false track); dn: the frame's denoising queries.
        free: ``out`` is a second, track-free decoding of a frame whose main decoding is scored
        separately; only its detection terms are computed (no heatmap, denoising or
        nuclear-norm term, which the main decoding carries).
        """
        if free and (track_ids.numel() or dn is not None or out.num_tracks):
            raise ValueError("a free (track-free) frame loss takes no track or denoising queries")
        lc = self.config.loss
        device = out.logits.device
        n_det = out.num_det
        gt_boxes, gt_ids = targets.boxes, targets.ids
        id_to_gt = {int(i): j for j, i in enumerate(gt_ids.tolist())}
        track_q, track_g = [], []
        for m, tid in enumerate(track_ids.tolist()):
            if tid >= 0 and tid in id_to_gt:
                track_q.append(n_det + m)
                track_g.append(id_to_gt[tid])
        tracked = set(track_g)
        new_gt = torch.tensor(
            [j for j in range(gt_boxes.shape[0]) if j not in tracked],
            dtype=torch.long,
            device=device,
        )
        track_q_t = torch.tensor(track_q, dtype=torch.long, device=device)
        track_g_t = torch.tensor(track_g, dtype=torch.long, device=device)

        zero = out.logits.sum() * 0.0
        sums = {name: zero for name in LOSS_NAMES}
        num_layers = out.logits.shape[0]
        match = None
        for layer in range(num_layers):
            logits, boxes = out.logits[layer], out.boxes[layer]
            det_q, det_g = hungarian_match(
                logits[:n_det], boxes[:n_det], gt_boxes[new_gt], **self._cost_kwargs()
            )
            q = torch.cat((det_q, track_q_t))
            g = torch.cat((new_gt[det_g], track_g_t))
            cls_target = torch.zeros_like(logits)
            cls_target[q] = 1.0
            if lc.track_quality_iou > 0 and track_q_t.numel():
                with torch.no_grad():
                    t_iou = elementwise_iou(
                        cxcywh_to_xyxy(boxes[track_q_t]), cxcywh_to_xyxy(gt_boxes[track_g_t])
                    )
                cls_target[track_q_t] = (t_iou / lc.track_quality_iou).clamp(0.0, 1.0)
            sums["loss_cls"] = sums["loss_cls"] + sigmoid_focal_loss(
                logits, cls_target, lc.focal_alpha, lc.focal_gamma
            )
            if q.numel():
                w = targets.drift[g]
                pred_xyxy = cxcywh_to_xyxy(boxes[q])
                gt_xyxy = cxcywh_to_xyxy(gt_boxes[g])
                l1 = (boxes[q] - gt_boxes[g]).abs().sum(-1)
                giou = 1.0 - elementwise_giou(pred_xyxy, gt_xyxy)
                sums["loss_bbox"] = sums["loss_bbox"] + (w * l1).sum()
                sums["loss_giou"] = sums["loss_giou"] + (w * giou).sum()
            if dn is not None and out.dn_boxes is not None:
                sums["loss_dn"] = sums["loss_dn"] + denoising_loss_sum(
                    out.dn_boxes[layer], dn.targets
                )
            if layer == num_layers - 1:
                with torch.no_grad():
                    iou = elementwise_iou(cxcywh_to_xyxy(boxes[q]), cxcywh_to_xyxy(gt_boxes[g]))
                used = torch.zeros(n_det, dtype=torch.bool, device=device)
                used[det_q] = True
                match = FrameMatch(q, g, iou, torch.nonzero(~used).flatten())
        if match is None:  # unreachable: ModelConfig requires dec_layers >= 1
            raise RuntimeError("frame output has no decoder layers")
        if free:
            sums["loss_free"] = (
                lc.cls_weight * sums.pop("loss_cls")
                + lc.l1_weight * sums.pop("loss_bbox")
                + lc.giou_weight * sums.pop("loss_giou")
            )
            sums.update(loss_cls=zero, loss_bbox=zero, loss_giou=zero)
            return FrameLoss(sums, int(gt_boxes.shape[0]), 0, False, match, free=True)
        sums["loss_heatmap"] = heatmap_loss(out.heatmap, gt_boxes)
        has_tracks = out.motion_bias is not None and out.motion_bias.shape[0] > 0
        if has_tracks:
            sums["loss_nuc"] = nuclear_norm_loss(out.motion_bias)
        return FrameLoss(
            sums, int(gt_boxes.shape[0]), dn.num_queries if dn else 0, has_tracks, match
        )

    def combine(self, frames: list[FrameLoss]) -> dict[str, Tensor]:
        """Collective average over the clip and the weighted total ``"loss"``."""
        if not frames:
            raise ValueError("combine needs at least one frame loss")
        lc = self.config.loss
        main = [f for f in frames if not f.free]
        if not main:
            raise ValueError("combine needs the main decoding of at least one frame")
        n_obj = max(sum(f.num_objects for f in main), 1)
        n_free = max(sum(f.num_objects for f in frames if f.free), 1)
        n_dn = max(sum(f.num_dn for f in main), 1)
        n_track_frames = max(sum(f.has_tracks for f in main), 1)
        total = {name: sum(f.sums[name] for f in frames) for name in LOSS_NAMES}
        out = {
            "loss_cls": total["loss_cls"] / n_obj,
            "loss_bbox": total["loss_bbox"] / n_obj,
            "loss_giou": total["loss_giou"] / n_obj,
            "loss_heatmap": total["loss_heatmap"] / n_obj,
            "loss_dn": total["loss_dn"] / n_dn,
            "loss_nuc": total["loss_nuc"] / n_track_frames,
            "loss_free": total["loss_free"] / n_free,
        }
        out["loss"] = (
            lc.cls_weight * out["loss_cls"]
            + lc.l1_weight * out["loss_bbox"]
            + lc.giou_weight * out["loss_giou"]
            + lc.heatmap_weight * out["loss_heatmap"]
            + lc.dn_weight * out["loss_dn"]
            + lc.nuc_weight * out["loss_nuc"]
            + lc.free_det_weight * out["loss_free"]
        )
        ref = out["loss"]
        out["num_objects"] = ref.new_tensor(float(sum(f.num_objects for f in main)))
        out["num_matched"] = ref.new_tensor(float(sum(f.match.query.numel() for f in main)))
        return out
