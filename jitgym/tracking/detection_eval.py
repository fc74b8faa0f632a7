"""Single-frame detection quality of a tracker model: precision and recall at IoU 0.5.

A diagnostic for the training recipe (how good is the detector part before any tracking
happens), not a tracking metric: every sampled frame is decoded alone, without track queries,
and its detection-query boxes (or the heatmap's top-K boxes) are matched one-to-one to the
ground truth by the Hungarian algorithm on IoU.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from jitgym.tracking.data.sequence import MotSequence
from jitgym.tracking.model.heatmap import topk_boxes
from jitgym.tracking.model.model import JitTrackModel
from jitgym.types import iou_cxcywh, xywh_to_cxcywh


def matched_true_positives(pred: np.ndarray, gt: np.ndarray, iou: float = 0.5) -> int:
    """One-to-one matches with IoU ≥ ``iou`` between pred (N, 4) and gt (M, 4) cxcywh."""
    if len(pred) == 0 or len(gt) == 0:
        return 0
    overlap = iou_cxcywh(pred, gt)
    rows, cols = linear_sum_assignment(-overlap)
    return int((overlap[rows, cols] >= iou).sum())


@torch.inference_mode()
def detection_quality(
    model: JitTrackModel,
    sequences: Sequence[MotSequence],
    every: int = 20,
    thresholds: Sequence[float] = (0.3, 0.4, 0.5, 0.6, 0.7),
    iou: float = 0.5,
) -> dict[str, dict[str, dict[str, float]]]:
    """Precision / recall of the decoder's detection queries and of the heatmap's peaks.

    Frames 1, 1 + every, … of each sequence are decoded without track queries. Returns
    ``{"decoder": {thr: {"precision", "recall"}}, "heatmap": {...}}`` with thresholds as
    strings, over all sampled frames together.
    """
    model.eval()
    m = model.config.model
    counts = {
        kind: {t: np.zeros(3, dtype=np.int64) for t in thresholds}
        for kind in ("decoder", "heatmap")
    }
    for seq in sequences:
        for frame in range(1, seq.length + 1, every):
            bgr = cv2.imread(str(seq.image_path(frame)), cv2.IMREAD_COLOR)
            if bgr is None:
                raise FileNotFoundError(f"cannot read image {seq.image_path(frame)}")
            rgb = cv2.cvtColor(
                cv2.resize(bgr, m.image_wh, interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB
            )
            image = torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255.0
            enc = model.encode(image)
            out = model.decode_frame(enc, 0, None)
            scale = np.array([seq.width, seq.height, seq.width, seq.height], dtype=np.float64)
            gt = xywh_to_cxcywh(
                np.asarray(seq.boxes[frame], dtype=np.float64).reshape(-1, 4) / scale
            )
            outputs = {
                "decoder": (out.logits[-1].sigmoid().numpy(), out.boxes[-1].numpy()),
            }
            hb, hs = topk_boxes(enc.heatmap.frame(0), m.num_det_queries)
            outputs["heatmap"] = (hs[0].numpy(), hb[0].numpy())
            for kind, (scores, boxes) in outputs.items():
                for t in thresholds:
                    pred = boxes[scores >= t]
                    tp = matched_true_positives(pred, gt, iou)
                    counts[kind][t] += (tp, len(pred) - tp, len(gt) - tp)
    result: dict[str, dict[str, dict[str, float]]] = {}
    for kind, per in counts.items():
        result[kind] = {}
        for t, (tp, fp, fn) in per.items():
            result[kind][f"{t:g}"] = {
                "precision": round(tp / max(tp + fp, 1), 4),
                "recall": round(tp / max(tp + fn, 1), 4),
            }
    return result
