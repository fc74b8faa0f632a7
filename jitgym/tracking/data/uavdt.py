"""UAVDT (UAV-benchmark-M) multi-object tracking sequences.

Layout (the images and the annotations ship as two archives)::

    UAV-benchmark-M/M0101/img000001.jpg          one image per frame, 6-digit 1-based number
    UAV-benchmark-MOTD_v1.0/GT/M0101_gt_whole.txt
    UAV-benchmark-MOTD_v1.0/GT/M0101_gt_ignore.txt

``*_gt_whole.txt`` rows: ``frame,id,left,top,width,height,out_of_view,occlusion,category``
(pixels; out_of_view 1 no-out, 2 medium-out, 3 small-out; occlusion 1 no-occ, 2 large-occ
70–100 %, 3 medium-occ 30–70 %, 4 small-occ 1–30 %; category 1 car, 2 truck, 3 bus).
``*_gt_ignore.txt`` holds ignore regions in the same column layout (only frame and box are
used, at least 6 columns); detections there must not be scored.

Visibility is the midpoint of the visible fraction each occlusion level stands for
(:data:`UAVDT_OCCLUSION_VISIBILITY`); out_of_view is not used. UAVDT is usually scored as one
"vehicle" class, so all three categories are kept by default.
"""

from __future__ import annotations

from collections.abc import Collection
from pathlib import Path

import numpy as np

from jitgym.tracking.data._shared import check_frames_within, sequence_images
from jitgym.tracking.data.sequence import MotSequence, outside_regions_mask
from jitgym.tracking.data.textrows import format_number, read_numeric_rows

__all__ = [
    "UAVDT_CATEGORIES",
    "UAVDT_FORMAT",
    "UAVDT_OCCLUSION_VISIBILITY",
    "find_uavdt_sequences",
    "read_uavdt_sequence",
    "read_uavdt_split",
    "write_uavdt_annotations",
]

UAVDT_FORMAT = "frame,id,left,top,width,height,out_of_view,occlusion,category"
UAVDT_CATEGORIES: dict[int, str] = {1: "car", 2: "truck", 3: "bus"}
UAVDT_OCCLUSION_VISIBILITY: dict[int, float] = {1: 1.0, 2: 0.15, 3: 0.5, 4: 0.85}
"""Occlusion level -> visibility: no-occ 1, large-occ (70–100 % occluded) 0.15,
medium-occ (30–70 %) 0.5, small-occ (1–30 %) 0.85."""

_IMAGE_PATTERN = r"img(\d{6})\.jpg"


def read_uavdt_sequence(
    image_root: Path,
    name: str,
    *,
    gt_dir: Path | None = None,
    classes: Collection[int] | None = (1, 2, 3),
    frame_rate: float = 30.0,
    require_images: bool = True,
    image_size: tuple[int, int] | None = None,
    ignore_overlap: float | None = 0.5,
) -> MotSequence:
    """Read one UAVDT sequence.

    Args:
        image_root: Folder holding the sequence image folders (``UAV-benchmark-M``).
        name: Sequence name, e.g. ``M0101``.
        gt_dir: Folder with ``<name>_gt_whole.txt`` and ``<name>_gt_ignore.txt``; default
            ``image_root / "GT"``. A missing ignore file means no ignore regions.
        classes: Categories to keep (1 car, 2 truck, 3 bus), or None for all.
        frame_rate: Frames per second (UAVDT is recorded at 30 fps).
        require_images: If False and the image folder is missing, read annotations only: the
            length is the last annotated frame and ``image_size`` is needed.
        image_size: (width, height) pixels, used when there are no images.
        ignore_overlap: Drop boxes with at least this fraction of their area inside one ignore
            region of their frame; None keeps them.

    Raises:
        FileNotFoundError: ``<name>_gt_whole.txt`` or (with ``require_images``) the image
            folder is missing; the path is named.
        ValueError: a malformed line (file and line named), an occlusion level not in 1..4, a
            category not in 1..3 or an annotated frame beyond the number of images.
    """
    if classes is not None and not set(classes) <= set(UAVDT_CATEGORIES):
        raise ValueError(
            f"classes {sorted(set(classes) - set(UAVDT_CATEGORIES))} are not UAVDT categories; "
            f"choose from {UAVDT_CATEGORIES}"
        )
    gt_dir = image_root / "GT" if gt_dir is None else gt_dir
    rows = read_numeric_rows(
        gt_dir / f"{name}_gt_whole.txt", min_columns=9, columns=9, format_hint=UAVDT_FORMAT
    )
    frame = rows.integer_column(0, "frame", minimum=1)
    track_id = rows.integer_column(1, "id", minimum=0)
    rows.check_nonnegative(4, "width")
    rows.check_nonnegative(5, "height")
    occlusion = rows.integer_column(7, "occlusion")
    category = rows.integer_column(8, "category")
    bad = np.flatnonzero(~np.isin(occlusion, list(UAVDT_OCCLUSION_VISIBILITY)))
    if bad.size:
        raise rows.error(int(bad[0]), f"occlusion must be 1..4, got {int(occlusion[bad[0]])}")
    bad = np.flatnonzero(~np.isin(category, list(UAVDT_CATEGORIES)))
    if bad.size:
        raise rows.error(int(bad[0]), f"category must be 1..3, got {int(category[bad[0]])}")
    rows.check_unique_per_frame(frame, track_id)
    box = rows.values[:, 2:6]

    ignore_path = gt_dir / f"{name}_gt_ignore.txt"
    if ignore_path.is_file():
        ignore_rows = read_numeric_rows(
            ignore_path, min_columns=6, columns=6, format_hint=UAVDT_FORMAT
        )
        ignore_frame = ignore_rows.integer_column(0, "frame", minimum=1)
        ignore_rows.check_nonnegative(4, "width")
        ignore_rows.check_nonnegative(5, "height")
        ignore_box = ignore_rows.values[:, 2:6]
    else:
        ignore_frame = np.zeros(0, dtype=np.int64)
        ignore_box = np.zeros((0, 4))

    keep = np.ones(len(rows), dtype=bool)
    if classes is not None:
        keep &= np.isin(category, np.asarray(list(classes), dtype=np.int64))
    if ignore_overlap is not None:
        keep &= outside_regions_mask(frame, box, ignore_frame, ignore_box, ignore_overlap)

    last_frame = max(int(frame.max(initial=1)), int(ignore_frame.max(initial=1)))
    image_paths, length, width, height = sequence_images(
        image_root / name, _IMAGE_PATTERN, name, require_images, image_size, last_frame
    )
    check_frames_within(rows, frame, length)
    if ignore_frame.size and ignore_frame.max() > length:
        raise ValueError(
            f"{ignore_path}: ignore-region frame {int(ignore_frame.max())} is beyond the "
            f"{length} images"
        )

    visibility = np.array([UAVDT_OCCLUSION_VISIBILITY[int(level)] for level in occlusion[keep]])
    return MotSequence.from_flat(
        name=name,
        frame_rate=frame_rate,
        length=length,
        width=width,
        height=height,
        image_paths=image_paths,
        frame=frame[keep],
        track_id=track_id[keep],
        box_xywh=box[keep],
        visibility=visibility,
        category=category[keep],
        ignore_frame=ignore_frame,
        ignore_xywh=ignore_box,
    )


