"""The shared records and the one numpy IoU (jitgym.types)."""

import numpy as np
import pytest

from jitgym.types import (
    Track,
    box_iou,
    center_distance_cxcywh,
    iou_cxcywh,
    iou_xywh,
    xywh_to_cxcywh,
    xywh_to_xyxy,
)


def test_iou_on_hand_boxes() -> None:
    a = np.array([[0.0, 0.0, 4.0, 8.0]])
    b = np.array([[1.0, 0.0, 4.0, 8.0], [10.0, 10.0, 2.0, 2.0], [0.0, 0.0, 4.0, 8.0]])
    # Shifted by 1 in x: overlap 3 × 8 = 24 of union 40.
    np.testing.assert_allclose(iou_xywh(a, b), [[0.6, 0.0, 1.0]])
    np.testing.assert_allclose(iou_cxcywh(xywh_to_cxcywh(a), xywh_to_cxcywh(b)), [[0.6, 0.0, 1.0]])
    assert box_iou(a[0], b[0]) == pytest.approx(0.6)
    assert box_iou([0, 0, 0, 0], [0, 0, 0, 0]) == 0.0  # empty boxes: no overlap, no NaN


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_box_iou_is_the_pairwise_iou_to_the_bit(dtype) -> None:
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 100, (20, 4)).astype(dtype)
    b = (a + rng.normal(0, 10, (20, 4))).astype(dtype)
    b[:, 2:] = np.abs(b[:, 2:])
    full = iou_xywh(a, b)
    assert full.dtype == dtype
    for i in range(20):
        for j in range(20):
            assert box_iou(a[i], b[j]) == float(full[i, j])
    assert np.array_equal(full, iou_xywh(b, a).T)  # symmetric, to the bit


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_box_iou_scalar_kernel_matches_the_pairwise_iou_on_random_boxes(dtype) -> None:
    """The compiled scalar path against iou_xywh, to the bit: random boxes at pixel and unit
    scales, empty and touching boxes, equal boxes, read-only and strided inputs, NaN and inf."""
    rng = np.random.default_rng(1)
    for scale in (1.0, 640.0):
        a = (rng.uniform(0, 1, (400, 4)) * scale).astype(dtype)
        b = (a + rng.normal(0, 0.2 * scale, (400, 4))).astype(dtype)
        b[:, 2:] = np.abs(b[:, 2:])
        a[:20, 2:] = 0.0  # empty
        b[20:40] = a[20:40]  # equal
        b[40:60, 0] = a[40:60, 0] + a[40:60, 2]  # touching on x
        a[60, 0], b[61, 3], a[62, 2] = np.nan, np.inf, np.inf
        a.setflags(write=False)
        strided = np.asfortranarray(b)  # rows of a Fortran array are not contiguous
        with np.errstate(invalid="ignore"):
            pairwise = np.diagonal(iou_xywh(a, b))
            for i in range(len(a)):
                for box in (b[i], strided[i]):
                    got, want = box_iou(a[i], box), float(pairwise[i])
                    assert got == want or (np.isnan(got) and np.isnan(want)), (i, got, want)
    mixed = box_iou(np.array([0, 0, 3, 3], np.float32), np.array([1.0, 1.0, 3.0, 3.0]))
    assert mixed == 4.0 / 14.0


def test_conversions_and_centre_distance() -> None:
    box = np.array([[10.0, 20.0, 4.0, 6.0]], dtype=np.float32)
    assert np.array_equal(xywh_to_xyxy(box), [[10.0, 20.0, 14.0, 26.0]])
    assert np.array_equal(xywh_to_cxcywh(box), [[12.0, 23.0, 4.0, 6.0]])
    assert xywh_to_cxcywh(box).dtype == np.float32
    c = xywh_to_cxcywh(box)
    moved = c + np.array([[3.0, 4.0, 0.0, 0.0]], dtype=np.float32)
    np.testing.assert_allclose(center_distance_cxcywh(c, moved), [[5.0 / np.sqrt(24.0)]])


def test_track_box_is_read_only_float32() -> None:
    t = Track(3, [1, 2, 3, 4], 0.5)
    assert t.box_xywh_px.dtype == np.float32 and not t.box_xywh_px.flags.writeable
    assert t == Track(3, np.array([1.0, 2.0, 3.0, 4.0]), 0.5)
    with pytest.raises(ValueError, match="4 values"):
        Track(1, [1, 2, 3], 0.5)
