"""The revival network's inputs and score: is a birth the person a remembered lost track held?

:class:`~.runtime.DetectionRuleTracker` gives a birth the id of a remembered lost track where
a small network (:attr:`~.config.DetectionRuleConfig.revive_weights`, fitted by
:mod:`jitgym.tracking.association_fit` on a validation split) scores the pair above its
threshold. :func:`revival_features` computes every feature of
:data:`~.config.REVIVAL_FEATURE_CATALOGUE` for each pair; :func:`select_features` takes the
columns the network reads; :func:`association_scores` evaluates it.
"""

from __future__ import annotations

import numpy as np

from jitgym.types import center_distance_cxcywh, iou_cxcywh

from .config import REVIVAL_FEATURE_CATALOGUE, score_weight_count

UNKNOWN_COLOUR = 0.5
"""Colour distance used where a box's colours cannot be read (outside the image, or no
appearance kept): about the median over different people on the validation split."""
UNKNOWN_EMBEDDING = 1.0
"""Embedding distance used where an embedding is missing (no appearance head, or a track
never matched with one): orthogonal."""


def embedding_distance(a: np.ndarray | None, b: np.ndarray | None) -> np.ndarray | None:
    """Cosine distances (N, M) ``1 − a·b`` of unit rows a (N, E) and b (M, E); NaN where a
    row is unknown (NaN); None when there are no embeddings (either is None or E = 0)."""
    if a is None or b is None or a.shape[-1] == 0:
        return None
    return 1.0 - np.asarray(a, np.float64) @ np.asarray(b, np.float64).T


def _known(value: np.ndarray | None, shape: tuple[int, int], unknown: float) -> np.ndarray:
    """``value`` (N, M) with NaN (or a missing array) read as ``unknown``."""
    out = np.full(shape, unknown) if value is None else np.asarray(value, np.float64)
    return np.where(np.isnan(out), unknown, out)


def revival_features(
    born: np.ndarray,
    lost: np.ndarray,
    ages: np.ndarray,
    colour: np.ndarray | None,
    aspect: float,
    predicted: np.ndarray | None = None,
    speed: np.ndarray | None = None,
    embedding: np.ndarray | None = None,
) -> np.ndarray:
    """Features (N, M, F) of births ``born`` (N, 4) against lost tracks ``lost`` (M, 4), both
    normalised cxcywh; ``ages`` (M,) frames since each track was lost; ``colour`` (N, M) colour
    distances (NaN or None: unknown); ``aspect`` image width / height; ``predicted`` (M, 4) the
    lost boxes moved on by the tracks' velocities (None: not moved) and ``speed`` (M,) their
    speeds in box sizes per frame (None: 0); ``embedding`` (N, M) appearance-embedding
    distances (:func:`embedding_distance`; NaN or None: unknown). The order is
    :data:`~.config.REVIVAL_FEATURE_CATALOGUE`."""
    born = np.reshape(born, (-1, 4)).astype(np.float64)
    lost = np.reshape(lost, (-1, 4)).astype(np.float64)
    n, m = len(born), len(lost)
    if np.shape(ages) != (m,):
        raise ValueError(f"ages must have shape ({m},), got {np.shape(ages)}")
    predicted = lost if predicted is None else np.reshape(predicted, (-1, 4)).astype(np.float64)
    speed = np.zeros(m) if speed is None else np.asarray(speed, np.float64)
    if predicted.shape != lost.shape or speed.shape != (m,):
        raise ValueError(
            f"predicted must have shape {lost.shape} and speed ({m},); got {predicted.shape} "
            f"and {speed.shape}"
        )
    dist = center_distance_cxcywh(born, lost, aspect)
    overlap = iou_cxcywh(born, lost)
    col = _known(colour, (n, m), UNKNOWN_COLOUR)
    heights = np.abs(
        np.log(np.maximum(born[:, None, 3], 1e-6) / np.maximum(lost[None, :, 3], 1e-6))
    )
    age = np.broadcast_to(np.asarray(ages, np.float64)[None, :], (n, m))
    log_dist = np.log1p(dist)
    moved = center_distance_cxcywh(born, predicted, aspect)
    log_moved = np.log1p(moved)
    feats = np.stack(
        (
            dist,
            log_dist,
            overlap,
            col,
            heights,
            age,
            age * log_dist,
            np.ones((n, m)),
            moved,
            log_moved,
            iou_cxcywh(born, predicted),
            age * log_moved,
            np.broadcast_to(np.log1p(speed)[None, :], (n, m)),
            _known(embedding, (n, m), UNKNOWN_EMBEDDING),
        ),
        axis=-1,
    )
    assert feats.shape[-1] == len(REVIVAL_FEATURE_CATALOGUE)
    return feats


