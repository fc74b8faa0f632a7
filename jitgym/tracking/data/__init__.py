"""Tracking data: the common sequence type and the dataset readers / writers.

The torch clip sampler lives in :mod:`jitgym.tracking.data.clips` and is not imported here, so
reading annotations does not import torch.
"""

from jitgym.tracking.data.sequence import MotSequence

__all__ = ["MotSequence"]
