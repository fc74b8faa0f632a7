"""Helpers shared by the VisDrone and UAVDT readers (image folders of numbered frames, the
sequence size with or without them)."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from jitgym.tracking.data.textrows import NumericRows

__all__ = ["numbered_images", "image_size_wh", "sequence_images", "check_frames_within"]


def numbered_images(image_dir: Path, pattern: str) -> tuple[Path, ...]:
    """The frames ``1 .. N`` of a folder of numbered images, in order.

    Args:
        image_dir: Folder with one image per frame.
        pattern: Regular expression with one group capturing the 1-based frame number, matched
            against the whole file name, e.g. ``r"(\\d{7})\\.jpg"``.

    Raises:
        FileNotFoundError: the folder does not exist or holds no matching image.
        ValueError: the frame numbers are not exactly ``1 .. N`` (a gap or a repeat).
    """
    if not image_dir.is_dir():
        raise FileNotFoundError(f"image folder not found: {image_dir}")
    compiled = re.compile(pattern)
    numbered: dict[int, Path] = {}
    for path in image_dir.iterdir():
        match = compiled.fullmatch(path.name)
        if match:
            frame = int(match.group(1))
            if frame in numbered:
                raise ValueError(
                    f"{image_dir}: frame {frame} has two images, {numbered[frame].name} and "
                    f"{path.name}"
                )
            numbered[frame] = path
    if not numbered:
        raise FileNotFoundError(f"no images matching {pattern!r} in {image_dir}")
    expected = range(1, len(numbered) + 1)
    if sorted(numbered) != list(expected):
        missing = sorted(set(expected) - set(numbered))[:5]
        raise ValueError(
            f"{image_dir}: image frames must be numbered 1..N without gaps; missing {missing}"
        )
    return tuple(numbered[t] for t in expected)


def image_size_wh(path: Path) -> tuple[int, int]:
    """(width, height) in pixels of one image file."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError(f"cannot decode image {path}")
    return int(image.shape[1]), int(image.shape[0])


def sequence_images(
    image_dir: Path,
    pattern: str,
    name: str,
    require_images: bool,
    image_size: tuple[int, int] | None,
    last_frame: int,
) -> tuple[tuple[Path, ...], int, int, int]:
    """A sequence's frames, length and size: ``(image_paths, length, width, height)``.

    With an image folder (or ``require_images``) the frames are its :func:`numbered_images` and
    the size is the first image's. Without one the annotations are read alone: no paths, the
    length is ``last_frame`` (the last annotated frame) and the size is ``image_size``.

    Raises:
        ValueError: there is no image folder and no ``image_size`` to fall back on.
    """
    if require_images or image_dir.is_dir():
        paths = numbered_images(image_dir, pattern)
        return (paths, len(paths), *image_size_wh(paths[0]))
    if image_size is None:
        raise ValueError(
            f"{name}: no image folder {image_dir}; pass image_size=(width, height) to read "
            "annotations without images"
        )
    width, height = image_size
    return (), max(int(last_frame), 1), int(width), int(height)


def check_frames_within(rows: NumericRows, frame: np.ndarray, length: int) -> None:
    """Raise ``rows.error`` (a :class:`NumericRows` error naming the file and line) at the
    first row whose frame number is beyond ``length`` images."""
    beyond = np.flatnonzero(frame > length)
    if beyond.size:
        row = int(beyond[0])
        raise rows.error(row, f"frame {int(frame[row])} is beyond the {length} images")
