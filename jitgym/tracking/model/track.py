"""The tracker's output record, shared by every tracker runtime and the env."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Track:
    """One tracked object in one frame.

    id: identity, unique within the tracker instance that produced it (1-based, never reused).
    box_xywh_px: (4,) float32, top-left x, top-left y, width, height in pixels of the image
    passed to ``update``; stored read-only.
    score: confidence in [0, 1].
    """

    id: int
    box_xywh_px: np.ndarray
    score: float

    def __post_init__(self) -> None:
        box = np.array(self.box_xywh_px, dtype=np.float32).reshape(-1)
        if box.shape != (4,):
            raise ValueError(f"box_xywh_px must have 4 values, got shape {box.shape}")
        box.setflags(write=False)
        object.__setattr__(self, "box_xywh_px", box)
        object.__setattr__(self, "id", int(self.id))
        object.__setattr__(self, "score", float(self.score))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Track):
            return NotImplemented
        return (
            self.id == other.id
            and self.score == other.score
            and bool(np.array_equal(self.box_xywh_px, other.box_xywh_px))
        )

    def __hash__(self) -> int:
        return hash((self.id, self.score, self.box_xywh_px.tobytes()))
