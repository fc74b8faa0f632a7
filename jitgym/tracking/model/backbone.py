"""Image features: a small CNN trained from scratch and a transformer encoder over its
stride-16 tokens (16 × 9 = 144 tokens at 256 × 144)."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .layers import Attention, FeedForward

# Per-channel normalisation of [0, 1] RGB inputs (rough statistics of rendered scenes).
_PIXEL_MEAN = (0.45, 0.45, 0.45)
_PIXEL_STD = (0.25, 0.25, 0.25)


def _groups(channels: int) -> int:
    """Largest group count ≤ channels / 8 that divides channels (GroupNorm works at batch 1)."""
    for g in range(max(channels // 8, 1), 0, -1):
        if channels % g == 0:
            return g
    return 1


class ConvNormAct(nn.Sequential):
    """3×3 conv (stride s) → GroupNorm → ReLU."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1) -> None:
        super().__init__(
            nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
            nn.GroupNorm(_groups(c_out), c_out),
            nn.ReLU(inplace=True),
        )


class ResidualBlock(nn.Module):
    """x + ConvNormAct(x) at constant width and resolution."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv = ConvNormAct(channels, channels)

    def forward(self, x: Tensor) -> Tensor:
        return x + self.conv(x)


class Backbone(nn.Module):
    """Four stride-2 stages, each a downsampling convolution followed by ``blocks`` residual
    blocks (none after the stride-2 one). Input (B, 3, H, W) RGB in [0, 1]; output the stride-4 map
    (B, c2, H/4, W/4), the stride-8 map (B, c3, H/8, W/8) and the stride-16 map
    (B, d_model, H/16, W/16)."""

    def __init__(
        self,
        channels: tuple[int, int, int],
        d_model: int,
        blocks: tuple[int, int, int] = (1, 1, 1),
    ) -> None:
        super().__init__()
        c1, c2, c3 = channels
        n4, n8, n16 = blocks

        def stage(c_in: int, c_out: int, n_blocks: int) -> nn.Sequential:
            return nn.Sequential(
                ConvNormAct(c_in, c_out, stride=2), *(ResidualBlock(c_out) for _ in range(n_blocks))
            )

        self.stage2 = ConvNormAct(3, c1, stride=2)
        self.stage4 = stage(c1, c2, n4)
        self.stage8 = stage(c2, c3, n8)
        self.stage16 = stage(c3, d_model, n16)
        mean = torch.tensor(_PIXEL_MEAN).view(1, 3, 1, 1)
        std = torch.tensor(_PIXEL_STD).view(1, 3, 1, 1)
        self.register_buffer("pixel_mean", mean, persistent=False)
        self.register_buffer("pixel_std", std, persistent=False)

    def forward(self, images: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        x = (images - self.pixel_mean) / self.pixel_std
        f4 = self.stage4(self.stage2(x))
        f8 = self.stage8(f4)
        f16 = self.stage16(f8)
        return f4, f8, f16


class EncoderLayer(nn.Module):
    """Post-norm self-attention + FFN over tokens (B, S, d) with position embedding (1, S, d)."""

    def __init__(self, d_model: int, num_heads: int, ffn_dim: int, dropout: float) -> None:
        super().__init__()
        self.self_attn = Attention(d_model, num_heads, dropout=dropout)
        self.ffn = FeedForward(d_model, ffn_dim, dropout)
        self.norm1 = nn.LayerNorm(d_model)
        self.norm2 = nn.LayerNorm(d_model)

    def forward(self, x: Tensor, pos: Tensor) -> Tensor:
        qk = x + pos
        x = self.norm1(x + self.self_attn(qk, qk, x))
        return self.norm2(x + self.ffn(x))


class Encoder(nn.Module):
    """A stack of :class:`EncoderLayer`; tokens (B, S, d) → (B, S, d)."""

    def __init__(
        self, num_layers: int, d_model: int, num_heads: int, ffn_dim: int, dropout: float
    ) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            EncoderLayer(d_model, num_heads, ffn_dim, dropout) for _ in range(num_layers)
        )

    def forward(self, x: Tensor, pos: Tensor) -> Tensor:
        for layer in self.layers:
            x = layer(x, pos)
        return x
