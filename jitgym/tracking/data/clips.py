"""Training clips for end-to-end (MOTR-style) trackers: a torch ``Dataset`` over sequences.

One item is a clip: ``clip_length`` frames of one sequence, ``stride`` frames apart, with one
set of augmentations shared by every frame of the clip so identities move as in the raw video:

1. Random crop window with the output's aspect ratio. Its size is the largest such window that
   fits the image divided by a zoom drawn from ``zoom_range`` (zoom > 1 enlarges, zoom < 1
   shrinks and pads with black); its position is uniform over the image.
2. The window is resized to ``output_size`` (area interpolation), which is the random resize.
3. With probability ``flip_probability`` the clip is mirrored left-right.

Boxes follow the same transform, are clipped to the output, and are dropped when less than
``min_visible_fraction`` of their area stays inside it.

Determinism: item ``i`` of epoch ``e`` draws everything from
``numpy.random.default_rng([seed, e, i])``, so an item is the same whichever worker loads it.
Call :meth:`MotClipDataset.set_epoch` (and :meth:`MotClipDataset.set_clip_length` where the
schedule changes, see :func:`clip_length_for_epoch`) before building each epoch's iterator; with
``persistent_workers=True`` the workers would keep a stale copy.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import TypedDict

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from jitgym.tracking.data.sequence import MotSequence

__all__ = [
    "DEFAULT_CLIP_LENGTH_SCHEDULE",
    "ClipAugmentation",
    "ClipFrame",
    "ClipSamplerConfig",
    "MotClipDataset",
    "clip_length_for_epoch",
    "collate",
    "sample_augmentation",
]

DEFAULT_CLIP_LENGTH_SCHEDULE: Mapping[int, int] = MappingProxyType({0: 2, 50: 3, 75: 4})
"""First epoch -> clip length: the paper's 2 → 3 → 4 frame schedule."""


def clip_length_for_epoch(
    epoch: int, schedule: Mapping[int, int] = DEFAULT_CLIP_LENGTH_SCHEDULE
) -> int:
    """Clip length in force at ``epoch`` (0-based) under a step schedule.

    Args:
        epoch: Epoch index, ≥ 0.
        schedule: First epoch -> clip length from that epoch on; must contain epoch 0.

    Returns:
        The length of the latest schedule entry whose first epoch is ≤ ``epoch``.
    """
    if epoch < 0:
        raise ValueError(f"epoch must be ≥ 0, got {epoch}")
    if 0 not in schedule:
        raise ValueError(f"schedule must start at epoch 0, got first epochs {sorted(schedule)}")
    bad = {k: v for k, v in schedule.items() if v < 1}
    if bad:
        raise ValueError(f"clip lengths must be ≥ 1, got {bad}")
    return schedule[max(k for k in schedule if k <= epoch)]


