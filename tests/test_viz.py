"""The onboard video's box labels: a box's id above it and its lock label under it never share
a pixel, whatever the box's size and place in the frame."""

from __future__ import annotations

import numpy as np
import pytest

from jitgym.viz import box_label_layout, draw_box, rects_overlap

SHAPE = (288, 512, 3)  # the env's rgb_array frame: 256×144 upscaled by 2
COLOR = (40, 160, 255)


def _ink(box, label=None, label_below=None) -> np.ndarray:
    """The pixels the labels alone add to the box's drawing."""
    plain = np.zeros(SHAPE, np.uint8)
    draw_box(plain, box, COLOR, thickness=2, scale=2)
    drawn = np.zeros(SHAPE, np.uint8)
    draw_box(drawn, box, COLOR, label, thickness=2, scale=2, label_below=label_below)
    return (drawn != plain).any(axis=2)


def _boxes() -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    boxes = [
        np.array([x, y, w, h], float)
        for x in (-5.0, 0.0, 100.0, 240.0)
        for y in (-8.0, 0.0, 1.0, 60.0, 130.0, 143.0)
        for w, h in ((1.0, 1.0), (6.0, 3.0), (12.0, 30.0), (40.0, 140.0))
    ]
    boxes += [np.r_[rng.uniform(-10, 250), rng.uniform(-10, 145), rng.uniform(1, 60, 2)]
              for _ in range(100)]  # fmt: skip
    return boxes


@pytest.mark.parametrize("label", ["7", "123"])
def test_id_and_lock_label_rectangles_do_not_intersect(label) -> None:
    for box in _boxes():
        layout = box_label_layout(box, SHAPE, label, "LOCK", scale=2)
        assert not rects_overlap(layout["label"][1], layout["label_below"][1]), box


def test_id_and_lock_label_ink_stays_in_its_rectangles() -> None:
    """What the two labels draw lies in the layout's two rectangles, with ink in each, so the
    disjoint rectangles above are what the frame shows."""
    for box in _boxes()[::3]:
        ink = _ink(box, label="42", label_below="LOCK")
        layout = box_label_layout(box, SHAPE, "42", "LOCK", scale=2)
        inside = np.zeros(SHAPE[:2], bool)
        for key in ("label", "label_below"):
            x0, y0, x1, y1 = layout[key][1]
            part = np.zeros(SHAPE[:2], bool)
            part[max(y0, 0) : max(y1, 0), max(x0, 0) : max(x1, 0)] = True
            assert (ink & part).any() or x1 <= 0 or x0 >= SHAPE[1], (box, key)
            inside |= part
        assert not (ink & ~inside).any(), box


def test_labels_of_an_ordinary_box_sit_above_and_below_it() -> None:
    box = np.array([100.0, 50.0, 12.0, 30.0])
    layout = box_label_layout(box, SHAPE, "3", "LOCK", scale=2)
    assert layout["label"][1][3] <= 100 and layout["label_below"][1][1] >= 160
    assert layout["label"][0][0] == layout["label_below"][0][0] == 200
