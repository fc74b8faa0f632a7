"""The one sequence type every multi-object tracking reader produces.

Conventions used throughout :mod:`jitgym.tracking`:

- Frames are 1-based (``1 .. length``), as in MOTChallenge, VisDrone and UAVDT files.
- Boxes are ``xywh`` in pixels of the original image: top-left x, top-left y, width, height,
  with x to the right and y down from the image's top-left corner.
- Identities are dataset-native whole numbers (``≥ 0``), unique within a frame.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np

from jitgym.types import xywh_to_xyxy

__all__ = [
    "MotSequence",
    "box_fraction_in_regions",
    "outside_regions_mask",
]


def _frozen(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


_EMPTY_BOXES = _frozen(np.zeros((0, 4), dtype=np.float32))
_EMPTY_IDS = _frozen(np.zeros(0, dtype=np.int64))
_EMPTY_FLOATS = _frozen(np.zeros(0, dtype=np.float32))


@dataclass(frozen=True, eq=False)
class MotSequence:
    """A video sequence with per-frame box annotations.

    Every frame ``1 .. length`` has an entry in each per-frame mapping (possibly empty arrays),
    and row ``i`` of ``boxes[t]``, ``ids[t]``, ``visibility[t]`` and ``classes[t]`` describe
    the same object. Arrays are read-only; build a new sequence to change annotations.

    Attributes:
        name: Sequence name (its folder or file stem in the dataset).
        frame_rate: Frames per second.
        length: Number of frames.
        width: Image width in pixels.
        height: Image height in pixels.
        image_paths: ``length`` image files, ``image_paths[t - 1]`` is frame ``t``; empty when
            the sequence was read without images (annotation-only use such as scoring).
        boxes: frame -> (N, 4) float32 ``xywh`` pixels (top-left x, y, width, height).
        ids: frame -> (N,) int64 identities.
        visibility: frame -> (N,) float32 visible fraction of each box in [0, 1].
        classes: frame -> (N,) int64 dataset-native class ids (see each reader).
        ignore_regions: frame -> (M, 4) float32 ``xywh`` pixels; areas whose objects are not
            annotated and must not be counted for or against a tracker.
        shake_deg: (length,) float64 or None; camera rotation between frame ``t - 1`` and frame
            ``t`` in degrees (entry 0, for frame 1, is 0), as written by the synthetic generator.
        shake_px: (length,) float64 or None; image displacement between frame ``t - 1`` and
            frame ``t`` in pixels.
    """

    name: str
    frame_rate: float
    length: int
    width: int
    height: int
    image_paths: tuple[Path, ...]
    boxes: Mapping[int, np.ndarray]
    ids: Mapping[int, np.ndarray]
    visibility: Mapping[int, np.ndarray]
    classes: Mapping[int, np.ndarray]
    ignore_regions: Mapping[int, np.ndarray]
    shake_deg: np.ndarray | None = None
    shake_px: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("sequence name must be a non-empty string")
        if not (self.frame_rate > 0):
            raise ValueError(f"{self.name}: frame_rate must be > 0 fps, got {self.frame_rate}")
        if self.length < 1:
            raise ValueError(f"{self.name}: length must be ≥ 1 frame, got {self.length}")
        if self.width < 1 or self.height < 1:
            raise ValueError(
                f"{self.name}: image size must be ≥ 1x1 px, got {self.width}x{self.height}"
            )
        if self.image_paths and len(self.image_paths) != self.length:
            raise ValueError(
                f"{self.name}: {len(self.image_paths)} image paths for {self.length} frames; "
                "give one per frame or none"
            )
        object.__setattr__(self, "image_paths", tuple(Path(p) for p in self.image_paths))
        frames = range(1, self.length + 1)
        fields = {
            "boxes": (np.float32, (4,), _EMPTY_BOXES),
            "ids": (np.int64, (), _EMPTY_IDS),
            "visibility": (np.float32, (), _EMPTY_FLOATS),
            "classes": (np.int64, (), _EMPTY_IDS),
            "ignore_regions": (np.float32, (4,), _EMPTY_BOXES),
        }
        normalised: dict[str, dict[int, np.ndarray]] = {}
        for field_name, (dtype, tail, empty) in fields.items():
            mapping: Mapping[int, np.ndarray] = getattr(self, field_name)
            unknown = sorted(set(mapping) - set(frames))
            if unknown:
                raise ValueError(
                    f"{self.name}: {field_name} has frames {unknown[:5]} outside 1..{self.length}"
                )
            out: dict[int, np.ndarray] = {}
            for t in frames:
                value = mapping.get(t)
                if value is None:
                    out[t] = empty
                    continue
                array = np.array(value, dtype=dtype, copy=True)
                if array.ndim == 1 and tail == (4,) and array.size == 0:
                    array = array.reshape(0, 4)
                if array.shape[1:] != tail:
                    raise ValueError(
                        f"{self.name}: {field_name}[{t}] must have shape (N{', 4' if tail else ''})"
                        f", got {array.shape}"
                    )
                out[t] = _frozen(array)
            normalised[field_name] = out
        for t in frames:
            count = normalised["boxes"][t].shape[0]
            for field_name in ("ids", "visibility", "classes"):
                if normalised[field_name][t].shape[0] != count:
                    raise ValueError(
                        f"{self.name}: frame {t} has {count} boxes but "
                        f"{normalised[field_name][t].shape[0]} {field_name}"
                    )
            ids_t = normalised["ids"][t]
            if np.unique(ids_t).size != ids_t.size:
                raise ValueError(f"{self.name}: frame {t} repeats an identity: {ids_t.tolist()}")
        for field_name, out in normalised.items():
            object.__setattr__(self, field_name, MappingProxyType(out))
        for field_name in ("shake_deg", "shake_px"):
            value = getattr(self, field_name)
            if value is None:
                continue
            array = np.array(value, dtype=np.float64, copy=True)
            if array.shape != (self.length,):
                raise ValueError(
                    f"{self.name}: {field_name} must have shape ({self.length},), got {array.shape}"
                )
            object.__setattr__(self, field_name, _frozen(array))

    @property
    def frames(self) -> range:
        """The frame numbers ``1 .. length``."""
        return range(1, self.length + 1)

    @property
    def num_boxes(self) -> int:
        """Total number of annotated boxes over all frames."""
        return sum(int(b.shape[0]) for b in self.boxes.values())

    @property
    def has_images(self) -> bool:
        """Whether :attr:`image_paths` lists one image per frame."""
        return bool(self.image_paths)

    def image_path(self, frame: int) -> Path:
        """The image file of ``frame`` (1-based)."""
        if not self.image_paths:
            raise ValueError(f"{self.name}: sequence was read without images")
        if frame not in self.frames:
            raise ValueError(f"{self.name}: frame must be in 1..{self.length}, got {frame}")
        return self.image_paths[frame - 1]

    @classmethod
    def from_flat(
        cls,
        *,
        name: str,
        frame_rate: float,
        length: int,
        width: int,
        height: int,
        image_paths: tuple[Path, ...],
        frame: np.ndarray,
        track_id: np.ndarray,
        box_xywh: np.ndarray,
        visibility: np.ndarray,
        category: np.ndarray,
        ignore_frame: np.ndarray | None = None,
        ignore_xywh: np.ndarray | None = None,
        shake_deg: np.ndarray | None = None,
        shake_px: np.ndarray | None = None,
    ) -> MotSequence:
        """Build a sequence from one row per box, as annotation files store them.

        Args:
            frame: (K,) int, 1-based frame of each box.
            track_id: (K,) int identities.
            box_xywh: (K, 4) float ``xywh`` pixels.
            visibility: (K,) float visible fraction in [0, 1].
            category: (K,) int class ids.
            ignore_frame: (M,) int frames of ignore regions, or None for none.
            ignore_xywh: (M, 4) float ``xywh`` pixels of the ignore regions.
            The other arguments are the fields of :class:`MotSequence`.
        """
        frame = np.asarray(frame, dtype=np.int64)
        outside = np.flatnonzero((frame < 1) | (frame > length))
        if outside.size:
            raise ValueError(f"{name}: box frame {int(frame[outside[0]])} is outside 1..{length}")
        order = np.argsort(frame, kind="stable")
        columns = {
            "boxes": np.asarray(box_xywh, dtype=np.float32).reshape(-1, 4)[order],
            "ids": np.asarray(track_id, dtype=np.int64)[order],
            "visibility": np.asarray(visibility, dtype=np.float32)[order],
            "classes": np.asarray(category, dtype=np.int64)[order],
        }
        sorted_frames = frame[order]
        starts = np.searchsorted(sorted_frames, np.arange(1, length + 2))
        per_frame: dict[str, dict[int, np.ndarray]] = {key: {} for key in columns}
        for t in range(1, length + 1):
            lo, hi = starts[t - 1], starts[t]
            if hi > lo:
                for key, values in columns.items():
                    per_frame[key][t] = values[lo:hi]
        regions: dict[int, np.ndarray] = {}
        if ignore_frame is not None and ignore_xywh is not None:
            ignore_frame = np.asarray(ignore_frame, dtype=np.int64)
            ignore_xywh = np.asarray(ignore_xywh, dtype=np.float32).reshape(-1, 4)
            for t in np.unique(ignore_frame):
                if not 1 <= t <= length:
                    raise ValueError(f"{name}: ignore-region frame {int(t)} outside 1..{length}")
                regions[int(t)] = ignore_xywh[ignore_frame == t]
        return cls(
            name=name,
            frame_rate=frame_rate,
            length=length,
            width=width,
            height=height,
            image_paths=image_paths,
            boxes=per_frame["boxes"],
            ids=per_frame["ids"],
            visibility=per_frame["visibility"],
            classes=per_frame["classes"],
            ignore_regions=regions,
            shake_deg=shake_deg,
            shake_px=shake_px,
        )

    def to_flat(self) -> dict[str, np.ndarray]:
        """All boxes as one row each, in frame order.

        Returns:
            ``frame`` (K,) int64, ``track_id`` (K,) int64, ``box_xywh`` (K, 4) float32,
            ``visibility`` (K,) float32, ``category`` (K,) int64, ``ignore_frame`` (M,) int64 and
            ``ignore_xywh`` (M, 4) float32.
        """
        frames = list(self.frames)
        counts = [self.boxes[t].shape[0] for t in frames]
        region_counts = [self.ignore_regions[t].shape[0] for t in frames]
        return {
            "frame": np.repeat(np.asarray(frames, dtype=np.int64), counts),
            "track_id": np.concatenate([self.ids[t] for t in frames]),
            "box_xywh": np.concatenate([self.boxes[t] for t in frames]).reshape(-1, 4),
            "visibility": np.concatenate([self.visibility[t] for t in frames]),
            "category": np.concatenate([self.classes[t] for t in frames]),
            "ignore_frame": np.repeat(np.asarray(frames, dtype=np.int64), region_counts),
            "ignore_xywh": np.concatenate([self.ignore_regions[t] for t in frames]).reshape(-1, 4),
        }


def box_fraction_in_regions(box_xywh: np.ndarray, region_xywh: np.ndarray) -> np.ndarray:
    """Largest fraction of each box's area that lies inside any one region.

    This is the intersection-over-box-area (IoA) test of the VisDrone and UAVDT toolkits, taken
    per region (overlapping regions are not merged).

    Args:
        box_xywh: (N, 4) boxes, ``xywh`` pixels.
        region_xywh: (M, 4) regions, ``xywh`` pixels.

    Returns:
        (N,) float64 in [0, 1]; 0 for boxes of zero area or when there are no regions.
    """
    boxes = xywh_to_xyxy(np.asarray(box_xywh, dtype=np.float64).reshape(-1, 4))
    regions = xywh_to_xyxy(np.asarray(region_xywh, dtype=np.float64).reshape(-1, 4))
    if boxes.shape[0] == 0 or regions.shape[0] == 0:
        return np.zeros(boxes.shape[0], dtype=np.float64)
    inter_w = np.clip(
        np.minimum(boxes[:, None, 2], regions[None, :, 2])
        - np.maximum(boxes[:, None, 0], regions[None, :, 0]),
        0.0,
        None,
    )
    inter_h = np.clip(
        np.minimum(boxes[:, None, 3], regions[None, :, 3])
        - np.maximum(boxes[:, None, 1], regions[None, :, 1]),
        0.0,
        None,
    )
    area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    fraction = np.zeros(boxes.shape[0], dtype=np.float64)
    positive = area > 0
    fraction[positive] = (inter_w * inter_h)[positive].max(axis=1) / area[positive]
    return fraction


def outside_regions_mask(
    frame: np.ndarray,
    box_xywh: np.ndarray,
    region_frame: np.ndarray,
    region_xywh: np.ndarray,
    max_fraction: float,
) -> np.ndarray:
    """Which boxes to keep: those with less than ``max_fraction`` of their area in a region.

    Args:
        frame: (K,) int frames of the boxes.
        box_xywh: (K, 4) boxes, ``xywh`` pixels.
        region_frame: (M,) int frames of the regions (a region applies to its frame only).
        region_xywh: (M, 4) regions, ``xywh`` pixels.
        max_fraction: In (0, 1]; a box with ``fraction ≥ max_fraction`` inside one region of its
            frame is dropped (0.5 in the VisDrone toolkit).

    Returns:
        (K,) bool, True for boxes to keep.
    """
    if not 0.0 < max_fraction <= 1.0:
        raise ValueError(f"max_fraction must be in (0, 1], got {max_fraction}")
    frame = np.asarray(frame, dtype=np.int64)
    region_frame = np.asarray(region_frame, dtype=np.int64)
    keep = np.ones(frame.shape[0], dtype=bool)
    for t in np.unique(region_frame):
        rows = np.flatnonzero(frame == t)
        if rows.size:
            fraction = box_fraction_in_regions(box_xywh[rows], region_xywh[region_frame == t])
            keep[rows] = fraction < max_fraction
    return keep