def find_uavdt_sequences(gt_dir: Path) -> list[str]:
    """Sequence names with a ``<name>_gt_whole.txt`` in ``gt_dir``, sorted.

    Raises:
        FileNotFoundError: ``gt_dir`` does not exist or holds no ``*_gt_whole.txt``.
    """
    if not gt_dir.is_dir():
        raise FileNotFoundError(f"UAVDT GT folder not found: {gt_dir}")
    suffix = "_gt_whole.txt"
    names = sorted(p.name[: -len(suffix)] for p in gt_dir.glob(f"*{suffix}"))
    if not names:
        raise FileNotFoundError(f"no *{suffix} files in {gt_dir}")
    return names


def read_uavdt_split(
    image_root: Path,
    *,
    gt_dir: Path | None = None,
    classes: Collection[int] | None = (1, 2, 3),
    frame_rate: float = 30.0,
    require_images: bool = True,
    ignore_overlap: float | None = 0.5,
) -> list[MotSequence]:
    """Read every sequence listed in ``gt_dir`` (see :func:`read_uavdt_sequence`)."""
    gt_dir = image_root / "GT" if gt_dir is None else gt_dir
    return [
        read_uavdt_sequence(
            image_root,
            name,
            gt_dir=gt_dir,
            classes=classes,
            frame_rate=frame_rate,
            require_images=require_images,
            ignore_overlap=ignore_overlap,
        )
        for name in find_uavdt_sequences(gt_dir)
    ]


def _occlusion_level(visibility: float) -> int:
    """Nearest UAVDT occlusion level for a visibility in [0, 1]."""
    levels = list(UAVDT_OCCLUSION_VISIBILITY)
    centres = np.array([UAVDT_OCCLUSION_VISIBILITY[level] for level in levels])
    return levels[int(np.argmin(np.abs(centres - visibility)))]


def write_uavdt_annotations(sequence: MotSequence, gt_dir: Path) -> None:
    """Write ``<name>_gt_whole.txt`` and ``<name>_gt_ignore.txt`` into ``gt_dir``.

    Objects get out_of_view 1 and the occlusion level nearest their visibility; ignore
    regions are written with id -1 and -1 attribute columns. ``sequence.classes`` must hold
    UAVDT categories.
    """
    whole: list[str] = []
    ignore: list[str] = []
    for t in sequence.frames:
        for i in np.argsort(sequence.ids[t], kind="stable"):
            x, y, w, h = (format_number(v, 2) for v in sequence.boxes[t][i])
            whole.append(
                f"{t},{int(sequence.ids[t][i])},{x},{y},{w},{h},1,"
                f"{_occlusion_level(float(sequence.visibility[t][i]))},"
                f"{int(sequence.classes[t][i])}"
            )
        for region in sequence.ignore_regions[t]:
            x, y, w, h = (format_number(v, 2) for v in region)
            ignore.append(f"{t},-1,{x},{y},{w},{h},-1,-1,-1")
    gt_dir.mkdir(parents=True, exist_ok=True)
    (gt_dir / f"{sequence.name}_gt_whole.txt").write_text(
        "".join(line + "\n" for line in whole), encoding="utf-8"
    )
    (gt_dir / f"{sequence.name}_gt_ignore.txt").write_text(
        "".join(line + "\n" for line in ignore), encoding="utf-8"
    )
