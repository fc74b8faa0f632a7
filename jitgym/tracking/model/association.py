"""Learned association scores (run time v1.4): is a detection the person a track holds?

Two decisions of the run time pair detections with tracks. *Matching*
(:attr:`~.config.RuntimeConfig.report_detections`) gives a live track this frame's detection;
the hand rule maximises a blend of IoUs. *Revival* (:attr:`~.config.RuntimeConfig.revive_frames`)
gives a birth the id of a remembered lost track; the hand rule gates on IoU, centre distance
and colour. The learned rules score each pair with a logistic model over
:data:`~.config.MATCH_FEATURES` / :data:`~.config.REVIVAL_FEATURES` (weights
:attr:`~.config.RuntimeConfig.match_weights` / :attr:`~.config.RuntimeConfig.revive_weights`,
fitted by :mod:`jitgym.tracking.association_fit` on a validation split).
"""

from __future__ import annotations

import numpy as np

from .box_ops import numpy_center_distance, numpy_iou_cxcywh
from .config import MATCH_FEATURES, REVIVAL_FEATURES

UNKNOWN_COLOUR = 0.5
"""Colour distance used where a box's colours cannot be read (outside the image, or no
appearance kept): about the median over different people on the validation split."""


def revival_features(
    born: np.ndarray,
    lost: np.ndarray,
    ages: np.ndarray,
    colour: np.ndarray | None,
    aspect: float,
) -> np.ndarray:
    """Features (N, M, F) of births ``born`` (N, 4) against lost tracks ``lost`` (M, 4), both
    normalised cxcywh; ``ages`` (M,) frames since each track was lost; ``colour`` (N, M) colour
    distances (NaN or None: unknown); ``aspect`` image width / height. The order is
    :data:`~.config.REVIVAL_FEATURES`."""
    born = np.reshape(born, (-1, 4)).astype(np.float64)
    lost = np.reshape(lost, (-1, 4)).astype(np.float64)
    n, m = len(born), len(lost)
    if np.shape(ages) != (m,):
        raise ValueError(f"ages must have shape ({m},), got {np.shape(ages)}")
    dist = numpy_center_distance(born, lost, aspect)
    overlap = numpy_iou_cxcywh(born, lost)
    col = np.full((n, m), UNKNOWN_COLOUR) if colour is None else np.asarray(colour, np.float64)
    col = np.where(np.isnan(col), UNKNOWN_COLOUR, col)
    heights = np.abs(
        np.log(np.maximum(born[:, None, 3], 1e-6) / np.maximum(lost[None, :, 3], 1e-6))
    )
    age = np.broadcast_to(np.asarray(ages, np.float64)[None, :], (n, m))
    log_dist = np.log1p(dist)
    feats = np.stack(
        (dist, log_dist, overlap, col, heights, age, age * log_dist, np.ones((n, m))), axis=-1
    )
    assert feats.shape[-1] == len(REVIVAL_FEATURES)
    return feats


def match_features(
    predicted: np.ndarray,
    seen: np.ndarray,
    detections: np.ndarray,
    scores: np.ndarray,
    colour: np.ndarray | None,
    aspect: float,
) -> np.ndarray:
    """Features (M, D, F) of live tracks (their predicted boxes ``predicted`` (M, 4) and last
    matched boxes ``seen`` (M, 4)) against ``detections`` (D, 4), all normalised cxcywh, with the
    detections' ``scores`` (D,), the colour distances ``colour`` (M, D) (NaN or None: unknown)
    and the image's width / height ``aspect``. The order is :data:`~.config.MATCH_FEATURES`."""
    predicted = np.reshape(predicted, (-1, 4)).astype(np.float64)
    seen = np.reshape(seen, (-1, 4)).astype(np.float64)
    detections = np.reshape(detections, (-1, 4)).astype(np.float64)
    m, d = len(predicted), len(detections)
    if seen.shape != predicted.shape or np.shape(scores) != (d,):
        raise ValueError(
            f"seen must match predicted {predicted.shape} and scores have shape ({d},); got "
            f"{seen.shape} and {np.shape(scores)}"
        )
    col = np.full((m, d), UNKNOWN_COLOUR) if colour is None else np.asarray(colour, np.float64)
    col = np.where(np.isnan(col), UNKNOWN_COLOUR, col)
    heights = np.abs(
        np.log(np.maximum(detections[None, :, 3], 1e-6) / np.maximum(seen[:, None, 3], 1e-6))
    )
    feats = np.stack(
        (
            numpy_iou_cxcywh(predicted, detections),
            numpy_iou_cxcywh(seen, detections),
            np.log1p(numpy_center_distance(predicted, detections, aspect)),
            np.log1p(numpy_center_distance(seen, detections, aspect)),
            heights,
            col,
            np.broadcast_to(np.asarray(scores, np.float64)[None, :], (m, d)),
            np.ones((m, d)),
        ),
        axis=-1,
    )
    assert feats.shape[-1] == len(MATCH_FEATURES)
    return feats


def association_scores(features: np.ndarray, weights: tuple[float, ...] | np.ndarray) -> np.ndarray:
    """Log-odds (N, M) of the pairs' features (N, M, F) under ``weights`` (F,) (either
    learned score)."""
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (features.shape[-1],):
        raise ValueError(f"weights must hold {features.shape[-1]} values, got {w.shape}")
    return features @ w
