"""Query interaction between frames (MOTR's query interaction module).

Which queries become next frame's track queries:

* training (:func:`select_training_tracks`): the queries matched to a ground-truth object
  (track queries whose object is still present, and detection queries matched to new objects)
  whose last-layer box has IoU > ``keep_iou`` with it; each true track is dropped with
  probability ``drop_prob``; for each kept track, with probability ``false_track_prob``, the
  unmatched detection query overlapping it most is inserted as a false track (id -1, trained as
  background next frame).
* inference: decided by the runtime's birth / death rules (``runtime.py``).

In training the kept tracks' reference boxes are then perturbed with probability
``ref_noise_prob`` (:func:`perturb_track_boxes`): a shift shared by all tracks (a camera jerk)
plus per-track noise, so track queries learn to re-localise their object from where the previous
frame left them.

How kept queries are updated (:class:`QueryInteraction`): self-attention + FFN over the kept
queries' last decoder states ``h``, then a residual update of their content

    q' = LN(q + FFN_q(LN(h₂))),   h₂ = LN(h + SelfAttn(h)),

and the next reference box is the predicted box (detached).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .box_ops import cxcywh_to_xyxy, pairwise_iou
from .config import QIMConfig
from .layers import Attention, FeedForward


class QueryInteraction(nn.Module):
    """Update kept queries: hidden (B, K, d) last decoder states, content (B, K, d) the
    queries' decoder input content → next-frame content (B, K, d)."""

    def __init__(self, d_model: int, num_heads: int, ffn_dim: int, dropout: float) -> None:
        super().__init__()
        self.self_attn = Attention(d_model, num_heads, dropout=dropout)
        self.ffn = FeedForward(d_model, ffn_dim, dropout)
        self.norm1 = nn.LayerNorm(d_model)
        self.norm2 = nn.LayerNorm(d_model)
        self.ffn_content = FeedForward(d_model, ffn_dim, dropout)
        self.norm_content = nn.LayerNorm(d_model)

    def forward(self, hidden: Tensor, content: Tensor) -> Tensor:
        if hidden.shape[1] == 0:
            return content
        h = self.norm1(hidden + self.self_attn(hidden, hidden, hidden))
        h = self.norm2(h + self.ffn(h))
        return self.norm_content(content + self.ffn_content(h))


def select_training_tracks(
    matched_query: Tensor,
    matched_ids: Tensor,
    matched_iou: Tensor,
    unmatched_det: Tensor,
    pred_boxes: Tensor,
    cfg: QIMConfig,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, Tensor]:
    """Choose next frame's track queries in training.

    matched_query (K,) query indices matched to ground truth, matched_ids (K,) their object
    ids, matched_iou (K,) IoU of their predicted box with the ground truth; unmatched_det (U,)
    indices of unmatched detection queries; pred_boxes (Q, 4) last-layer boxes (cxcywh).
    Returns (query indices (P,), object ids (P,), -1 for false tracks). Random draws use
    ``generator`` on the CPU (the default generator when None).
    """
    device = matched_query.device
    keep = matched_iou > cfg.keep_iou
    if cfg.drop_prob > 0 and keep.any():
        survive = torch.rand(keep.shape, generator=generator) >= cfg.drop_prob
        keep = keep & survive.to(device)
    queries = matched_query[keep]
    ids = matched_ids[keep]
    if cfg.false_track_prob <= 0 or queries.numel() == 0 or unmatched_det.numel() == 0:
        return queries, ids
    chosen = torch.rand(queries.shape, generator=generator) < cfg.false_track_prob
    selected = queries[chosen.to(device)]
    if selected.numel() == 0:
        return queries, ids
    if selected.numel() >= unmatched_det.numel():
        fp = unmatched_det
    else:
        iou, _ = pairwise_iou(
            cxcywh_to_xyxy(pred_boxes[unmatched_det]), cxcywh_to_xyxy(pred_boxes[selected])
        )  # (U, S)
        fp = unmatched_det[torch.unique(iou.argmax(0))]
    fp_ids = torch.full((fp.numel(),), -1, dtype=ids.dtype, device=device)
    return torch.cat((queries, fp)), torch.cat((ids, fp_ids))


def perturb_track_boxes(
    boxes: Tensor, cfg: QIMConfig, generator: torch.Generator | None = None
) -> Tensor:
    """Training noise on track reference boxes (M, 4) normalised cxcywh → (M, 4).

    With probability ``cfg.ref_noise_prob``: every centre moves by one shared shift, uniform in
    ``±cfg.ref_shift`` times the tracks' median width (x) and height (y), plus its own Gaussian
    noise of ``cfg.ref_jitter`` times its size; sizes scale by ``exp(N(0, cfg.ref_jitter))``.
    Centres are clamped into the image, sizes into (1e-3, 1]. Otherwise ``boxes`` unchanged.
    """
    m = boxes.shape[0]
    if m == 0 or cfg.ref_noise_prob <= 0:
        return boxes
    if float(torch.rand((), generator=generator)) >= cfg.ref_noise_prob:
        return boxes
    device = boxes.device
    wh = boxes[:, 2:]
    shared = (torch.rand(2, generator=generator) * 2 - 1).to(device) * cfg.ref_shift
    shared = shared * wh.median(dim=0).values
    own = torch.randn(m, 2, generator=generator).to(device) * cfg.ref_jitter * wh
    scale = torch.exp(torch.randn(m, 2, generator=generator).to(device) * cfg.ref_jitter)
    centre = (boxes[:, :2] + shared + own).clamp(1e-3, 1 - 1e-3)
    size = (wh * scale).clamp(1e-3, 1.0)
    return torch.cat((centre, size), dim=-1)
