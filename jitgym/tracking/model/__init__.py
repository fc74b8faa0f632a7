"""JitTrack: a MOTR-style end-to-end transformer tracker with semantic query refinement (SQR),
motion-aware query rectification (MAR) and motion-inspired denoising training (MIDT).

Entry points:

- :class:`~.config.TrackerConfig` and the presets :func:`~.config.motr_baseline`,
  :func:`~.config.jittrack`, :func:`~.config.ablation_rows`, :func:`~.config.denoising_rows`.
- :class:`~.model.JitTrackModel`, the network.
- :func:`~.clip_forward.forward_clip` (one training step's loss dict for a clip) and
  :class:`~.losses.ClipCriterion`.
- The trackers (``reset()``, ``update(rgb) -> list[Track]``): :class:`~.runtime.MotrRuleTracker`
  (:class:`~.config.MotrRuleConfig`, MOTR's track-query rule) and
  :class:`~.runtime.DetectionRuleTracker` (:class:`~.config.DetectionRuleConfig`, the shipped
  files' detection-reporting rule), both :class:`~.runtime.JitTrackTracker`, over one
  :class:`~.frozen_network.FrozenNetwork`; :class:`~.runtime.FrameEvent` is what an observer
  receives after every frame. :class:`~jitgym.types.Track` is in :mod:`jitgym.types`.
- :func:`~.checkpoint.save_checkpoint`, :func:`~.checkpoint.load_checkpoint`.
- :func:`~.bench.bench_tracker`.

Names are imported lazily, so importing the package does not import torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "CheckpointError": "checkpoint",
    "LoadedCheckpoint": "checkpoint",
    "load_checkpoint": "checkpoint",
    "save_checkpoint": "checkpoint",
    "forward_clip": "clip_forward",
    "DenoisingConfig": "config",
    "LossConfig": "config",
    "ModelConfig": "config",
    "DetectionRuleConfig": "config",
    "MotrRuleConfig": "config",
    "QIMConfig": "config",
    "RuntimeConfig": "config",
    "TrackerConfig": "config",
    "ablation_rows": "config",
    "denoising_rows": "config",
    "jittrack": "config",
    "motr_baseline": "config",
    "preset": "config",
    "ClipCriterion": "losses",
    "JitTrackModel": "model",
    "TrackQueries": "model",
    "FrozenNetwork": "frozen_network",
    "DetectionRuleTracker": "runtime",
    "FrameEvent": "runtime",
    "JitTrackTracker": "runtime",
    "MotrRuleTracker": "runtime",
    "Tracklet": "runtime",
    "bench_tracker": "bench",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
