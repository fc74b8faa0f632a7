"""Appearance embedding (re-ID) head: who a detection is, beside where it is.

Where a box is and the mean colour of two parts of it do not tell people apart where they
cross: people in the synthetic scenes are dressed alike on purpose (the distractor wears the
target's clothes, a third of the crowd its shirt). This head maps a detection query's last
decoder state (what the decoder gathered about the object) and the box's two mean colours to a
unit vector; it is trained afterwards on the frozen tracker, with a supervised contrastive loss
over the synthetic people's ids (:mod:`jitgym.tracking.appearance_fit`), so that detections of
one person lie close. :class:`~.runtime.DetectionRuleTracker` keeps a running mean embedding
per track (``embedding_momentum``); its matching reads the cosine distance
(``match_appearance``, ``match_appearance_gate`` of :class:`~.config.DetectionRuleConfig`) and
so does its revival network (the ``embedding_distance`` feature of
:data:`~.config.REVIVAL_FEATURE_CATALOGUE`). Not in the paper (MOTR's track queries carry
identity implicitly; JitTrack adds nothing here).

An optional crop branch (``crop=True``; ``ModelConfig.appearance_crop``): a small CNN
(:class:`CropEncoder`) reads each box's RGB crop (:func:`box_crops`, 32×16 with a margin) and
its pooled features join the head's input. The decoder state was trained to find people, not
to tell them apart; the crop keeps the pixels of the shirt, trousers, skin and height that do.
Fitted jointly with the rest of the head, on the frozen tracker.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

COLOUR_FEATURES = 6
"""Mean RGB of the upper and lower box part (:func:`~.runtime.box_colours`)."""
UNKNOWN_COLOUR_INPUT = 0.5
"""What an unreadable colour (NaN: outside the image) enters the head as."""


CROP_HEIGHT, CROP_WIDTH = 32, 16
"""Size (rows, columns) of the box crops the crop branch reads."""
CROP_MARGIN = (0.15, 0.10)
"""Context added around a box on each side for its crop, as fractions of its width and
height."""


def box_crops(rgb: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """RGB crops (N, 32, 16, 3) uint8 of person boxes: each box (normalised cxcywh, (N, 4)),
    widened by :data:`CROP_MARGIN`, mapped onto the crop by a bilinear affine resample; image
    borders are replicated where a box leaves the image. rgb: uint8 (H, W, 3)."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be uint8 (H, W, 3), got {rgb.dtype} {rgb.shape}")
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    height, width = rgb.shape[:2]
    out = np.empty((len(boxes), CROP_HEIGHT, CROP_WIDTH, 3), dtype=np.uint8)
    for k, (cx, cy, w, h) in enumerate(boxes):
        bw = max(w * (1 + 2 * CROP_MARGIN[0]) * width, 1e-3)
        bh = max(h * (1 + 2 * CROP_MARGIN[1]) * height, 1e-3)
        x0, y0 = cx * width - 0.5 * bw, cy * height - 0.5 * bh
        sx, sy = CROP_WIDTH / bw, CROP_HEIGHT / bh
        # OpenCV puts pixel centres at integers: crop pixel j samples the image at
        # x = x0 + (j + 0.5) / sx − 0.5, so j = sx · x − sx · (x0 − 0.5) − 0.5.
        m = np.array([[sx, 0, -sx * (x0 - 0.5) - 0.5], [0, sy, -sy * (y0 - 0.5) - 0.5]])
        out[k] = cv2.warpAffine(
            rgb,
            m.astype(np.float32),
            (CROP_WIDTH, CROP_HEIGHT),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
    return out


def check_crops(crops: Tensor) -> None:
    """Raise ValueError unless ``crops`` is (N, CROP_HEIGHT, CROP_WIDTH, 3) (:func:`box_crops`)."""
    if crops.ndim != 4 or tuple(crops.shape[1:]) != (CROP_HEIGHT, CROP_WIDTH, 3):
        raise ValueError(
            f"crops must be (N, {CROP_HEIGHT}, {CROP_WIDTH}, 3) (box_crops), got "
            f"{tuple(crops.shape)}"
        )


class CropEncoder(nn.Module):
    """Crops (N, 32, 16, 3) uint8 → features (N, 4 · channels[-1]): five 3×3 conv + BatchNorm
    + ReLU blocks (two of them stride 2), then the mean over four horizontal bands (head and
    shoulders, shirt, hips, legs), so that where a colour sits is kept."""

    BANDS = 4

    def __init__(self, channels: tuple[int, ...] = (16, 32, 32, 64, 96)) -> None:
        super().__init__()
        strides = (1, 2, 1, 2, 1)
        layers: list[nn.Module] = []
        c_in = 3
        for c_out, stride in zip(channels, strides, strict=True):
            layers += [
                nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False),
                nn.BatchNorm2d(c_out),
                nn.ReLU(inplace=True),
            ]
            c_in = c_out
        self.features = nn.Sequential(*layers)
        self.out_features = self.BANDS * channels[-1]

    def forward(self, crops: Tensor, batch_stats: bool = False) -> Tensor:
        """Features (N, out_features) of uint8 crops (N, H, W, 3). ``batch_stats``: the batch
        norms normalise by these crops' statistics (their scales and shifts kept, their running
        statistics neither read nor updated), whatever the module's mode."""
        check_crops(crops)
        x = (crops.permute(0, 3, 1, 2).float() / 255.0 - 0.45) / 0.25
        if not batch_stats:
            f = self.features(x)
        else:
            f = x
            for layer in self.features:
                if isinstance(layer, nn.BatchNorm2d):  # training-mode statistics, spelled out
                    mean = f.mean((0, 2, 3), keepdim=True)  # so that it exports as plain ops
                    var = f.var((0, 2, 3), unbiased=False, keepdim=True)
                    scale = (layer.weight / torch.sqrt(var[0, :, 0, 0] + layer.eps))[:, None, None]
                    f = (f - mean) * scale + layer.bias[:, None, None]
                else:
                    f = layer(f)
        return F.adaptive_avg_pool2d(f, (self.BANDS, 1)).flatten(1)


