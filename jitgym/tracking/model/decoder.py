"""DETR decoder with iterative box refinement from reference boxes (Deformable-DETR style, with
standard attention and DAB-DETR position queries).

Each layer: self-attention over all queries (with the denoising attention mask), cross-attention
to the memory (position query from the current reference box; additive bias from a Gaussian
spatial prior around the box and the centre heatmap), FFN; then per-layer heads give a class
logit and a box refinement in inverse-sigmoid space

    b_l = sigmoid(inverse_sigmoid(r_l) + Δ_l),   Δ_l = MLP_l(h_l) + W_l p_l,
    r_{l+1} = stopgrad(b_l),

where ``p_l`` is the attention pointer (below). Gradients reach the first reference boxes ``r_0``
through ``b_0`` (so MAR's rectified track positions are trained by the box losses); the
layer-to-layer references are detached.

Attention pointer: per head the attention-weighted token offset ``p_h = Σ_s A_h[s] (xy_s - c) /
σ`` (``c`` the reference centre, ``σ`` its half-size floored at one cell), fed to the query and,
by a zero-initialised linear map, to the box refinement. With standard attention and absolute
position embeddings the query would otherwise not know where the object lies relative to its
reference, which refinement needs (deformable attention gets this by sampling at offsets from
the reference). Together with the heatmap-guided bias, this lets a displaced track reference be
re-localised after a few hundred CPU steps instead of thousands.

The memory keys and values are projected once per frame and shared by all layers
(:class:`~.layers.MemoryProjection`): it halves the decoder's cost on a CPU.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from .box_ops import inverse_sigmoid
from .layers import (
    MLP,
    Attention,
    CrossAttentionBias,
    FeedForward,
    MemoryKV,
    MemoryProjection,
    PointerCrossAttention,
    sine_embed,
)

_CLASS_PRIOR = 0.01  # focal-loss prior probability of the class logits


class QueryPosition(nn.Module):
    """Position query of a reference box: MLP(sine(cx, cy, w, h)); (..., 4) → (..., d)."""

    def __init__(self, d_model: int) -> None:
        super().__init__()
        self.feats = d_model // 4
        self.mlp = MLP(d_model, d_model, d_model, 2)

    def forward(self, boxes: Tensor) -> Tensor:
        return self.mlp(sine_embed(boxes, self.feats))


def attention_pointer(expected: Tensor, ref_boxes: Tensor, min_sigma: Tensor) -> Tensor:
    """p_h = (expected_h - c) / σ; expected (B, H, Q, 2), ref_boxes (B, Q, 4) → (B, Q, 2·H)."""
    b, h, q, _ = expected.shape
    sigma = torch.maximum(ref_boxes[..., 2:] * 0.5, min_sigma)  # (B, Q, 2)
    pointer = (expected - ref_boxes[:, None, :, :2]) / sigma[:, None]
    return pointer.permute(0, 2, 1, 3).reshape(b, q, 2 * h)


class DecoderLayer(nn.Module):
    """Post-norm self-attn → cross-attn (+ attention pointer) → FFN on queries (B, Q, d)."""

    def __init__(self, d_model: int, num_heads: int, ffn_dim: int, dropout: float) -> None:
        super().__init__()
        self.self_attn = Attention(d_model, num_heads, dropout=dropout)
        self.cross_attn = PointerCrossAttention(d_model, num_heads, dropout=dropout)
        self.pointer_proj = nn.Linear(2 * num_heads, d_model)
        self.ffn = FeedForward(d_model, ffn_dim, dropout)
        self.norm1 = nn.LayerNorm(d_model)
        self.norm2 = nn.LayerNorm(d_model)
        self.norm3 = nn.LayerNorm(d_model)

    def forward(
        self,
        tgt: Tensor,
        query_pos: Tensor,
        kv: MemoryKV,
        self_bias: Tensor | None,
        cross_bias: Tensor | None,
        ref_boxes: Tensor,
        min_sigma: Tensor,
    ) -> tuple[Tensor, Tensor]:
        """Returns the updated queries (B, Q, d) and the attention pointer (B, Q, 2·heads)."""
        qk = tgt + query_pos
        tgt = self.norm1(tgt + self.self_attn(qk, qk, tgt, self_bias))
        att, expected = self.cross_attn(tgt + query_pos, kv, cross_bias)
        pointer = attention_pointer(expected, ref_boxes, min_sigma)
        tgt = self.norm2(tgt + att + self.pointer_proj(pointer))
        return self.norm3(tgt + self.ffn(tgt)), pointer


class Decoder(nn.Module):
    """Stack of :class:`DecoderLayer` with per-layer class and box heads.

    cell_wh: normalised size of the finest memory cell (floor of σ); grid_shapes: (rows, cols)
    of each row-major grid concatenated in the memory.
    """

    def __init__(
        self,
        num_layers: int,
        d_model: int,
        num_heads: int,
        ffn_dim: int,
        dropout: float,
        cell_wh: tuple[float, float],
        grid_shapes: list[tuple[int, int]],
        spatial_prior: bool,
        heatmap_attention: bool,
    ) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            DecoderLayer(d_model, num_heads, ffn_dim, dropout) for _ in range(num_layers)
        )
        self.memory_proj = MemoryProjection(d_model, num_heads)
        self.query_pos = QueryPosition(d_model)
        self.attn_bias = CrossAttentionBias(
            num_heads, grid_shapes, cell_wh, spatial_prior, heatmap_attention
        )
        self.register_buffer("min_sigma", torch.tensor(cell_wh), persistent=False)
        self.class_heads = nn.ModuleList(nn.Linear(d_model, 1) for _ in range(num_layers))
        self.box_heads = nn.ModuleList(MLP(d_model, d_model, 4, 3) for _ in range(num_layers))
        self.pointer_box = nn.ModuleList(nn.Linear(2 * num_heads, 4) for _ in range(num_layers))
        bias = -math.log((1 - _CLASS_PRIOR) / _CLASS_PRIOR)
        for head in self.class_heads:
            nn.init.constant_(head.bias, bias)
        for head, ptr in zip(self.box_heads, self.pointer_box, strict=True):
            # Zero refinement at initialisation: the first boxes are the reference boxes.
            for layer in (head.layers[-1], ptr):
                nn.init.zeros_(layer.weight)
                nn.init.zeros_(layer.bias)

    def project_memory(self, memory: Tensor, memory_pos: Tensor, token_xy: Tensor) -> MemoryKV:
        """Shared keys / values of memory (B, S, d), memory_pos (1, S, d), token_xy (S, 2)."""
        return self.memory_proj(memory, memory_pos, token_xy)

    def cross_bias(self, ref_boxes: Tensor, heat_tokens: Tensor | None) -> Tensor | None:
        """Cross-attention bias (B, heads, Q, S) for reference boxes (B, Q, 4) cxcywh and the
        memory tokens' centre probabilities (B, S), or None (see :class:`CrossAttentionBias`)."""
        return self.attn_bias(ref_boxes, heat_tokens)

    def forward(
        self,
        content: Tensor,
        ref_boxes: Tensor,
        kv: MemoryKV,
        self_bias: Tensor | None,
        heat_tokens: Tensor | None = None,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Decode queries.

        content (B, Q, d) query content; ref_boxes (B, Q, 4) normalised cxcywh; kv the shared
        memory projection (:meth:`project_memory`); self_bias (Q, Q) additive self-attention
        mask or None; heat_tokens (B, S) centre probability per memory token or None.
        Returns logits (L, B, Q), boxes (L, B, Q, 4) normalised cxcywh and the last layer's
        hidden states (B, Q, d).
        """
        tgt = content
        ref = ref_boxes
        all_logits, all_boxes = [], []
        heads = zip(self.layers, self.class_heads, self.box_heads, self.pointer_box, strict=True)
        for layer, cls_head, box_head, ptr_head in heads:
            pos = self.query_pos(ref)
            bias = self.cross_bias(ref, heat_tokens)
            tgt, pointer = layer(tgt, pos, kv, self_bias, bias, ref, self.min_sigma)
            delta = box_head(tgt) + ptr_head(pointer)
            boxes = torch.sigmoid(inverse_sigmoid(ref) + delta)
            all_logits.append(cls_head(tgt).squeeze(-1))
            all_boxes.append(boxes)
            ref = boxes.detach()
        return torch.stack(all_logits), torch.stack(all_boxes), tgt
