"""JitTrack: a MOTR-style end-to-end transformer tracker with semantic query refinement (SQR),
motion-aware query rectification (MAR) and motion-inspired denoising training (MIDT).

Entry points:

- :class:`~.config.TrackerConfig` and the presets :func:`~.config.motr_baseline`,
  :func:`~.config.jittrack`, :func:`~.config.ablation_rows`, :func:`~.config.denoising_rows`.
- :class:`~.model.JitTrackModel`, the network.
- :func:`~.clip_forward.forward_clip` (one training step's loss dict for a clip) and
  :class:`~.losses.ClipCriterion`.
- :class:`~.runtime.JitTrackTracker` (``reset()``, ``update(rgb) -> list[Track]``) and
  :class:`~.track.Track`.
- :func:`~.checkpoint.save_checkpoint`, :func:`~.checkpoint.load_checkpoint`.
- :func:`~.bench.bench_tracker`.

Names are imported lazily, so ``from jitgym.tracking.model.track import Track`` (what the env
needs for the oracle backend) does not import torch.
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
    "JitTrackTracker": "runtime",
    "Track": "track",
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
