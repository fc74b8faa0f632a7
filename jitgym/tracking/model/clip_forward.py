"""One training step's forward pass over a clip: frames in order, track queries propagated by
QIM, losses combined by :class:`~.losses.ClipCriterion`.

Clip contract (from ``jitgym.tracking.data``): a sequence of frames, each a mapping
``{"image": float32 (3, H, W) in [0, 1], "boxes": float32 (N, 4) normalised cx, cy, w, h,
"ids": int64 (N,), "shake_deg": float}`` (tensors or numpy arrays). Images of another size than
the model's are resized bilinearly (normalised boxes are unchanged by a resize).

Randomness (denoising noise, QIM drops and false tracks) is drawn from ``generator`` on the CPU,
or from torch's default generator when it is None; training entry points seed one of them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from .config import TrackerConfig
from .denoising import make_denoising_queries
from .losses import ClipCriterion, FrameLoss, FrameTargets, drift_weights
from .model import JitTrackModel, TrackQueries, resize_to_input
from .qim import perturb_track_boxes, select_training_tracks

Frame = Mapping[str, Any]


def _as_tensor(value: Any, dtype: torch.dtype, device: torch.device) -> Tensor:
    if isinstance(value, np.ndarray):
        value = torch.from_numpy(np.ascontiguousarray(value))
    return torch.as_tensor(value, dtype=dtype).to(device)


def clip_images(clip: Sequence[Frame], config: TrackerConfig, device: torch.device) -> Tensor:
    """Stack the clip's images into (T, 3, H, W) at the model size on ``device``."""
    m = config.model
    images = []
    for t, frame in enumerate(clip):
        img = _as_tensor(frame["image"], torch.float32, device)
        if img.dim() != 3 or img.shape[0] != 3:
            raise ValueError(f"frame {t}: image must be (3, H, W), got {tuple(img.shape)}")
        images.append(img)
    return resize_to_input(torch.stack(images), m)


def clip_targets(
    clip: Sequence[Frame], config: TrackerConfig, device: torch.device
) -> list[FrameTargets]:
    """Ground truth of every frame, with drift weights when ``config.drift_loss`` (divided by
    their mean over the clip's objects with ``config.loss.drift_mean_one``)."""
    wh = config.model.image_wh
    out: list[FrameTargets] = []
    prev_boxes = prev_ids = None
    for t, frame in enumerate(clip):
        boxes = _as_tensor(frame["boxes"], torch.float32, device).reshape(-1, 4)
        ids = _as_tensor(frame["ids"], torch.int64, device).reshape(-1)
        if ids.shape[0] != boxes.shape[0]:
            raise ValueError(f"frame {t}: {boxes.shape[0]} boxes but {ids.shape[0]} ids")
        if config.drift_loss:
            w = drift_weights(
                prev_boxes, prev_ids, boxes, ids, wh, config.loss.drift_alpha, config.loss.drift_cap
            )
        else:
            w = torch.ones(boxes.shape[0], device=device)
        out.append(FrameTargets(boxes, ids, w))
        prev_boxes, prev_ids = boxes, ids
    if config.drift_loss and config.loss.drift_mean_one:
        # NaN only when the clip has no objects, and then there is nothing to scale.
        mean = torch.cat([t.drift for t in out]).mean()
        out = [FrameTargets(t.boxes, t.ids, t.drift / mean) for t in out]
    return out


def forward_clip(
    model: JitTrackModel,
    clip: Sequence[Frame],
    criterion: ClipCriterion | None = None,
    generator: torch.Generator | None = None,
) -> dict[str, Tensor]:
    """Run ``clip`` through ``model`` and return its loss dict (``"loss"`` is the total).

    In ``model.training`` mode denoising queries are added (if configured), QIM drops /
    inserts tracks at random and perturbs their reference boxes; in eval mode none of this
    happens (a deterministic validation loss).
    """
    if len(clip) == 0:
        raise ValueError("clip must hold at least one frame")
    config = model.config
    criterion = criterion or ClipCriterion(config)
    device = next(model.parameters()).device
    images = clip_images(clip, config, device)
    targets = clip_targets(clip, config, device)
    enc = model.encode(images)
    tracks = TrackQueries.empty(model.d_model, device)
    track_ids = torch.zeros(0, dtype=torch.long, device=device)
    frame_losses: list[FrameLoss] = []
    qim_cfg = (
        config.qim
        if model.training
        else dataclasses.replace(
            config.qim, drop_prob=0.0, false_track_prob=0.0, ref_noise_prob=0.0
        )
    )
    for t, tgt in enumerate(targets):
        dn = None
        if model.training and config.denoising != "none":
            dn = make_denoising_queries(
                tgt.boxes, config.denoising, config.dn, config.model.image_wh, generator
            )
        out = model.decode_frame(enc, t, tracks, dn)
        fl = criterion.frame_loss(out, tgt, track_ids, dn)
        frame_losses.append(fl)
        if config.loss.free_det_weight > 0 and tracks.num > 0:
            # The run time's detection pass: the same frame without track queries, its
            # detection queries matched to every object (LossConfig.free_det_weight).
            free = model.decode_frame(enc, t, None)
            frame_losses.append(criterion.frame_loss(free, tgt, track_ids[:0], None, free=True))
        if t == len(targets) - 1:
            break
        match = fl.match
        keep, ids = select_training_tracks(
            match.query,
            tgt.ids[match.gt],
            match.iou,
            match.unmatched_det,
            out.boxes[-1].detach(),
            qim_cfg,
            generator,
        )
        tracks = model.propagate(out, keep)
        tracks.boxes = perturb_track_boxes(tracks.boxes, qim_cfg, generator)
        track_ids = ids
    return criterion.combine(frame_losses)
