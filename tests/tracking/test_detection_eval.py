import numpy as np

from jitgym.tracking.detection_eval import matched_true_positives
from jitgym.types import iou_cxcywh


def test_iou_and_one_to_one_matching_on_hand_boxes() -> None:
    gt = np.array([[10.0, 10.0, 4.0, 8.0], [30.0, 10.0, 4.0, 8.0]])
    # Shifted by 1 px in x: overlap 3 × 8 = 24 of union 40 → 0.6.
    pred = np.array([[11.0, 10.0, 4.0, 8.0], [11.0, 10.0, 4.0, 8.0], [50.0, 50.0, 4.0, 4.0]])
    np.testing.assert_allclose(iou_cxcywh(pred[:1], gt), [[0.6, 0.0]])
    # Two predictions on one object count once; the far one is a false positive.
    assert matched_true_positives(pred, gt, iou=0.5) == 1
    assert matched_true_positives(pred, gt, iou=0.7) == 0
    assert matched_true_positives(pred[:0], gt) == 0
