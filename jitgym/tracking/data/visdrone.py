"""VisDrone2019-MOT sequences.

Layout of a split folder (e.g. ``VisDrone2019-MOT-val/``)::

    sequences/<seq>/0000001.jpg     one image per frame, 7-digit 1-based frame number
    annotations/<seq>.txt           frame,target_id,left,top,width,height,score,category,
                                    truncation,occlusion

Columns: 1-based frame; identity; box top-left x, y, width, height in pixels; ``score`` (in
ground truth 1 = considered, 0 = ignored); ``category`` (see :data:`VISDRONE_CATEGORIES`);
``truncation`` (0 none, 1 for 1–50 % outside the image); ``occlusion`` (0 none, 1 partial
1–50 %, 2 heavy 50–100 %).

Reading follows the VisDrone MOT toolkit: rows of category 0 ("ignored regions") and 11
("others") become per-frame ignore regions; score-0 rows are dropped; by default only the five
scored classes (:data:`VISDRONE_MOT_EVAL_CLASSES`) are kept, and boxes with at least half of
their area inside one ignore region of their frame are dropped. Visibility is the midpoint of
the visible fraction each occlusion level stands for (:data:`VISDRONE_OCCLUSION_VISIBILITY`).
"""

from __future__ import annotations

from collections.abc import Collection
from pathlib import Path

import numpy as np

from jitgym.tracking.data._shared import check_frames_within, sequence_images
from jitgym.tracking.data.sequence import MotSequence, outside_regions_mask
from jitgym.tracking.data.textrows import format_number, read_numeric_rows

__all__ = [
    "VISDRONE_CATEGORIES",
    "VISDRONE_FORMAT",
    "VISDRONE_IGNORE_CATEGORIES",
    "VISDRONE_MOT_EVAL_CLASSES",
    "VISDRONE_OCCLUSION_VISIBILITY",
    "find_visdrone_sequences",
    "read_visdrone_sequence",
    "read_visdrone_split",
    "write_visdrone_annotations",
]

VISDRONE_FORMAT = "frame,target_id,left,top,width,height,score,category,truncation,occlusion"
VISDRONE_CATEGORIES: dict[int, str] = {
    0: "ignored region",
    1: "pedestrian",
    2: "people",
    3: "bicycle",
    4: "car",
    5: "van",
    6: "truck",
    7: "tricycle",
    8: "awning-tricycle",
    9: "bus",
    10: "motor",
    11: "others",
}
VISDRONE_MOT_EVAL_CLASSES: tuple[int, ...] = (1, 4, 5, 6, 9)
"""Pedestrian, car, van, truck, bus: the classes the VisDrone MOT evaluation scores."""
VISDRONE_IGNORE_CATEGORIES: tuple[int, ...] = (0, 11)
"""Categories whose boxes are ignore regions, not objects."""
VISDRONE_OCCLUSION_VISIBILITY: dict[int, float] = {0: 1.0, 1: 0.75, 2: 0.25}
"""Occlusion level -> visibility: 0 % occluded -> 1, 1–50 % -> 0.75, 50–100 % -> 0.25."""

_IMAGE_PATTERN = r"(\d{7})\.jpg"


