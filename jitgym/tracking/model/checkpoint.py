"""Tracker checkpoints: a torch file with a self-describing header.

Layout (a dict saved by ``torch.save``, loaded with ``weights_only=True``)::

    {"format": "jitgym-tracker", "format_version": 1, "model_class": "JitTrackModel",
     "config": TrackerConfig.to_dict(), "state_dict_sha256": hex digest,
     "state_dict": {...}, "meta": {...}, "extra": {...}}

``meta`` is free-form provenance for the model card (data seeds, training time, hardware);
``extra`` carries resumable training state (optimiser, scheduler, step) for the training loop.
The digest covers every tensor's name, dtype, shape and bytes in key order, so a file whose
weights were altered or partly written is caught even if it unpickles.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from .config import TrackerConfig
from .model import JitTrackModel

FORMAT_NAME = "jitgym-tracker"
FORMAT_VERSION = 1
MODEL_CLASS = "JitTrackModel"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message names the file and the problem."""


@dataclass
class LoadedCheckpoint:
    """What :func:`load_checkpoint` returns: the model (eval mode), its config, provenance and
    any extra training state."""

    model: JitTrackModel
    config: TrackerConfig
    meta: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)


def state_dict_sha256(state_dict: dict[str, torch.Tensor]) -> str:
    """SHA-256 over (name, dtype, shape, raw bytes) of every tensor, in sorted key order."""
    digest = hashlib.sha256()
    for name in sorted(state_dict):
        tensor = state_dict[name].detach().cpu().contiguous()
        digest.update(name.encode())
        digest.update(str(tensor.dtype).encode())
        digest.update(str(tuple(tensor.shape)).encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def save_checkpoint(
    path: str | Path,
    model: JitTrackModel,
    *,
    meta: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``model`` (its config and weights) to ``path`` atomically; returns the path.

    meta: JSON-like provenance (str / int / float / bool / lists / dicts). extra: training
    state such as ``{"optimizer": opt.state_dict(), "step": 1200}``.
    """
    path = Path(path)
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    payload = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "model_class": type(model).__name__,
        "config": model.config.to_dict(),
        "state_dict_sha256": state_dict_sha256(state),
        "state_dict": state,
        "meta": dict(meta or {}),
        "extra": dict(extra or {}),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        torch.save(payload, tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def read_header(path: str | Path) -> dict[str, Any]:
    """Load and validate the checkpoint dict (weights still inside); raises CheckpointError."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path}: no such file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises RuntimeError / EOFError / UnpicklingError / ...
        size = path.stat().st_size
        raise CheckpointError(
            f"checkpoint {path} ({size} bytes) cannot be read, it is truncated or not a torch "
            f"file: {type(exc).__name__}: {exc}"
        ) from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT_NAME:
        found = sorted(payload)[:8] if isinstance(payload, dict) else type(payload).__name__
        raise CheckpointError(
            f"checkpoint {path} is not a jitgym tracker checkpoint (no format={FORMAT_NAME!r} "
            f"header; found {found})"
        )
    version = payload.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format_version={version!r}; this jitgym reads version "
            f"{FORMAT_VERSION}"
        )
    if payload.get("model_class") != MODEL_CLASS:
        raise CheckpointError(
            f"checkpoint {path} holds model_class={payload.get('model_class')!r}, expected "
            f"{MODEL_CLASS!r}"
        )
    for key in ("config", "state_dict", "state_dict_sha256"):
        if key not in payload:
            raise CheckpointError(f"checkpoint {path} lacks the {key!r} entry")
    return payload


def load_checkpoint(
    path: str | Path,
    *,
    expected_config: TrackerConfig | None = None,
    map_location: str | torch.device = "cpu",
) -> LoadedCheckpoint:
    """Load a checkpoint into a fresh :class:`JitTrackModel` (eval mode).

    Raises :class:`CheckpointError` naming ``path`` for a missing, truncated or foreign file,
    another format version or model class, a config this code cannot build, a config differing
    from ``expected_config``, a weight digest mismatch or weights that do not fit the model.
    """
    payload = read_header(path)
    try:
        config = TrackerConfig.from_dict(payload["config"])
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {path} has an invalid config: {exc}") from exc
    if expected_config is not None and config != expected_config:
        diff = _config_diff(expected_config.to_dict(), config.to_dict())
        raise CheckpointError(
            f"checkpoint {path} config differs from the expected one: {'; '.join(diff[:6])}"
        )
    state = payload["state_dict"]
    digest = state_dict_sha256(state)
    if digest != payload["state_dict_sha256"]:
        raise CheckpointError(
            f"checkpoint {path} weights do not match their sha256 (stored "
            f"{payload['state_dict_sha256'][:12]}…, computed {digest[:12]}…): corrupted file"
        )
    model = JitTrackModel(config)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise CheckpointError(f"checkpoint {path} weights do not fit its config: {exc}") from exc
    model.to(map_location).eval()
    return LoadedCheckpoint(
        model, config, dict(payload.get("meta", {})), dict(payload.get("extra", {}))
    )


def _config_diff(expected: dict[str, Any], found: dict[str, Any], prefix: str = "") -> list[str]:
    out: list[str] = []
    for key in sorted(set(expected) | set(found)):
        a, b = expected.get(key), found.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out.extend(_config_diff(a, b, f"{prefix}{key}."))
        elif a != b:
            out.append(f"{prefix}{key}: expected {a!r}, found {b!r}")
    return out


def check_resume_settings(
    path: str | Path, stored: dict[str, Any], wanted: dict[str, Any], may_change: tuple[str, ...]
) -> None:
    """Refuse to resume the run saved in ``path``, started with the settings ``stored``, with
    the settings ``wanted`` when they differ in any field but ``may_change``: the resumed run
    would be another one. Values compare after a JSON round trip (tuples equal lists); a field
    of ``wanted`` missing from ``stored`` counts as changed.

    Raises:
        ValueError: naming each changed field with its old and new value.
    """
    old = json.loads(json.dumps(stored))
    new = json.loads(json.dumps(wanted))
    changed = sorted(k for k, v in new.items() if k not in may_change and old.get(k) != v)
    if changed:
        raise ValueError(
            f"{path}: the run was started with "
            + ", ".join(f"{k}={old.get(k)!r}" for k in changed)
            + "; resuming it with "
            + ", ".join(f"{k}={new[k]!r}" for k in changed)
            + f" would make another run (only {', '.join(may_change)} may change)"
        )