@dataclass(frozen=True)
class ClipSamplerConfig:
    """How clips are sampled and augmented.

    Attributes:
        clip_length: Frames per clip (≥ 1); change it per epoch with
            :meth:`MotClipDataset.set_clip_length`.
        max_stride: Largest frame step between consecutive clip frames; each clip draws its
            stride uniformly from ``1 .. max_stride`` and shortens it when the clip would run
            past the sequence end.
        output_size: (width, height) of every output image in pixels.
        zoom_range: (min, max) zoom of the crop window, each > 0; 1 is the largest window of
            the output aspect ratio that fits the image.
        flip_probability: Probability of mirroring a clip left-right, in [0, 1].
        min_visible_fraction: Boxes keeping less than this fraction of their (transformed) area
            inside the output are dropped, in (0, 1].
        min_visibility: Annotated boxes with visibility below this are dropped, in [0, 1].
        seed: Base seed of the per-item random generators.
    """

    clip_length: int = 2
    max_stride: int = 10
    output_size: tuple[int, int] = (256, 144)
    zoom_range: tuple[float, float] = (1.0, 1.5)
    flip_probability: float = 0.5
    min_visible_fraction: float = 0.5
    min_visibility: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.clip_length < 1:
            raise ValueError(f"clip_length must be ≥ 1, got {self.clip_length}")
        if self.max_stride < 1:
            raise ValueError(f"max_stride must be ≥ 1, got {self.max_stride}")
        width, height = self.output_size
        if width < 1 or height < 1:
            raise ValueError(f"output_size must be ≥ (1, 1) px, got {self.output_size}")
        low, high = self.zoom_range
        if not 0 < low <= high:
            raise ValueError(f"zoom_range must satisfy 0 < min ≤ max, got {self.zoom_range}")
        if not 0.0 <= self.flip_probability <= 1.0:
            raise ValueError(f"flip_probability must be in [0, 1], got {self.flip_probability}")
        if not 0.0 < self.min_visible_fraction <= 1.0:
            raise ValueError(
                f"min_visible_fraction must be in (0, 1], got {self.min_visible_fraction}"
            )
        if not 0.0 <= self.min_visibility <= 1.0:
            raise ValueError(f"min_visibility must be in [0, 1], got {self.min_visibility}")
        if self.seed < 0:
            raise ValueError(f"seed must be ≥ 0 (numpy SeedSequence entropy), got {self.seed}")


class ClipFrame(TypedDict):
    """One frame of a clip.

    Keys:
        image: float32 tensor [3, H, W], RGB in [0, 1], H×W = ``output_size`` reversed.
        boxes: float32 tensor [N, 4], normalised ``cx, cy, w, h`` in [0, 1] of the output.
        ids: int64 tensor [N], dataset identities (consistent across the clip).
        shake_deg: camera rotation between the sequence's previous frame and this one in
            degrees (the sequence's per-frame value, not summed over the stride); 0.0 when the
            sequence has no shake data.
        frame: 1-based frame number in the source sequence.
        sequence: source sequence name.
    """

    image: torch.Tensor
    boxes: torch.Tensor
    ids: torch.Tensor
    shake_deg: float
    frame: int
    sequence: str


@dataclass(frozen=True)
class ClipAugmentation:
    """One clip's geometric augmentation, applied identically to every frame.

    Output pixel coordinates are ``x_out = (x - crop_x) * out_w / crop_w`` (then
    ``out_w - x_out`` when ``flip``), ``y_out = (y - crop_y) * out_h / crop_h``.

    Attributes:
        crop_x: Left edge of the crop window in source pixels (may be < 0 when zooming out).
        crop_y: Top edge of the crop window in source pixels.
        crop_w: Window width in source pixels.
        crop_h: Window height in source pixels.
        flip: Mirror left-right after cropping.
    """

    crop_x: int
    crop_y: int
    crop_w: int
    crop_h: int
    flip: bool


def sample_augmentation(
    rng: np.random.Generator, image_size: tuple[int, int], config: ClipSamplerConfig
) -> ClipAugmentation:
    """Draw one clip's crop window and flip.

    Args:
        rng: The clip's generator.
        image_size: (width, height) of the source images in pixels.
        config: Zoom range, output size and flip probability.
    """
    width, height = image_size
    out_w, out_h = config.output_size
    aspect = out_w / out_h
    # Largest window of the output aspect inside the image, then scaled by 1 / zoom.
    base_w = min(width, height * aspect)
    zoom = rng.uniform(*config.zoom_range)
    crop_w = max(1, round(base_w / zoom))
    crop_h = max(1, round(crop_w / aspect))
    # Uniform position: inside the image when the window is smaller, covering it when larger.
    crop_x = int(rng.integers(min(0, width - crop_w), max(0, width - crop_w) + 1))
    crop_y = int(rng.integers(min(0, height - crop_h), max(0, height - crop_h) + 1))
    flip = bool(rng.random() < config.flip_probability)
    return ClipAugmentation(crop_x, crop_y, crop_w, crop_h, flip)


