"""Checkpoints: exact round trip, clear errors for truncated, foreign or mismatched files."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from jitgym.tracking.model.checkpoint import (
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
)
from jitgym.tracking.model.config import jittrack
from jitgym.tracking.model.model import JitTrackModel, TrackQueries
from jitgym.tracking.model.runtime import JitTrackTracker

from .synthetic import render, rgb_uint8, tiny_model_config


@pytest.fixture
def model() -> JitTrackModel:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        m = JitTrackModel(jittrack(tiny_model_config()))
        for p in m.parameters():  # move every weight off its initial value
            p.data.add_(torch.randn_like(p) * 0.01)
    return m.eval()


def outputs(m: JitTrackModel) -> list[torch.Tensor]:
    image, boxes, _ = render((1, 2))
    tracks = TrackQueries(
        torch.linspace(-1, 1, 2 * m.d_model).view(2, -1),
        torch.tensor([[0.3, 0.4, 0.1, 0.3], [0.6, 0.5, 0.1, 0.3]]),
    )
    with torch.no_grad():
        out = m.forward_frame(image, tracks)
    return [out.logits, out.boxes, out.hidden]


def test_save_then_load_gives_identical_outputs(model: JitTrackModel, tmp_path: Path) -> None:
    path = save_checkpoint(
        tmp_path / "ckpt" / "jittrack.pt", model, meta={"data_seed": 7}, extra={"step": 12}
    )
    loaded = load_checkpoint(path, expected_config=model.config)
    assert loaded.config == model.config and not loaded.model.training
    assert loaded.meta == {"data_seed": 7} and loaded.extra == {"step": 12}
    for a, b in zip(outputs(model), outputs(loaded.model), strict=True):
        assert torch.equal(a, b)
    tracker = JitTrackTracker.from_checkpoint(path)
    image, _, _ = render((0, 0))
    assert isinstance(tracker.update(rgb_uint8(image)), list)


def test_truncated_checkpoint_raises_a_clear_error(model: JitTrackModel, tmp_path: Path) -> None:
    path = save_checkpoint(tmp_path / "full.pt", model)
    data = path.read_bytes()
    cut = tmp_path / "cut.pt"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"cut\.pt.*truncated or not a torch file"):
        load_checkpoint(cut)
    with pytest.raises(CheckpointError, match="no such file"):
        load_checkpoint(tmp_path / "missing.pt")


def test_foreign_or_mismatched_files_raise_clear_errors(
    model: JitTrackModel, tmp_path: Path
) -> None:
    foreign = tmp_path / "foreign.pt"
    torch.save({"model": model.state_dict()}, foreign)
    with pytest.raises(CheckpointError, match=r"foreign\.pt is not a jitgym tracker checkpoint"):
        load_checkpoint(foreign)
    path = save_checkpoint(tmp_path / "a.pt", model)
    other = jittrack(tiny_model_config(d_model=16))
    with pytest.raises(CheckpointError, match=r"config differs.*model\.d_model: expected 16"):
        load_checkpoint(path, expected_config=other)
    # Weights altered after saving: the stored digest catches it.
    payload = torch.load(path, weights_only=True)
    name = next(iter(payload["state_dict"]))
    payload["state_dict"][name] = payload["state_dict"][name] + 1.0
    tampered = tmp_path / "tampered.pt"
    torch.save(payload, tampered)
    with pytest.raises(CheckpointError, match=r"tampered\.pt weights do not match their sha256"):
        load_checkpoint(tampered)
    payload["format_version"] = 99
    old = tmp_path / "future.pt"
    torch.save(payload, old)
    with pytest.raises(CheckpointError, match="format_version=99"):
        load_checkpoint(old)


def test_checkpoint_error_is_a_value_error() -> None:
    assert issubclass(CheckpointError, ValueError)


def test_extra_training_state_survives_for_resume(model: JitTrackModel, tmp_path: Path) -> None:
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    image, _, _ = render((0, 0))
    model.forward_frame(image).logits.sum().backward()
    opt.step()
    path = save_checkpoint(tmp_path / "resume.pt", model, extra={"optimizer": opt.state_dict()})
    loaded = load_checkpoint(path)
    resumed = torch.optim.AdamW(loaded.model.parameters(), lr=1e-3)
    resumed.load_state_dict(loaded.extra["optimizer"])
    state = resumed.state_dict()["state"]
    assert len(state) == len(opt.state_dict()["state"]) and int(state[0]["step"]) == 1