def select_features(
    features: np.ndarray, names: tuple[str, ...], catalogue: tuple[str, ...]
) -> np.ndarray:
    """The columns ``names`` (in that order) of ``features`` (..., len(catalogue)) whose last
    axis follows ``catalogue``."""
    index = {name: k for k, name in enumerate(catalogue)}
    missing = [n for n in names if n not in index]
    if missing or features.shape[-1] != len(catalogue):
        raise ValueError(
            f"features with {features.shape[-1]} columns of {catalogue} cannot give "
            f"{missing or names}"
        )
    return features[..., [index[n] for n in names]]


def box_speed(velocity: np.ndarray, boxes: np.ndarray, aspect: float) -> np.ndarray:
    """Speeds (M,) in box sizes (``sqrt(w h)``, as :func:`jitgym.types.center_distance_cxcywh`)
    per frame of centre velocities ``velocity`` (M, 2) of normalised cxcywh ``boxes`` (M, 4)."""
    velocity = np.reshape(velocity, (-1, 2)).astype(np.float64)
    boxes = np.reshape(boxes, (-1, 4)).astype(np.float64)
    size = np.sqrt(np.maximum(boxes[:, 2] * boxes[:, 3] * aspect, 1e-12))
    return np.hypot(velocity[:, 0] * aspect, velocity[:, 1]) / size


def moved_boxes(boxes: np.ndarray, velocity: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """Normalised cxcywh ``boxes`` (M, 4) with their centres moved by ``velocity`` (M, 2) per
    frame for ``frames`` (M,) frames."""
    out = np.array(np.reshape(boxes, (-1, 4)), dtype=np.float64)
    out[:, :2] += np.reshape(velocity, (-1, 2)) * np.reshape(frames, (-1, 1))
    return out


def association_scores(
    features: np.ndarray, weights: tuple[float, ...] | np.ndarray, hidden: int
) -> np.ndarray:
    """Log-odds (...) of the pairs' features (..., F) under the one-hidden-layer tanh network
    of ``hidden`` units whose ``weights`` (:func:`~.config.score_weight_count` numbers) are
    μ, σ (F each), W₁ (H × F, row-major), b₁ (H), w₂ (H) and b₂:
    ``s = w₂ · tanh(W₁ (f − μ) / σ + b₁) + b₂``."""
    f = features.shape[-1]
    w = np.asarray(weights, dtype=np.float64)
    if hidden < 1 or w.shape != (score_weight_count(f, hidden),):
        raise ValueError(
            f"weights must hold {score_weight_count(f, max(hidden, 1))} values for {f} features "
            f"and {hidden} (≥ 1) hidden units, got {w.shape}"
        )
    mean, scale = w[:f], w[f : 2 * f]
    at = 2 * f + hidden * f
    w1 = w[2 * f : at].reshape(hidden, f)
    b1, w2, b2 = w[at : at + hidden], w[at + hidden : at + 2 * hidden], w[-1]
    return np.tanh(((features - mean) / scale) @ w1.T + b1) @ w2 + b2