def _check_rows(hidden: Tensor, colours: Tensor) -> None:
    """Raise ValueError unless ``hidden`` is (N, d) and ``colours`` (N, 6)."""
    if hidden.ndim != 2 or tuple(colours.shape) != (hidden.shape[0], COLOUR_FEATURES):
        raise ValueError(
            f"hidden must be (N, d) and colours (N, {COLOUR_FEATURES}); got "
            f"{tuple(hidden.shape)} and {tuple(colours.shape)}"
        )


class AppearanceHead(nn.Module):
    """``e = normalize(MLP((cat(h, c) − μ) / σ))``: a unit embedding (N, dim) of decoder states
    ``h`` (N, d_model) and box colours ``c`` (N, 6; NaN: unknown). μ, σ are the input's
    statistics on the data the head was fitted on (buffers, saved with it). With ``crop``
    the MLP also reads :class:`CropEncoder` features of the box crops (:func:`box_crops`):
    ``e = normalize(MLP(cat((cat(h, c) − μ) / σ, CNN(crop))))``."""

    def __init__(self, d_model: int, dim: int, hidden: int = 128, crop: bool = False) -> None:
        super().__init__()
        width = d_model + COLOUR_FEATURES
        self.register_buffer("input_mean", torch.zeros(width))
        self.register_buffer("input_std", torch.ones(width))
        self.crop = CropEncoder() if crop else None
        if self.crop is not None:
            width += self.crop.out_features
        self.net = nn.Sequential(nn.Linear(width, hidden), nn.ReLU(), nn.Linear(hidden, dim))

    @property
    def reads_crops(self) -> bool:
        """Whether :meth:`forward` needs the box crops."""
        return self.crop is not None

    def check_inputs(self, hidden: Tensor, colours: Tensor, crops: Tensor | None = None) -> None:
        """Raise ValueError unless ``hidden`` is (N, d), ``colours`` (N, 6) and, for a head that
        reads them, ``crops`` holds N crops (:func:`box_crops`)."""
        _check_rows(hidden, colours)
        if self.crop is not None and (crops is None or crops.shape[0] != hidden.shape[0]):
            got = None if crops is None else tuple(crops.shape)
            raise ValueError(
                f"this head reads box crops: pass crops ({hidden.shape[0]}, {CROP_HEIGHT}, "
                f"{CROP_WIDTH}, 3) (box_crops), got {got}"
            )

    def inputs(self, hidden: Tensor, colours: Tensor) -> Tensor:
        """The raw input rows (N, d_model + 6), unknown colours replaced."""
        _check_rows(hidden, colours)
        colours = torch.nan_to_num(colours.to(hidden.dtype), nan=UNKNOWN_COLOUR_INPUT)
        return torch.cat((hidden, colours), dim=1)

    def set_input_statistics(self, rows: Tensor) -> None:
        """μ, σ from input rows (N, d_model + 6) (:meth:`inputs`)."""
        self.input_mean.copy_(rows.mean(0))
        self.input_std.copy_(rows.std(0).clamp_min(1e-6))

    def forward(
        self,
        hidden: Tensor,
        colours: Tensor,
        crops: Tensor | None = None,
        crop_batch_stats: bool = False,
    ) -> Tensor:
        """Embeddings (N, dim); ``crop_batch_stats``: see :meth:`CropEncoder.forward`."""
        self.check_inputs(hidden, colours, crops)
        x = (self.inputs(hidden, colours) - self.input_mean) / self.input_std
        if self.crop is not None:
            features = self.crop(crops.to(x.device), crop_batch_stats)
            x = torch.cat((x, features.to(x.dtype)), dim=1)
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
