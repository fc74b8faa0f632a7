"""Shared fixtures: one torch thread (the machine is shared) and a tiny tracker trained once."""

from __future__ import annotations

import pytest
import torch

from .synthetic import TrainedTiny, train_tiny_tracker

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def trained_tiny() -> TrainedTiny:
    """A tiny MOTR baseline trained for a few hundred steps on moving-rectangle clips."""
    return train_tiny_tracker()
