import json

import numpy as np
import pytest
import torch

from jitgym.cli import main
from jitgym.tracking.data.synthetic import DatasetSpec, make_dataset
from jitgym.tracking.model.checkpoint import load_checkpoint
from jitgym.tracking.train import TrainConfig, train


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    make_dataset(
        DatasetSpec(out=root, split="train", sequences=1, frames=10, seed=9),
        workers=1,
        progress=False,
    )
    return root


def test_tiny_training_checkpoint_and_resume(tiny_data, tmp_path):
    torch.set_num_threads(1)
    cfg = TrainConfig(
        preset="jittrack",
        data_root=str(tiny_data),
        out_dir=str(tmp_path / "run"),
        total_steps=4,
        checkpoint_every=2,
        log_every=1,
        threads=1,
    )
    assert cfg.clip_length_at(0) == 2 and cfg.clip_length_at(3) == 4
    path = train(cfg, progress=False)
    first = load_checkpoint(path)
    assert first.meta["step"] == 4 and first.extra["step"] == 4
    more = TrainConfig(**{**cfg.__dict__, "total_steps": 6})
    path = train(more, resume=True, progress=False)
    again = load_checkpoint(path)
    assert again.meta["step"] == 6
    # Training moved the weights on from the first checkpoint.
    changed = any(
        not torch.equal(a, b)
        for a, b in zip(
            first.model.state_dict().values(), again.model.state_dict().values(), strict=True
        )
    )
    assert changed
    assert json.loads((tmp_path / "run" / "train_config.json").read_text())["total_steps"] == 6


def test_track_run_writes_mot_rows_and_video(tiny_data, tmp_path, capsys):
    torch.set_num_threads(1)
    cfg = TrainConfig(
        preset="motr-baseline",
        data_root=str(tiny_data),
        out_dir=str(tmp_path / "r"),
        total_steps=2,
        threads=1,
    )
    ckpt = train(cfg, progress=False)
    seq = tiny_data / "train" / "jit-train-000"
    assert (
        main(
            [
                "track",
                "run",
                "--seq",
                str(seq),
                "--tracker",
                str(ckpt),
                "--out",
                str(tmp_path / "out"),
                "--json",
            ]
        )
        == 0
    )
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["frames"] == 10
    assert (tmp_path / "out" / "jit-train-000.txt").exists()
    assert (tmp_path / "out" / "jit-train-000.mp4").stat().st_size > 0


def test_bad_train_config():
    with pytest.raises(ValueError, match="total_steps"):
        TrainConfig(total_steps=0)
    with pytest.raises(ValueError, match="clip_schedule"):
        TrainConfig(clip_schedule=((0.5, 2),))
    with pytest.raises(ValueError, match="unknown tracker"):
        from jitgym.tracking.shipped import shipped_checkpoint

        shipped_checkpoint("yolo")
    assert np.isfinite(TrainConfig().lr)
