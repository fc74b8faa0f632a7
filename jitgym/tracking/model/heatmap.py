"""CenterNet-style dense centre heatmap at stride 4 (or 8, ``ModelConfig.heatmap_stride``).

People in the synthetic frames are 3–17 px wide and 7–32 px tall (10th–90th percentile at
256×144): at stride 8 two neighbours often share a cell, at stride 4 they rarely do (CenterNet's
own stride).

It serves twice: its top-K peaks seed the detection-query reference boxes (mixed query
selection), and its probabilities weight the encoder features into the spatial prior ``H_t`` of
motion-aware rectification. It is trained by its own loss (penalty-reduced focal loss on a
Gaussian-splatted centre map, L1 on log box size and sub-cell offset at object centres).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .backbone import ConvNormAct

_HEAT_PRIOR = 0.1  # CenterNet initialises the heatmap logits to a 0.1 probability


@dataclass
class HeatmapOutput:
    """Dense predictions on the heatmap grid (h = H/s rows, w = W/s columns, s the stride).

    logits: (B, 1, h, w) centre-heatmap logits.
    log_size: (B, 2, h, w) log of box (w, h) in normalised image units.
    offset: (B, 2, h, w) sub-cell centre offset in cells, in [0, 1].
    features: (B, C, H/8, W/8) the fused stride-8 features (the decoder's fine memory).
    """

    logits: Tensor
    log_size: Tensor
    offset: Tensor
    features: Tensor

    def frame(self, t: int) -> HeatmapOutput:
        """The slice of frame ``t`` (batch dim kept, size 1)."""
        return HeatmapOutput(
            self.logits[t : t + 1],
            self.log_size[t : t + 1],
            self.offset[t : t + 1],
            self.features[t : t + 1],
        )


class CenterHead(nn.Module):
    """FPN-lite fusion of the CNN maps with the upsampled stride-16 encoder map, then 1×1
    heads. Inputs f4 (B, c4, h4, w4), f8 (B, c8, h8, w8), f16 (B, d, h16, w16) →
    :class:`HeatmapOutput` at ``stride`` 4 (one more lateral + fusion step on f4) or 8."""

    def __init__(self, c4: int, c8: int, d_model: int, hidden: int, stride: int = 4) -> None:
        super().__init__()
        if stride not in (4, 8):
            raise ValueError(f"heatmap stride must be 4 or 8, got {stride!r}")
        self.stride = stride
        self.lateral = nn.Conv2d(c8, d_model, 1)
        self.fuse = ConvNormAct(d_model, hidden)
        head_dim = hidden
        if stride == 4:
            head_dim = max(hidden * 2 // 3, 16)
            self.lateral4 = nn.Conv2d(c4, head_dim, 1)
            self.reduce8 = nn.Conv2d(hidden, head_dim, 1)
            self.fuse4 = ConvNormAct(head_dim, head_dim)
        self.heat = nn.Conv2d(head_dim, 1, 1)
        self.size = nn.Conv2d(head_dim, 2, 1)
        self.offset = nn.Conv2d(head_dim, 2, 1)
        nn.init.constant_(self.heat.bias, -math.log((1 - _HEAT_PRIOR) / _HEAT_PRIOR))
        nn.init.zeros_(self.size.weight)
        nn.init.constant_(self.size.bias, math.log(0.1))
        nn.init.zeros_(self.offset.weight)
        nn.init.zeros_(self.offset.bias)

    def forward(self, f4: Tensor, f8: Tensor, f16: Tensor) -> HeatmapOutput:
        up = F.interpolate(f16, size=f8.shape[-2:], mode="nearest")
        x8 = self.fuse(self.lateral(f8) + up)
        x = x8
        if self.stride == 4:
            up8 = F.interpolate(self.reduce8(x8), size=f4.shape[-2:], mode="nearest")
            x = self.fuse4(self.lateral4(f4) + up8)
        return HeatmapOutput(self.heat(x), self.size(x), self.offset(x).sigmoid(), x8)


def topk_boxes(out: HeatmapOutput, k: int) -> tuple[Tensor, Tensor]:
    """Boxes of the ``k`` best heatmap cells, local maxima (3×3) first.

    Returns boxes (B, k, 4) normalised cxcywh and scores (B, k) in [0, 1], best first.
    """
    heat = out.logits.sigmoid()  # (B, 1, h, w)
    b, _, h, w = heat.shape
    peak = heat == F.max_pool2d(heat, 3, stride=1, padding=1)
    rank = torch.where(peak, heat, heat - 1.0).flatten(1)  # non-peaks after every peak
    _, idx = rank.topk(k, dim=1)  # (B, k)
    scores = heat.flatten(1).gather(1, idx)
    iy = torch.div(idx, w, rounding_mode="floor")
    ix = idx - iy * w
    off = out.offset.flatten(2).gather(2, idx[:, None, :].expand(b, 2, k))  # (B, 2, k)
    size = out.log_size.flatten(2).gather(2, idx[:, None, :].expand(b, 2, k)).exp()
    cx = (ix.to(off.dtype) + off[:, 0]) / w
    cy = (iy.to(off.dtype) + off[:, 1]) / h
    wh = size.clamp(1e-3, 1.0)
    return torch.stack((cx, cy, wh[:, 0], wh[:, 1]), dim=-1), scores


def heatmap_targets(boxes: Tensor, grid_wh: tuple[int, int]) -> tuple[Tensor, Tensor, Tensor]:
    """Training targets for one frame.

    boxes: (N, 4) normalised cxcywh. Returns the Gaussian centre map (h8, w8) with value 1 at
    each object's centre cell (σ = max(size in cells / 6, 0.4) per axis, max over objects),
    the flat centre-cell indices (N,) and the sub-cell offsets (N, 2) in cells.
    """
    w, h = grid_wh
    device = boxes.device
    heat = torch.zeros(h, w, device=device)
    if boxes.shape[0] == 0:
        return heat, torch.zeros(0, dtype=torch.long, device=device), boxes.new_zeros(0, 2)
    cx = boxes[:, 0].clamp(0, 1 - 1e-6) * w
    cy = boxes[:, 1].clamp(0, 1 - 1e-6) * h
    ix = cx.floor()
    iy = cy.floor()
    sx = (boxes[:, 2] * w / 6).clamp(min=0.4)
    sy = (boxes[:, 3] * h / 6).clamp(min=0.4)
    xs = torch.arange(w, device=device, dtype=boxes.dtype)
    ys = torch.arange(h, device=device, dtype=boxes.dtype)
    gx = ((xs[None, :] - ix[:, None]) / sx[:, None]) ** 2  # (N, w)
    gy = ((ys[None, :] - iy[:, None]) / sy[:, None]) ** 2  # (N, h)
    g = torch.exp(-0.5 * (gy[:, :, None] + gx[:, None, :]))  # (N, h, w), 1 at the centre cell
    heat = g.amax(0)
    index = (iy * w + ix).long()
    offset = torch.stack((cx - ix, cy - iy), dim=-1)
    return heat, index, offset


def heatmap_loss(out: HeatmapOutput, boxes: Tensor) -> Tensor:
    """Summed (not averaged) CenterNet loss of one frame; the caller divides by object count.

    out: the frame's :class:`HeatmapOutput` (batch 1); boxes (N, 4) normalised cxcywh.
    Focal term (α = 2, β = 4): ``-(1-p)^α log p`` at centres, ``-(1-y)^β p^α log(1-p)``
    elsewhere; plus ``|log ŝ - log s|₁ + |ô - o|₁`` at each centre.
    """
    logits = out.logits[0, 0]
    h, w = logits.shape
    target, index, offset = heatmap_targets(boxes, (w, h))
    p = logits.sigmoid().clamp(1e-4, 1 - 1e-4)
    pos = target >= 1.0 - 1e-6
    log_p = F.logsigmoid(logits)
    log_1mp = F.logsigmoid(-logits)
    pos_loss = -((1 - p) ** 2) * log_p
    neg_loss = -((1 - target) ** 4) * (p**2) * log_1mp
    focal = torch.where(pos, pos_loss, neg_loss).sum()
    if index.numel() == 0:
        return focal
    log_size = out.log_size[0].flatten(1)[:, index].T  # (N, 2)
    pred_off = out.offset[0].flatten(1)[:, index].T
    size_l1 = (log_size - boxes[:, 2:].clamp(min=1e-4).log()).abs().sum()
    off_l1 = (pred_off - offset).abs().sum()
    return focal + size_l1 + off_l1