def read_visdrone_sequence(
    root: Path,
    name: str,
    *,
    classes: Collection[int] | None = VISDRONE_MOT_EVAL_CLASSES,
    frame_rate: float = 30.0,
    require_images: bool = True,
    image_size: tuple[int, int] | None = None,
    ignore_overlap: float | None = 0.5,
) -> MotSequence:
    """Read one VisDrone2019-MOT sequence.

    Args:
        root: The split folder holding ``sequences/`` and ``annotations/``.
        name: Sequence name, e.g. ``uav0000086_00000_v``.
        classes: Object categories to keep (default: the five scored classes), or None for
            every object category (1–10).
        frame_rate: Frames per second; the annotation files do not state it.
        require_images: If False and ``sequences/<name>/`` is missing, the sequence is read
            without images: its length is the last annotated frame and ``image_size`` is needed.
        image_size: (width, height) pixels, used when there are no images.
        ignore_overlap: Drop boxes with at least this fraction of their area inside one ignore
            region of their frame (0.5 as in the toolkit); None keeps them.

    Returns:
        The sequence; ``classes`` hold VisDrone category ids and ``ignore_regions`` the
        category 0 / 11 boxes.

    Raises:
        FileNotFoundError: the annotation file or (with ``require_images``) the image folder
            is missing; the path is named.
        ValueError: a malformed annotation line (file and line named), an occlusion level not
            in 0..2, an annotated frame beyond the number of images, or an unknown class.
    """
    if classes is not None:
        object_categories = set(VISDRONE_CATEGORIES) - set(VISDRONE_IGNORE_CATEGORIES)
        unknown = sorted(set(classes) - object_categories)
        if unknown:
            raise ValueError(
                f"classes {unknown} are not VisDrone object categories; choose from 1..10"
            )
    annotation_path = root / "annotations" / f"{name}.txt"
    rows = read_numeric_rows(
        annotation_path, min_columns=10, columns=10, format_hint=VISDRONE_FORMAT
    )
    frame = rows.integer_column(0, "frame", minimum=1)
    track_id = rows.integer_column(1, "target_id")
    rows.check_nonnegative(4, "width")
    rows.check_nonnegative(5, "height")
    score = rows.column(6)
    category = rows.integer_column(7, "category", minimum=0)
    occlusion = rows.integer_column(9, "occlusion", minimum=0)
    unknown_category = np.flatnonzero(~np.isin(category, list(VISDRONE_CATEGORIES)))
    if unknown_category.size:
        row = int(unknown_category[0])
        raise rows.error(row, f"category {int(category[row])} is not in 0..11")

    is_region = np.isin(category, VISDRONE_IGNORE_CATEGORIES)
    is_object = ~is_region & (score != 0)
    if classes is not None:
        is_object &= np.isin(category, np.asarray(list(classes), dtype=np.int64))
    bad_occlusion = np.flatnonzero(
        is_object & ~np.isin(occlusion, list(VISDRONE_OCCLUSION_VISIBILITY))
    )
    if bad_occlusion.size:
        row = int(bad_occlusion[0])
        raise rows.error(row, f"occlusion must be 0, 1 or 2, got {int(occlusion[row])}")
    negative_id = np.flatnonzero(is_object & (track_id < 0))
    if negative_id.size:
        row = int(negative_id[0])
        raise rows.error(row, f"target_id must be ≥ 0, got {int(track_id[row])}")
    rows.check_unique_per_frame(frame, track_id, np.flatnonzero(is_object))

    box = rows.values[:, 2:6]
    if ignore_overlap is not None:
        is_object &= outside_regions_mask(
            frame, box, frame[is_region], box[is_region], ignore_overlap
        )

    image_paths, length, width, height = sequence_images(
        root / "sequences" / name,
        _IMAGE_PATTERN,
        name,
        require_images,
        image_size,
        int(frame.max(initial=1)),
    )
    check_frames_within(rows, frame, length)

    visibility_lookup = np.array(
        [VISDRONE_OCCLUSION_VISIBILITY.get(level, 1.0) for level in range(3)], dtype=np.float32
    )
    return MotSequence.from_flat(
        name=name,
        frame_rate=frame_rate,
        length=length,
        width=width,
        height=height,
        image_paths=image_paths,
        frame=frame[is_object],
        track_id=track_id[is_object],
        box_xywh=box[is_object],
        visibility=visibility_lookup[occlusion[is_object]],
        category=category[is_object],
        ignore_frame=frame[is_region],
        ignore_xywh=box[is_region],
    )


def find_visdrone_sequences(root: Path) -> list[str]:
    """Names of the annotated sequences of a split folder (``annotations/*.txt``), sorted.

    Raises:
        FileNotFoundError: ``root/annotations`` does not exist or is empty.
    """
    annotation_dir = root / "annotations"
    if not annotation_dir.is_dir():
        raise FileNotFoundError(f"VisDrone annotation folder not found: {annotation_dir}")
    names = sorted(p.stem for p in annotation_dir.glob("*.txt"))
    if not names:
        raise FileNotFoundError(f"no annotation files (*.txt) in {annotation_dir}")
    return names


def read_visdrone_split(
    root: Path,
    *,
    classes: Collection[int] | None = VISDRONE_MOT_EVAL_CLASSES,
    frame_rate: float = 30.0,
    require_images: bool = True,
    ignore_overlap: float | None = 0.5,
) -> list[MotSequence]:
    """Read every annotated sequence of a split folder (see :func:`read_visdrone_sequence`)."""
    return [
        read_visdrone_sequence(
            root,
            name,
            classes=classes,
            frame_rate=frame_rate,
            require_images=require_images,
            ignore_overlap=ignore_overlap,
        )
        for name in find_visdrone_sequences(root)
    ]


def _occlusion_level(visibility: float) -> int:
    """Inverse of :data:`VISDRONE_OCCLUSION_VISIBILITY` for any visibility in [0, 1]."""
    if visibility >= 1.0:
        return 0
    return 1 if visibility >= 0.5 else 2


def write_visdrone_annotations(sequence: MotSequence, path: Path) -> None:
    """Write ``annotations/<seq>.txt`` rows for a sequence.

    Objects get score 1, truncation 0 and the occlusion level of their visibility (1 -> 0,
    [0.5, 1) -> 1, below 0.5 -> 2); ignore regions are written as category-0 rows with
    target_id 0 and score 0. ``sequence.classes`` must hold VisDrone categories.
    """
    lines: list[str] = []
    for t in sequence.frames:
        for i in np.argsort(sequence.ids[t], kind="stable"):
            x, y, w, h = (format_number(v, 2) for v in sequence.boxes[t][i])
            lines.append(
                f"{t},{int(sequence.ids[t][i])},{x},{y},{w},{h},1,{int(sequence.classes[t][i])},0,"
                f"{_occlusion_level(float(sequence.visibility[t][i]))}"
            )
        for region in sequence.ignore_regions[t]:
            x, y, w, h = (format_number(v, 2) for v in region)
            lines.append(f"{t},0,{x},{y},{w},{h},0,0,0,0")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(line + "\n" for line in lines), encoding="utf-8")
