"""Moving coloured rectangles on a gray background: clips in the data pipeline's format and a
tiny tracker trained on them (a few hundred CPU steps)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch

from jitgym.tracking.model.clip_forward import forward_clip
from jitgym.tracking.model.config import ModelConfig, TrackerConfig, motr_baseline
from jitgym.tracking.model.model import JitTrackModel

WIDTH, HEIGHT = 128, 64
# (left, top) px, (w, h) px, RGB in [0, 1]
OBJECTS = (
    ((20, 15), (10, 20), (1.0, 0.1, 0.1)),
    ((70, 30), (12, 22), (0.1, 0.2, 1.0)),
    ((100, 10), (9, 16), (0.1, 0.9, 0.1)),
)


def tiny_model_config(**overrides: object) -> ModelConfig:
    """A model small enough to train in seconds at 128 × 64."""
    kwargs: dict[str, object] = dict(
        image_width=WIDTH,
        image_height=HEIGHT,
        d_model=32,
        num_heads=2,
        ffn_dim=64,
        enc_layers=1,
        dec_layers=2,
        num_det_queries=10,
        backbone_channels=(8, 16, 32),
        backbone_blocks=(1, 1, 1),
    )
    kwargs.update(overrides)
    return ModelConfig(**kwargs)  # type: ignore[arg-type]


def render(
    offset_px: tuple[int, int], visible: tuple[bool, ...] = (True,) * len(OBJECTS)
) -> tuple[torch.Tensor, np.ndarray, np.ndarray]:
    """Image (3, H, W) float in [0, 1] with the visible objects shifted by offset_px, their
    boxes (K, 4) as top-left x, y, w, h pixels and their ids (K,) (1-based)."""
    img = torch.full((3, HEIGHT, WIDTH), 0.5)
    boxes, ids = [], []
    for k, ((x, y), (w, h), colour) in enumerate(OBJECTS):
        if not visible[k]:
            continue
        x0, y0 = x + offset_px[0], y + offset_px[1]
        img[:, y0 : y0 + h, x0 : x0 + w] = torch.tensor(colour)[:, None, None]
        boxes.append([x0, y0, w, h])
        ids.append(k + 1)
    return (
        img,
        np.asarray(boxes, dtype=np.float32).reshape(-1, 4),
        np.asarray(ids, dtype=np.int64),
    )


def xywh_px_to_cxcywh_norm(boxes: np.ndarray) -> torch.Tensor:
    scale = np.array([WIDTH, HEIGHT, WIDTH, HEIGHT], dtype=np.float32)
    cxcywh = np.concatenate((boxes[:, :2] + boxes[:, 2:] / 2, boxes[:, 2:]), axis=1)
    return torch.from_numpy(cxcywh / scale)


def frame(
    offset_px: tuple[int, int],
    visible: tuple[bool, ...] = (True,) * len(OBJECTS),
    shake_deg: float = 0.0,
) -> dict[str, object]:
    """One frame in the data pipeline's format."""
    img, boxes, ids = render(offset_px, visible)
    return {
        "image": img,
        "boxes": xywh_px_to_cxcywh_norm(boxes),
        "ids": torch.from_numpy(ids),
        "shake_deg": shake_deg,
    }


def moving_clip(
    start: tuple[int, int],
    velocity: tuple[int, int],
    length: int,
    visible: list[tuple[bool, ...]] | None = None,
) -> list[dict[str, object]]:
    """Frames whose objects move by ``velocity`` px per frame from ``start``."""
    vis = visible or [(True,) * len(OBJECTS)] * length
    return [
        frame((start[0] + velocity[0] * t, start[1] + velocity[1] * t), vis[t])
        for t in range(length)
    ]


def random_clip(
    rng: np.random.Generator, length: int = 3, leave_prob: float = 0.1
) -> list[dict[str, object]]:
    """A clip with a random start and velocity; after the first frame each object leaves the
    scene (for the rest of the clip) with probability ``leave_prob`` per frame."""
    start = rng.integers(-6, 7, 2)
    velocity = rng.integers(-3, 4, 2)
    present = np.ones(len(OBJECTS), dtype=bool)
    visible = []
    for t in range(length):
        if t > 0:
            present &= rng.random(len(OBJECTS)) >= leave_prob
        visible.append(tuple(bool(v) for v in present))
    return moving_clip(
        (int(start[0]), int(start[1])), (int(velocity[0]), int(velocity[1])), length, visible
    )


def rgb_uint8(image: torch.Tensor) -> np.ndarray:
    """(3, H, W) float [0, 1] → (H, W, 3) uint8, what a camera gives the runtime."""
    return (image.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)


@dataclass
class TrainedTiny:
    model: JitTrackModel
    config: TrackerConfig
    losses: list[float]


def train_tiny_tracker(
    config: TrackerConfig | None = None, steps: int = 400, seed: int = 0, lr: float = 2e-3
) -> TrainedTiny:
    """Train on random moving-rectangle clips; seeded, leaves global RNG state untouched.

    The default is the v1 recipe (no track-free detection loss), on which the run-time tests
    were written; the v2 loss has its own tests."""
    if config is None:
        base = motr_baseline(tiny_model_config())
        config = dataclasses.replace(base, loss=dataclasses.replace(base.loss, free_det_weight=0.0))
    rng = np.random.default_rng(seed)
    gen = torch.Generator().manual_seed(seed)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = JitTrackModel(config)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    model.train()
    losses = []
    for _ in range(steps):
        loss = forward_clip(model, random_clip(rng), generator=gen)["loss"]
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        losses.append(float(loss.detach()))
    model.eval()
    return TrainedTiny(model, config, losses)


def gate_network(feature: str, cut: float, below: bool = False, steep: float = 50.0) -> dict:
    """Run-time fields of a one-unit revival network that revives where ``feature`` exceeds
    ``cut`` (``below``: where it is under it): ``s = tanh(±steep (f − cut))`` over the
    features (``feature``, ``bias``), threshold 0."""
    sign = -1.0 if below else 1.0
    weights = (0.0, 0.0, 1.0, 1.0, sign * steep, 0.0, -sign * steep * cut, 1.0, 0.0)
    return {
        "revive_feature_names": (feature, "bias"),
        "revive_hidden": 1,
        "revive_weights": weights,
        "revive_threshold": 0.0,
    }
