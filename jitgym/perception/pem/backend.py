"""The perception-error model as an env backend: ``perception="jittrack-pem"``,
``"motr-baseline-pem"`` (the shipped fits) or ``"pem"`` with ``perception_kwargs={"path": FILE}``
(a user's fit). Like the oracle it reads the image-free ground truth and renders nothing."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np

from jitgym.perception.pem.model import PemModel, PemSampler
from jitgym.sim.frames import rotation_angle_between

SHIPPED_PEMS = ("jittrack", "motr-baseline")


def shipped_pem(tracker: str) -> Path:
    """Path of the shipped perception-error model of ``tracker``."""
    if tracker not in SHIPPED_PEMS:
        raise ValueError(
            f"no shipped perception-error model for {tracker!r}; shipped: {list(SHIPPED_PEMS)}"
        )
    return Path(str(resources.files("jitgym").joinpath("assets", "pem", f"{tracker}.json")))


class PemBackend:
    """Tracks drawn from a :class:`~jitgym.perception.pem.model.PemModel` (see there for the
    per-frame steps). ``strength`` scales the miss probability, the identity-switch hazard, the
    box error and the false-positive rate (1: as fitted, 0: ground truth with the fitted
    scores)."""

    needs_image = False

    def __init__(self, path: str | Path | None = None, strength: float = 1.0) -> None:
        if path is None:
            raise ValueError('perception "pem" needs perception_kwargs={"path": FILE}')
        self.model = PemModel.load(path)
        self.sampler = PemSampler(self.model, strength)
        self._prev_rotation: np.ndarray | None = None

    def reset(self, seed: int) -> None:
        self.sampler.reset(seed)
        self._prev_rotation = None

    def update(self, frame):
        from jitgym.types import Track

        if frame.ground_truth is None:
            raise ValueError("the pem backend needs frame.ground_truth")
        rotation = frame.camera_pose.rotation
        prev, self._prev_rotation = self._prev_rotation, rotation
        shake = 0.0 if prev is None else float(np.degrees(rotation_angle_between(prev, rotation)))
        people = [g for g in frame.ground_truth if g.full_box is not None]
        out = self.sampler.step(
            np.array([g.body_id for g in people], dtype=np.int64),
            np.array([g.full_box for g in people], dtype=np.float64).reshape(-1, 4),
            np.array([g.visibility for g in people], dtype=np.float64),
            shake,
            np.array([g.role == "target" for g in people], dtype=bool),
        )
        return [Track(tid, box.astype(np.float32), score) for tid, box, score in out]


def shipped_pem_factory(tracker: str):
    """The backend factory registered as ``<tracker>-pem``."""

    def factory(strength: float = 1.0) -> PemBackend:
        return PemBackend(shipped_pem(tracker), strength)

    return factory
