"""Appearance embedding (re-ID) head: who a detection is, beside where it is.

The association of run time v1.4 tells people apart by where they are and by the mean colour
of two parts of their box. People in the synthetic scenes are dressed alike on purpose (the
distractor wears the target's clothes, a third of the crowd its shirt), so those cues fail where
people cross. This head maps a detection query's last decoder state (what the decoder gathered
about the object) and the box's two mean colours to a unit vector; it is trained afterwards on
the frozen tracker, with a supervised contrastive loss over the synthetic people's ids
(:mod:`jitgym.tracking.appearance_fit`), so that detections of one person lie close. The run
time keeps a running mean embedding per track; the learned association scores read the cosine
distance (:data:`~.config.REVIVAL_FEATURE_CATALOGUE`, :data:`~.config.MATCH_FEATURE_CATALOGUE`).
Not in the paper (MOTR's track queries carry identity implicitly; JitTrack adds nothing here).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

COLOUR_FEATURES = 6
"""Mean RGB of the upper and lower box part (:func:`~.runtime.box_colours`)."""
UNKNOWN_COLOUR_INPUT = 0.5
"""What an unreadable colour (NaN: outside the image) enters the head as."""


class AppearanceHead(nn.Module):
    """``e = normalize(MLP((cat(h, c) − μ) / σ))``: a unit embedding (N, dim) of decoder states
    ``h`` (N, d_model) and box colours ``c`` (N, 6; NaN: unknown). μ, σ are the input's
    statistics on the data the head was fitted on (buffers, saved with it)."""

    def __init__(self, d_model: int, dim: int, hidden: int = 128) -> None:
        super().__init__()
        width = d_model + COLOUR_FEATURES
        self.register_buffer("input_mean", torch.zeros(width))
        self.register_buffer("input_std", torch.ones(width))
        self.net = nn.Sequential(nn.Linear(width, hidden), nn.ReLU(), nn.Linear(hidden, dim))

    def inputs(self, hidden: Tensor, colours: Tensor) -> Tensor:
        """The raw input rows (N, d_model + 6), unknown colours replaced."""
        if hidden.ndim != 2 or colours.shape != (hidden.shape[0], COLOUR_FEATURES):
            raise ValueError(
                f"hidden must be (N, d) and colours (N, {COLOUR_FEATURES}); got "
                f"{tuple(hidden.shape)} and {tuple(colours.shape)}"
            )
        colours = torch.nan_to_num(colours.to(hidden.dtype), nan=UNKNOWN_COLOUR_INPUT)
        return torch.cat((hidden, colours), dim=1)

    def set_input_statistics(self, rows: Tensor) -> None:
        """μ, σ from input rows (N, d_model + 6) (:meth:`inputs`)."""
        self.input_mean.copy_(rows.mean(0))
        self.input_std.copy_(rows.std(0).clamp_min(1e-6))

    def forward(self, hidden: Tensor, colours: Tensor) -> Tensor:
        x = (self.inputs(hidden, colours) - self.input_mean) / self.input_std
        return F.normalize(self.net(x), dim=-1)


def supervised_contrastive_loss(embeddings: Tensor, labels: Tensor, temperature: float) -> Tensor:
    """Supervised contrastive loss (Khosla et al. 2020) of unit ``embeddings`` (N, E) with
    ``labels`` (N,): the mean over anchors with a positive of −mean log-softmax of the
    positives among all others. 0-d; 0 if no anchor has a positive."""
    n = embeddings.shape[0]
    eye = torch.eye(n, dtype=torch.bool, device=embeddings.device)
    logits = (embeddings @ embeddings.T / temperature).masked_fill(eye, float("-inf"))
    log_prob = logits - torch.logsumexp(logits, dim=1, keepdim=True)
    positive = (labels[:, None] == labels[None, :]) & ~eye
    count = positive.sum(1)
    has = count > 0
    if not has.any():
        return embeddings.sum() * 0.0
    per_anchor = -(log_prob.masked_fill(~positive, 0.0).sum(1)[has]) / count[has]
    return per_anchor.mean()
