"""Semantic query refinement (SQR).

Detection queries are enriched with current-frame image features before the decoder,

    Q_sem = SelfAttn(CrossAttn(Q_d, F)),

then diluted where they resemble a propagated track query, to suppress duplicates of tracked
objects:

    W_dil[i] = sigmoid( mean_j ⟨Q_sem[i], Q_t[j]⟩ / sqrt(d) ),     Q̃_sem = Q_sem (1 - λ W_dil).

The ``1 / sqrt(d)`` scaling (as in attention logits) keeps the sigmoid out of saturation for
LayerNorm-scaled queries. With no track queries ``W_dil = 0`` and ``Q̃_sem = Q_sem``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from .layers import Attention, MemoryKV, PointerCrossAttention


def dilution_weights(q_sem: Tensor, q_track: Tensor) -> Tensor:
    """W_dil = sigmoid(mean_j(Q_sem Q_tᵀ) / sqrt(d)).

    q_sem (..., N, d) semantic detection queries; q_track (..., M, d) track queries.
    Returns (..., N) in (0, 1); all zeros when M = 0.
    """
    if q_track.shape[-2] == 0:
        return q_sem.new_zeros(q_sem.shape[:-1])
    sim = q_sem @ q_track.transpose(-1, -2) / math.sqrt(q_sem.shape[-1])  # (..., N, M)
    return torch.sigmoid(sim.mean(-1))


def dilute(q_sem: Tensor, q_track: Tensor, strength: float) -> tuple[Tensor, Tensor]:
    """Q̃_sem = Q_sem (1 - λ W_dil); returns (Q̃_sem (..., N, d), W_dil (..., N))."""
    w = dilution_weights(q_sem, q_track)
    return q_sem * (1.0 - strength * w)[..., None], w


class SemanticQueryRefinement(nn.Module):
    """Cross-attention of detection queries to the encoder memory, self-attention among them,
    then similarity-aware dilution against the track queries (post-norm residual blocks)."""

    def __init__(self, d_model: int, num_heads: int, strength: float, dropout: float) -> None:
        super().__init__()
        self.strength = strength
        self.cross_attn = PointerCrossAttention(d_model, num_heads, dropout=dropout)
        self.self_attn = Attention(d_model, num_heads, dropout=dropout)
        self.norm1 = nn.LayerNorm(d_model)
        self.norm2 = nn.LayerNorm(d_model)

    def forward(
        self,
        det_content: Tensor,
        det_pos: Tensor,
        kv: MemoryKV,
        cross_bias: Tensor | None,
        track_content: Tensor,
    ) -> tuple[Tensor, Tensor]:
        """det_content, det_pos (B, N, d); kv the decoder's shared memory projection (F);
        cross_bias (B, heads, N, S) or None; track_content (B, M, d). Returns Q̃_sem (B, N, d)
        and W_dil (B, N)."""
        return self.dilute(self.refine(det_content, det_pos, kv, cross_bias), track_content)

    def refine(
        self, det_content: Tensor, det_pos: Tensor, kv: MemoryKV, cross_bias: Tensor | None
    ) -> Tensor:
        """Q_sem = SelfAttn(CrossAttn(Q_d, F)) (B, N, d): the part that sees no track query."""
        att, _ = self.cross_attn(det_content + det_pos, kv, cross_bias)
        q = self.norm1(det_content + att)
        qk = q + det_pos
        return self.norm2(q + self.self_attn(qk, qk, q))

    def dilute(self, q_sem: Tensor, track_content: Tensor) -> tuple[Tensor, Tensor]:
        """Q̃_sem (B, N, d) and W_dil (B, N) of :meth:`refine`'s output against the tracks."""
        return dilute(q_sem, track_content, self.strength)