def _apply_to_image(
    image: np.ndarray, augmentation: ClipAugmentation, output_size: tuple[int, int]
) -> np.ndarray:
    """Crop (padding with black outside the image), resize and flip an (H, W, 3) image."""
    a = augmentation
    height, width = image.shape[:2]
    canvas = np.zeros((a.crop_h, a.crop_w, image.shape[2]), dtype=image.dtype)
    x0, y0 = max(a.crop_x, 0), max(a.crop_y, 0)
    x1, y1 = min(a.crop_x + a.crop_w, width), min(a.crop_y + a.crop_h, height)
    if x1 > x0 and y1 > y0:
        canvas[y0 - a.crop_y : y1 - a.crop_y, x0 - a.crop_x : x1 - a.crop_x] = image[y0:y1, x0:x1]
    resized = cv2.resize(canvas, output_size, interpolation=cv2.INTER_AREA)
    return resized[:, ::-1] if a.flip else resized


def _apply_to_boxes(
    box_xywh: np.ndarray,
    augmentation: ClipAugmentation,
    config: ClipSamplerConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Transform (N, 4) source ``xywh`` pixel boxes to normalised ``cx, cy, w, h``.

    Returns:
        ``(boxes, keep)``: (M, 4) float32 normalised boxes of the kept rows and the (N,) bool
        mask of which input rows were kept.
    """
    a = augmentation
    out_w, out_h = config.output_size
    scale_x, scale_y = out_w / a.crop_w, out_h / a.crop_h
    x0 = (box_xywh[:, 0] - a.crop_x) * scale_x
    y0 = (box_xywh[:, 1] - a.crop_y) * scale_y
    x1 = x0 + box_xywh[:, 2] * scale_x
    y1 = y0 + box_xywh[:, 3] * scale_y
    full_area = (x1 - x0) * (y1 - y0)
    cx0, cy0 = np.clip(x0, 0, out_w), np.clip(y0, 0, out_h)
    cx1, cy1 = np.clip(x1, 0, out_w), np.clip(y1, 0, out_h)
    kept_area = (cx1 - cx0) * (cy1 - cy0)
    with np.errstate(divide="ignore", invalid="ignore"):
        fraction = np.where(full_area > 0, kept_area / full_area, 0.0)
    keep = (kept_area > 0) & (fraction >= config.min_visible_fraction)
    cx0, cy0, cx1, cy1 = cx0[keep], cy0[keep], cx1[keep], cy1[keep]
    if a.flip:
        cx0, cx1 = out_w - cx1, out_w - cx0
    boxes = np.stack(
        [
            (cx0 + cx1) / (2 * out_w),
            (cy0 + cy1) / (2 * out_h),
            (cx1 - cx0) / out_w,
            (cy1 - cy0) / out_h,
        ],
        axis=1,
    ).astype(np.float32)
    return boxes.reshape(-1, 4), keep


class MotClipDataset(Dataset):
    """Clips of ``clip_length`` frames from a list of sequences (see the module docstring).

    Item ``i`` is the clip starting at the ``i``-th valid start frame, counting sequences in
    order; a start is valid when ``clip_length`` consecutive frames fit after it, so
    ``len(dataset)`` is ``Σ max(0, length - clip_length + 1)`` and changes with the clip length.

    Args:
        sequences: Sequences with images (``MotSequence.has_images``).
        config: Sampling and augmentation settings.
    """

    def __init__(self, sequences: Sequence[MotSequence], config: ClipSamplerConfig) -> None:
        if not sequences:
            raise ValueError("need at least one sequence")
        without_images = [s.name for s in sequences if not s.has_images]
        if without_images:
            raise ValueError(f"sequences read without images cannot give clips: {without_images}")
        self.sequences = tuple(sequences)
        self.config = config
        self._epoch = 0
        self._clip_length = config.clip_length
        self._first_index = np.zeros(1, dtype=np.int64)
        self.set_clip_length(config.clip_length)

    @property
    def clip_length(self) -> int:
        """Frames per clip in force now."""
        return self._clip_length

    @property
    def epoch(self) -> int:
        """Epoch used to seed the items."""
        return self._epoch

    def set_clip_length(self, clip_length: int) -> None:
        """Change the frames per clip (the length schedule); this changes ``len(self)``.

        Raises:
            ValueError: ``clip_length < 1`` or no sequence has ``clip_length`` frames.
        """
        if clip_length < 1:
            raise ValueError(f"clip_length must be ≥ 1, got {clip_length}")
        starts = np.array([max(0, s.length - clip_length + 1) for s in self.sequences])
        if starts.sum() == 0:
            longest = max(s.length for s in self.sequences)
            raise ValueError(
                f"clip_length {clip_length} is longer than every sequence (longest {longest})"
            )
        self._clip_length = clip_length
        self._first_index = np.concatenate([[0], np.cumsum(starts)])

    def set_epoch(self, epoch: int) -> None:
        """Set the epoch that seeds every item (so each epoch sees new augmentations)."""
        if epoch < 0:
            raise ValueError(f"epoch must be ≥ 0, got {epoch}")
        self._epoch = epoch

    def __len__(self) -> int:
        return int(self._first_index[-1])

    def clip_frames(self, index: int, rng: np.random.Generator) -> tuple[MotSequence, np.ndarray]:
        """The sequence and (clip_length,) int64 1-based frames of item ``index``."""
        sequence_index = int(np.searchsorted(self._first_index, index, side="right") - 1)
        sequence = self.sequences[sequence_index]
        start = 1 + index - int(self._first_index[sequence_index])
        stride = int(rng.integers(1, self.config.max_stride + 1))
        if self._clip_length > 1:
            # Longest stride that still ends on or before the last frame.
            stride = min(stride, (sequence.length - start) // (self._clip_length - 1))
        return sequence, start + stride * np.arange(self._clip_length, dtype=np.int64)

    def __getitem__(self, index: int) -> list[ClipFrame]:
        if not 0 <= index < len(self):
            raise IndexError(f"clip index must be in 0..{len(self) - 1}, got {index}")
        rng = np.random.default_rng([self.config.seed, self._epoch, index])
        sequence, frames = self.clip_frames(index, rng)
        augmentation = sample_augmentation(rng, (sequence.width, sequence.height), self.config)
        clip: list[ClipFrame] = []
        for t in frames.tolist():
            path = sequence.image_path(t)
            bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if bgr is None:
                raise FileNotFoundError(f"cannot read image {path}")
            if bgr.shape[1] != sequence.width or bgr.shape[0] != sequence.height:
                raise ValueError(
                    f"{path} is {bgr.shape[1]}x{bgr.shape[0]} px, sequence {sequence.name} "
                    f"says {sequence.width}x{sequence.height}"
                )
            rgb = _apply_to_image(
                cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), augmentation, self.config.output_size
            )
            visible = sequence.visibility[t] >= self.config.min_visibility
            boxes, keep = _apply_to_boxes(sequence.boxes[t][visible], augmentation, self.config)
            ids = sequence.ids[t][visible][keep]
            image = torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1)))
            shake = 0.0 if sequence.shake_deg is None else float(sequence.shake_deg[t - 1])
            clip.append(
                ClipFrame(
                    image=image.to(torch.float32).div_(255.0),
                    boxes=torch.from_numpy(boxes),
                    ids=torch.from_numpy(ids.astype(np.int64)),
                    shake_deg=shake,
                    frame=int(t),
                    sequence=sequence.name,
                )
            )
        return clip


def collate(batch: list[list[ClipFrame]]) -> list[list[ClipFrame]]:
    """``DataLoader`` collate function that keeps clips as lists (boxes differ in count)."""
    return list(batch)
