"""Transformer building blocks shared by the encoder, decoder, SQR, MAR and QIM.

Attention is plain scaled dot-product attention (``F.scaled_dot_product_attention``) over few
tokens, so the model runs anywhere PyTorch runs (no deformable-attention CUDA op). Masks follow
the DN-DETR convention: a boolean mask is ``True`` where attention is *blocked*; it is turned
into an additive ``-inf`` bias before use. Additive float biases (the spatial prior) are added
to the attention logits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def blocked_to_bias(blocked: Tensor, dtype: torch.dtype) -> Tensor:
    """Boolean mask (True = blocked) → additive bias of the same shape (0 or -inf)."""
    bias = torch.zeros(blocked.shape, dtype=dtype, device=blocked.device)
    return bias.masked_fill(blocked, float("-inf"))


class Attention(nn.Module):
    """Multi-head attention with separate q/k/v projections and an optional additive bias.

    Shapes: query (B, Lq, d), key (B, S, d), value (B, S, d_v) → (B, Lq, d). ``bias`` broadcasts
    to (B, heads, Lq, S) and is added to the logits ``q kᵀ / sqrt(d_head)``.
    """

    def __init__(
        self, d_model: int, num_heads: int, value_dim: int | None = None, dropout: float = 0.0
    ) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.head_dim = d_model // num_heads
        self.dropout = dropout
        self.q_proj = nn.Linear(d_model, d_model)
        self.k_proj = nn.Linear(d_model, d_model)
        self.v_proj = nn.Linear(value_dim or d_model, d_model)
        self.out_proj = nn.Linear(d_model, d_model)

    def forward(
        self, query: Tensor, key: Tensor, value: Tensor, bias: Tensor | None = None
    ) -> Tensor:
        b, lq, _ = query.shape
        q, k, v = self._project(query, key, value)
        out = F.scaled_dot_product_attention(
            q, k, v, attn_mask=bias, dropout_p=self.dropout if self.training else 0.0
        )
        return self.out_proj(out.transpose(1, 2).reshape(b, lq, -1))

    def _project(self, query: Tensor, key: Tensor, value: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        b, lq, _ = query.shape
        s = key.shape[1]
        h, dh = self.num_heads, self.head_dim
        q = self.q_proj(query).view(b, lq, h, dh).transpose(1, 2)
        k = self.k_proj(key).view(b, s, h, dh).transpose(1, 2)
        v = self.v_proj(value).view(b, s, h, dh).transpose(1, 2)
        return q, k, v


@dataclass
class MemoryKV:
    """Memory projected once per frame and shared by every decoder layer (and SQR).

    key: (B, heads, S, d_head) ``W_k (F + P)``; value: (B, heads, S, d_head + 2) ``W_v F`` with
    the token centres (x, y) appended, so one matmul also yields where attention looked.
    """

    key: Tensor
    value: Tensor


class MemoryProjection(nn.Module):
    """memory (B, S, d), memory_pos (1, S, d), token_xy (S, 2) → :class:`MemoryKV`."""

    def __init__(self, d_model: int, num_heads: int) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.k_proj = nn.Linear(d_model, d_model)
        self.v_proj = nn.Linear(d_model, d_model)

    def forward(self, memory: Tensor, memory_pos: Tensor, token_xy: Tensor) -> MemoryKV:
        b, s, d = memory.shape
        h = self.num_heads
        k = self.k_proj(memory + memory_pos).view(b, s, h, d // h).transpose(1, 2)
        v = self.v_proj(memory).view(b, s, h, d // h).transpose(1, 2)
        xy = token_xy.to(v.dtype).expand(b, h, s, 2)
        return MemoryKV(k, torch.cat((v, xy), dim=-1))


class PointerCrossAttention(nn.Module):
    """Cross-attention of queries to a shared :class:`MemoryKV`.

    query (B, Q, d), bias (B or 1, heads, Q, S) additive or None → (output (B, Q, d), expected
    (B, heads, Q, 2)), where ``expected[h, q] = Σ_s A_h[q, s] xy_s`` is the attention-weighted
    token centre of each head.
    """

    def __init__(self, d_model: int, num_heads: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.head_dim = d_model // num_heads
        self.dropout = dropout
        self.q_proj = nn.Linear(d_model, d_model)
        self.out_proj = nn.Linear(d_model, d_model)

    def forward(
        self, query: Tensor, kv: MemoryKV, bias: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        b, lq, _ = query.shape
        h, dh = self.num_heads, self.head_dim
        s = kv.key.shape[2]
        q = self.q_proj(query).view(b, lq, h, dh).transpose(1, 2).reshape(b * h, lq, dh)
        k_t = kv.key.reshape(b * h, s, dh).transpose(1, 2)
        scale = dh**-0.5
        if bias is None:
            logits = torch.bmm(q, k_t) * scale
        else:
            logits = torch.baddbmm(
                bias.expand(b, h, lq, s).reshape(b * h, lq, s), q, k_t, alpha=scale
            )
        weights = logits.softmax(-1)
        if self.dropout and self.training:
            weights = F.dropout(weights, self.dropout)
        out = torch.bmm(weights, kv.value.reshape(b * h, s, dh + 2)).view(b, h, lq, dh + 2)
        att = out[..., :dh].transpose(1, 2).reshape(b, lq, h * dh)
        return self.out_proj(att), out[..., dh:]


class FeedForward(nn.Module):
    """Linear → ReLU → Linear; (..., d) → (..., d)."""

    def __init__(self, d_model: int, hidden: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.fc1 = nn.Linear(d_model, hidden)
        self.fc2 = nn.Linear(hidden, d_model)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(self.drop(F.relu(self.fc1(x))))


class MLP(nn.Module):
    """``num_layers`` linear layers with ReLU between them; (..., in) → (..., out)."""

    def __init__(self, in_dim: int, hidden: int, out_dim: int, num_layers: int) -> None:
        super().__init__()
        dims = [in_dim] + [hidden] * (num_layers - 1) + [out_dim]
        self.layers = nn.ModuleList(
            nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:], strict=True)
        )

    def forward(self, x: Tensor) -> Tensor:
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < len(self.layers) - 1:
                x = F.relu(x)
        return x


def sine_embed(coords: Tensor, feats_per_coord: int, temperature: float = 10000.0) -> Tensor:
    """Sine/cosine embedding of normalised coordinates (DETR / DAB-DETR).

    coords: (..., k) in [0, 1] → (..., k * feats_per_coord); each coordinate ``c`` becomes
    ``[sin(2π c / T^(2i/F)), cos(2π c / T^(2i/F))]`` for ``i < F/2`` (F = feats_per_coord).
    """
    half = feats_per_coord // 2
    i = torch.arange(half, dtype=coords.dtype, device=coords.device)
    freq = temperature ** (2.0 * i / feats_per_coord)
    angles = coords[..., None] * (2.0 * math.pi) / freq  # (..., k, half)
    emb = torch.cat((angles.sin(), angles.cos()), dim=-1)  # (..., k, F)
    return emb.flatten(-2)


def grid_centers(width: int, height: int) -> Tensor:
    """Normalised (x, y) centres of a row-major ``height × width`` grid of cells: (H·W, 2)."""
    ys = (torch.arange(height, dtype=torch.float32) + 0.5) / height
    xs = (torch.arange(width, dtype=torch.float32) + 0.5) / width
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack((gx.flatten(), gy.flatten()), dim=-1)


class CrossAttentionBias(nn.Module):
    """Additive cross-attention logits bias around each query's reference box.

    ``bias[b, h, q, s] = -½ D[b, q, s] / k_h² + g_h log(p[b, s] + 0.01)`` with the Gaussian
    (SMCA-style) distance ``D = (x_s - cx_q)² / σx² + (y_s - cy_q)² / σy²``,
    ``σx = max(w_q / 2, cell_w)`` (likewise y), a learned per-head width ``k_h`` initialised
    geometrically from 1 to 8 (some heads look at the box, others at its surroundings), and the
    heatmap guidance with learned per-head gain ``g_h`` (initialised to 1) on the centre
    probability ``p`` of each memory token, which steers attention to nearby object centres.

    The memory is a concatenation of row-major grids (``grid_shapes``, (rows, cols) each);
    ``D`` is computed separably per grid (rows + columns), which is what keeps this cheap.

    The bias is floored at ``-BIAS_FLOOR``. Far tokens get logits around -1000; those that land
    just above float32's underflow give softmax weights in the subnormal range (< 1.2e-38),
    and subnormal arithmetic makes the softmax and the value matmul 4-6× slower on x86 CPUs.
    A token at the floor weighs below e^-50 ≈ 2e-22 of one at 0, so the attention output is
    unchanged to float32 precision.
    """

    BIAS_FLOOR = 50.0

    def __init__(
        self,
        num_heads: int,
        grid_shapes: list[tuple[int, int]],
        min_sigma_wh: tuple[float, float],
        spatial_prior: bool,
        heat_guidance: bool,
    ) -> None:
        super().__init__()
        self.grid_shapes = list(grid_shapes)
        init = torch.tensor([8.0 ** (i / max(num_heads - 1, 1)) for i in range(num_heads)])
        self.log_scale = nn.Parameter(init.log()) if spatial_prior else None
        self.heat_gain = nn.Parameter(torch.ones(num_heads)) if heat_guidance else None
        self.register_buffer("min_sigma", torch.tensor(min_sigma_wh), persistent=False)
        for i, (rows, cols) in enumerate(self.grid_shapes):
            self.register_buffer(f"xs{i}", (torch.arange(cols) + 0.5) / cols, persistent=False)
            self.register_buffer(f"ys{i}", (torch.arange(rows) + 0.5) / rows, persistent=False)

    def distance(self, ref_boxes: Tensor) -> Tensor:
        """Normalised squared distance D (B, Q, S) of every token to every reference box."""
        sigma = torch.maximum(ref_boxes[..., 2:] * 0.5, self.min_sigma)  # (B, Q, 2)
        parts = []
        for i in range(len(self.grid_shapes)):
            xs, ys = getattr(self, f"xs{i}"), getattr(self, f"ys{i}")
            dx2 = ((xs - ref_boxes[..., 0:1]) / sigma[..., 0:1]) ** 2  # (B, Q, cols)
            dy2 = ((ys - ref_boxes[..., 1:2]) / sigma[..., 1:2]) ** 2  # (B, Q, rows)
            parts.append((dy2[..., :, None] + dx2[..., None, :]).flatten(-2))
        return torch.cat(parts, dim=-1) if len(parts) > 1 else parts[0]

    def forward(self, ref_boxes: Tensor, heat_tokens: Tensor | None) -> Tensor | None:
        """ref_boxes (B, Q, 4) cxcywh, heat_tokens (B, S) in [0, 1] or None → (B, H, Q, S)."""
        guide = None
        if self.heat_gain is not None and heat_tokens is not None:
            log_p = torch.log(heat_tokens + 0.01)  # (B, S)
            guide = (self.heat_gain[None, :, None] * log_p[:, None, :])[:, :, None, :]
        if self.log_scale is None:
            return guide
        coef = (-0.5 * torch.exp(-2.0 * self.log_scale))[None, :, None, None]  # -½ / k_h²
        dist = self.distance(ref_boxes)[:, None]  # (B, 1, Q, S)
        bias = coef * dist if guide is None else torch.addcmul(guide, coef, dist)
        return bias.clamp_min(-self.BIAS_FLOOR)
