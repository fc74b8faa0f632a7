"""Motion-aware query rectification (MAR).

A heatmap-based spatial prior is taken from the current frame: the memory tokens ``F`` (encoder
and stride-8 features, keys and values shared with the decoder) weighted by the centre-heatmap
probability ``p`` of each token, applied as a log-prior on the attention logits,

    H_t:  A_h[m, s] ∝ p[s]^{g_h} · exp(⟨W_q (Q_t[m] + pos(P_t[m])), K[s]⟩ / sqrt(d_h)),

so each previous-frame track query attends over the likely object centres of the whole frame
(no spatial window: camera motion can move every object far). The motion bias is

    B_m = B_max · tanh( W_o [ MHA(Q_t, H_t) ; (x̄_h - c_t)_h ] ),

where ``x̄_h = Σ_s A_h[m, s] xy_s`` is where head ``h`` looked and ``c_t`` the track's previous
centre. The track reference box is rectified, ``P_t' = P_t + B_m``, on the centre only and **in
normalised image coordinates** (not in inverse-sigmoid space): a global camera shift then moves
every track by the same offset, so ``B_m`` (M × 2) is close to rank 1, which is what the
nuclear-norm loss ``‖B_m‖_*`` rewards. ``W_o`` is zero-initialised, so training starts from
``B_m = 0``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .layers import MemoryKV, PointerCrossAttention


def nuclear_norm_loss(motion_bias: Tensor) -> Tensor:
    """‖B_m‖_*, the sum of singular values of the (num_tracks × 2) motion-bias matrix.

    motion_bias (M, k) → scalar; 0 for M = 0. Uses ``svdvals``, whose gradient is stable.
    """
    if motion_bias.shape[0] == 0:
        return motion_bias.sum() * 0.0
    return torch.linalg.matrix_norm(motion_bias, ord="nuc")


def pool_heat_to_tokens(heat_logits: Tensor, token_hw: tuple[int, int]) -> Tensor:
    """Centre probabilities (B, 1, h8, w8) logits → (B, S) max-pooled onto the token grid."""
    prob = heat_logits.sigmoid()
    pooled = F.adaptive_max_pool2d(prob, token_hw)
    return pooled.flatten(1)


class MotionRectifier(nn.Module):
    """Estimates the motion bias B_m of track queries and rectifies their reference boxes."""

    def __init__(self, d_model: int, num_heads: int, max_offset: float, dropout: float) -> None:
        super().__init__()
        self.max_offset = max_offset
        self.attn = PointerCrossAttention(d_model, num_heads, dropout=dropout)
        self.heat_gain = nn.Parameter(torch.ones(num_heads))
        self.out = nn.Sequential(
            nn.Linear(d_model + 2 * num_heads, d_model), nn.ReLU(), nn.Linear(d_model, 2)
        )
        nn.init.zeros_(self.out[-1].weight)
        nn.init.zeros_(self.out[-1].bias)

    def spatial_prior(self, heat_tokens: Tensor) -> Tensor:
        """H_t as an additive logits bias ``g_h log(p + 0.01)``: (B, S) → (B, heads, 1, S)."""
        log_p = torch.log(heat_tokens + 0.01)
        return (self.heat_gain[None, :, None] * log_p[:, None, :])[:, :, None, :]

    def forward(
        self,
        track_content: Tensor,
        track_pos: Tensor,
        track_boxes: Tensor,
        kv: MemoryKV,
        heat_tokens: Tensor,
    ) -> tuple[Tensor, Tensor]:
        """track_content, track_pos (B, M, d); track_boxes (B, M, 4) normalised cxcywh; kv the
        shared memory projection; heat_tokens (B, S) in [0, 1] (detached by the caller).
        Returns rectified boxes (B, M, 4) and B_m (B, M, 2)."""
        b, m, _ = track_content.shape
        att, expected = self.attn(track_content + track_pos, kv, self.spatial_prior(heat_tokens))
        offset = (expected - track_boxes[:, None, :, :2]).permute(0, 2, 1, 3).reshape(b, m, -1)
        bias = self.max_offset * torch.tanh(self.out(torch.cat((att, offset), dim=-1)))
        centre = (track_boxes[..., :2] + bias).clamp(1e-4, 1 - 1e-4)
        return torch.cat((centre, track_boxes[..., 2:]), dim=-1), bias
