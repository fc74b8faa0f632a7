"""The interface every follow policy shares: ``reset()`` and ``predict(obs) -> action``."""

from __future__ import annotations

from typing import Protocol

import numpy as np


class FollowPolicy(Protocol):
    """A policy for the follow env. ``predict`` maps one observation (float32 vector with the
    env's ``observation_layout``) to one action in ``[-1, 1]^4``."""

    name: str

    def reset(self) -> None: ...

    def predict(self, obs: np.ndarray) -> np.ndarray: ...
