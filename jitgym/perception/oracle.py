"""The oracle backend: tracks from ground truth, with the failure modes of a real tracker.

Per frame, every person whose (geometric) visibility is at least ``min_visibility`` and whose
box is inside the image becomes a detection. Then:

* each detection is missed with probability ``miss_rate``;
* its box gets Gaussian noise: centre σ = ``box_noise_frac`` × box size, size σ likewise;
* identities: a person keeps its track id while seen; after ``max_age_frames`` frames unseen it
  gets a new id when it reappears (the tracker lost it);
* when two tracked people's boxes overlap (IoU > ``swap_iou``), their ids are swapped with
  probability ``id_swap_prob`` per frame: the association error that viewpoint jitter and
  look-alike distractors cause.

Scores are drawn in ``[0.75, 1.0]``. It never needs the rendered image, so RL trains fast with it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from jitgym.types import Frame, Track, box_iou


@dataclass(frozen=True)
class OracleConfig:
    miss_rate: float = 0.05
    box_noise_frac: float = 0.04
    id_swap_prob: float = 0.05
    swap_iou: float = 0.3
    min_visibility: float = 0.25
    min_box_height_px: float = 6.0
    max_age_frames: int = 10

    def __post_init__(self) -> None:
        for name in ("miss_rate", "id_swap_prob", "min_visibility", "swap_iou"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {v!r}")
        if self.box_noise_frac < 0:
            raise ValueError(f"box_noise_frac must be >= 0, got {self.box_noise_frac!r}")
        if self.max_age_frames < 0:
            raise ValueError(f"max_age_frames must be >= 0, got {self.max_age_frames!r}")


class OracleBackend:
    needs_image = False
    accepted_kwargs = frozenset({"config", *(f.name for f in dataclasses.fields(OracleConfig))})
    """The ``perception_kwargs`` it takes (``config`` or :class:`OracleConfig`'s fields); checked by
    :func:`~jitgym.perception.backends.make_backend`."""

    def __init__(self, config: OracleConfig | None = None, **kwargs) -> None:
        self.config = config or OracleConfig(**kwargs)
        self.reset(0)

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self._next_id = 1
        self._ids: dict[int, int] = {}  # body id → track id
        self._unseen: dict[int, int] = {}  # body id → frames since last detected

    def update(self, frame: Frame) -> list[Track]:
        if frame.ground_truth is None:
            raise ValueError("the oracle backend needs frame.ground_truth")
        cfg = self.config
        rng = self.rng
        dets: dict[int, np.ndarray] = {}
        for gt in frame.ground_truth:
            box = gt.visible_box
            if box is None or gt.visibility < cfg.min_visibility or box[3] < cfg.min_box_height_px:
                continue
            if rng.random() < cfg.miss_rate:
                continue
            dets[gt.body_id] = box
        for body in list(self._unseen):
            if body not in dets:
                self._unseen[body] += 1
                if self._unseen[body] > cfg.max_age_frames:
                    self._ids.pop(body, None)
                    self._unseen.pop(body)
        for body in dets:
            if body not in self._ids:
                self._ids[body] = self._next_id
                self._next_id += 1
            self._unseen[body] = 0
        # Identity swaps between overlapping detections.
        bodies = sorted(dets)
        if cfg.id_swap_prob > 0:
            for i, a in enumerate(bodies):
                for b in bodies[i + 1 :]:
                    if box_iou(dets[a], dets[b]) > cfg.swap_iou and rng.random() < cfg.id_swap_prob:
                        self._ids[a], self._ids[b] = self._ids[b], self._ids[a]
        tracks = []
        for body in bodies:
            x, y, w, h = dets[body]
            n = rng.normal(0.0, cfg.box_noise_frac, 4) if cfg.box_noise_frac > 0 else np.zeros(4)
            cx, cy = x + w / 2 + n[0] * w, y + h / 2 + n[1] * h
            w2, h2 = max(1.0, w * (1 + n[2])), max(1.0, h * (1 + n[3]))
            box = np.array([cx - w2 / 2, cy - h2 / 2, w2, h2], dtype=np.float32)
            tracks.append(Track(self._ids[body], box, float(rng.uniform(0.75, 1.0))))
        return tracks
