"""Shared builders for the tracking tests: small synthetic sequences written to tmp_path."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from jitgym.tracking.data.motchallenge import (
    mot_image_path,
    read_motchallenge_sequence,
    write_motchallenge_sequence,
)
from jitgym.tracking.data.sequence import MotSequence

cv2.setNumThreads(1)


def linear_sequence(
    name: str = "seq01",
    length: int = 30,
    num_objects: int = 3,
    size: tuple[int, int] = (320, 240),
    with_shake: bool = True,
) -> MotSequence:
    """Objects of 24x48 px moving right at 3 px/frame in separate rows, all fully visible."""
    width, height = size
    frame, track_id, box = [], [], []
    for t in range(1, length + 1):
        for i in range(num_objects):
            frame.append(t)
            track_id.append(i + 1)
            box.append([20 + 3 * (t - 1) + 15 * i, 20 + 70 * i, 24, 48])
    shake = np.abs(np.sin(np.arange(length) * 0.7)) * 3.0 if with_shake else None
    if shake is not None:
        shake[0] = 0.0
    return MotSequence.from_flat(
        name=name,
        frame_rate=30.0,
        length=length,
        width=width,
        height=height,
        image_paths=(),
        frame=np.array(frame),
        track_id=np.array(track_id),
        box_xywh=np.array(box, dtype=np.float32),
        visibility=np.ones(len(frame)),
        category=np.ones(len(frame)),
        shake_deg=shake,
        shake_px=None if shake is None else shake * 10.0,
    )


def write_with_images(
    sequence: MotSequence, seq_dir: Path, im_ext: str = ".jpg", seed: int = 0
) -> MotSequence:
    """Write the sequence as a MOTChallenge folder with textured-noise images and read it back.

    Each object is drawn as a filled white rectangle so image content and boxes agree.
    """
    write_motchallenge_sequence(sequence, seq_dir, im_ext=im_ext)
    rng = np.random.default_rng(seed)
    # A fixed low-frequency texture gives optical flow features (BoT-SORT's CMC).
    texture = cv2.resize(
        rng.integers(0, 120, (sequence.height // 8, sequence.width // 8, 3), dtype=np.uint8),
        (sequence.width, sequence.height),
        interpolation=cv2.INTER_NEAREST,
    )
    for t in sequence.frames:
        image = texture.copy()
        for x, y, w, h in sequence.boxes[t]:
            cv2.rectangle(
                image, (int(x), int(y)), (int(x + w) - 1, int(y + h) - 1), (255, 255, 255), -1
            )
        path = mot_image_path(seq_dir, t, im_ext=im_ext)
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), image)
    return read_motchallenge_sequence(seq_dir)


@pytest.fixture(scope="session")
def make_sequence() -> Callable[..., MotSequence]:
    return linear_sequence


@pytest.fixture(scope="session")
def write_images() -> Callable[..., MotSequence]:
    return write_with_images
