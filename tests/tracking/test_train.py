import dataclasses
import json

import numpy as np
import pytest
import torch

from jitgym.cli import main
from jitgym.tracking.data.synthetic import DatasetSpec, make_dataset
from jitgym.tracking.model.checkpoint import load_checkpoint
from jitgym.tracking.model.config import DetectionRuleConfig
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


def tiny_baseline_checkpoint(data_root, out_dir):
    """A MOTR baseline trained for 2 steps on the tiny data (a checkpoint to run and tune)."""
    cfg = TrainConfig(
        preset="motr-baseline",
        data_root=str(data_root),
        out_dir=str(out_dir),
        total_steps=2,
        threads=1,
    )
    return train(cfg, progress=False)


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
    # Resuming with settings that would make another run is refused, naming them; the
    # checkpoint is left as it was.
    for change, shown in (
        ({"lr": 1e-3}, "lr=0.0002"),
        ({"backbone_precision": "bfloat16"}, "backbone_precision='float32'"),
        ({"clip_schedule": ((0.0, 2), (0.5, 3))}, "clip_schedule="),
    ):
        other = TrainConfig(**{**more.__dict__, **change})
        with pytest.raises(ValueError, match=f"run was started with {shown}.*another run"):
            train(other, resume=True, progress=False)
    assert load_checkpoint(path).meta["step"] == 6


def test_track_run_writes_mot_rows_and_video(tiny_data, tmp_path, capsys):
    torch.set_num_threads(1)
    ckpt = tiny_baseline_checkpoint(tiny_data, tmp_path / "r")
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


def runtime_donor(tiny_data, tmp_path):
    """A tiny trained checkpoint, and a copy of it saved with another run time (the donor)."""
    from jitgym.tracking.model.checkpoint import save_checkpoint

    torch.set_num_threads(1)
    ckpt = tiny_baseline_checkpoint(tiny_data, tmp_path / "r")
    loaded = load_checkpoint(ckpt)
    donor_runtime = DetectionRuleConfig(
        birth_score=loaded.config.runtime.birth_score, seen_weight=0.5
    )
    model = loaded.model
    model.config = model.config.replace(runtime=donor_runtime)
    donor = save_checkpoint(tmp_path / "donor.pt", model)
    return ckpt, load_checkpoint(ckpt), donor, donor_runtime


def test_track_run_takes_another_checkpoints_runtime_and_changes(tiny_data, tmp_path, capsys):
    ckpt, loaded, donor, donor_runtime = runtime_donor(tiny_data, tmp_path)
    seq = tiny_data / "train" / "jit-train-000"
    base = ["track", "run", "--seq", str(seq), "--tracker", str(ckpt), "--no-video", "--json"]
    out = ["--out", str(tmp_path / "out")]
    change = ["--runtime", '{"birth_score": 0.9, "camera_motion": true}']
    assert main(base + out + ["--runtime-from", str(donor)] + change) == 0
    used = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["runtime"]
    assert used == {
        **json.loads(json.dumps(dataclasses.asdict(donor_runtime))),  # tuples read back as lists
        "birth_score": 0.9,
        "camera_motion": True,
    }
    assert main(base + out + ["--runtime", '{"birth": 0.5}']) == 2
    assert "unknown RuntimeConfig fields ['birth']; accepted:" in capsys.readouterr().err
    assert main(base + out + ["--runtime", '{"death_score": 2}']) == 2
    assert "death_score=2 is outside the accepted range (0.0, 1.0)" in capsys.readouterr().err
    assert main(base + out + ["--runtime", '{"seen_weight": 0.5}']) == 2
    assert "unknown MotrRuleConfig fields ['seen_weight']" in capsys.readouterr().err
    assert main(base + out + ["--runtime", "[1]"]) == 2
    assert "--runtime must be a JSON object" in capsys.readouterr().err


def test_bad_train_config():
    with pytest.raises(ValueError, match="total_steps"):
        TrainConfig(total_steps=0)
    with pytest.raises(ValueError, match="clip_schedule"):
        TrainConfig(clip_schedule=((0.5, 2),))
    with pytest.raises(ValueError, match="unknown tracker"):
        from jitgym.tracking.shipped import shipped_checkpoint

        shipped_checkpoint("yolo")
    assert np.isfinite(TrainConfig().lr)
    with pytest.raises(ValueError, match="'yolo'.*jittrack-drift-mean1"):
        TrainConfig(preset="yolo").tracker_config()
    row = TrainConfig(preset="jittrack-drift-mean1").tracker_config()
    assert row.drift_loss and row.loss.drift_mean_one and row.sqr and row.mar


def test_detector_pretraining_feeds_stage_two(tiny_data, tmp_path):
    from jitgym.tracking.model.config import ModelConfig, jittrack, motr_baseline
    from jitgym.tracking.model.model import JitTrackModel
    from jitgym.tracking.pretrain import (
        PretrainConfig,
        detector_state,
        load_detector,
        pretrain_detector,
    )

    torch.set_num_threads(1)
    cfg = PretrainConfig(
        data_root=str(tiny_data), out_dir=str(tmp_path / "det"), steps=3, batch_size=2, threads=1
    )
    path = pretrain_detector(cfg, progress=False)
    blob = torch.load(path, weights_only=True)
    assert blob["meta"]["steps"] == 3
    trained = blob["state_dict"]
    assert trained and all(
        k.startswith(("backbone.", "encoder.", "center_head.", "level_")) for k in trained
    )
    # Both presets take the same detector weights; the rest stays as initialised.
    for factory in (jittrack, motr_baseline):
        torch.manual_seed(1)
        model = JitTrackModel(factory())
        decoder_before = {
            k: v.clone() for k, v in model.state_dict().items() if k.startswith("decoder.")
        }
        load_detector(model, path)
        for k, v in detector_state(model).items():
            assert torch.equal(v, trained[k]), k
        for k, v in decoder_before.items():
            assert torch.equal(model.state_dict()[k], v), k
    other = JitTrackModel(motr_baseline(ModelConfig(d_model=64)))
    with pytest.raises(ValueError, match="trained for model config"):
        load_detector(other, path)
    # A detector saved before ModelConfig.backbone_blocks existed (v1) fits the v1 backbone only.
    legacy = {**blob, "model_config": dict(blob["model_config"])}
    del legacy["model_config"]["backbone_blocks"]
    legacy_path = tmp_path / "legacy.pt"
    torch.save(legacy, legacy_path)
    with pytest.raises(ValueError, match="trained for model config"):
        load_detector(JitTrackModel(motr_baseline()), legacy_path)
    v1 = JitTrackModel(motr_baseline(ModelConfig(backbone_blocks=(1, 1, 1))))
    legacy["state_dict"] = detector_state(v1)
    torch.save(legacy, legacy_path)
    load_detector(v1, legacy_path)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(2)}, foreign)
    with pytest.raises(ValueError, match="not a jitgym detector checkpoint"):
        load_detector(JitTrackModel(motr_baseline()), foreign)
    run = TrainConfig(
        preset="motr-baseline",
        data_root=str(tiny_data),
        out_dir=str(tmp_path / "stage2"),
        total_steps=1,
        threads=1,
        init_detector=str(path),
    )
    assert load_checkpoint(train(run, progress=False)).meta["step"] == 1


def _checkpoint_and_val_split(tiny_data, tmp_path):
    """A tiny baseline checkpoint (trained on one thread) and a one-sequence val split."""
    torch.set_num_threads(1)
    ckpt = tiny_baseline_checkpoint(tiny_data, tmp_path / "r")
    make_dataset(
        DatasetSpec(out=tiny_data, split="val", sequences=1, frames=6, seed=9),
        workers=1,
        progress=False,
        resume=True,  # the second caller finds the split made: same settings, kept
    )
    return ckpt


def test_runtime_grid_and_tuned_checkpoint(tiny_data, tmp_path):
    from jitgym.tracking.model.config import MotrRuleConfig
    from jitgym.tracking.runtime_tuning import runtime_grid, tune_checkpoint

    grid = runtime_grid(MotrRuleConfig(), {"birth_score": (0.4, 0.6), "death_score": (0.3, 0.5)})
    # (0.4, 0.5) is skipped: a track would die above the birth score.
    assert [(r.birth_score, r.death_score) for r in grid] == [(0.4, 0.3), (0.6, 0.3), (0.6, 0.5)]
    with pytest.raises(ValueError, match="unknown MotrRuleConfig fields"):
        runtime_grid(MotrRuleConfig(), {"birth": (0.5,)})

    ckpt = _checkpoint_and_val_split(tiny_data, tmp_path)
    small = {"birth_score": (0.4, 0.7), "death_score": (0.3,), "output_score": (0.4,)}
    path, best, rows = tune_checkpoint(
        ckpt, tiny_data / "val", tmp_path / "t.pt", threads=1, grid=small
    )
    assert len(rows) == 2 and all(np.isfinite(r["mota"]) for r in rows)
    chosen = max(rows, key=lambda r: r["mota"] + r["idf1"])
    assert best.birth_score == chosen["birth_score"]
    assert load_checkpoint(path).config.runtime == best


def test_tune_command_takes_a_json_grid_and_rejects_bad_ones(tiny_data, tmp_path, capsys):
    from jitgym.cli import main

    ckpt = _checkpoint_and_val_split(tiny_data, tmp_path)
    out = tmp_path / "g.pt"
    grid = '{"birth_score": [0.7, 0.8], "miss_tolerance": [1]}'
    argv = ["track", "tune", "--checkpoint", str(ckpt), "--val", str(tiny_data / "val")]
    argv += ["--threads", "1"]  # the tiny-tracker tests after this one train on one thread
    assert main([*argv, "--out", str(out), "--grid", grid, "--json"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 3  # two grid rows, then the result
    assert load_checkpoint(out).config.runtime.miss_tolerance == 1
    for bad, match in [
        ("[0.5]", "non-empty JSON object"),
        ('{"birth_score": 0.5}', "needs a non-empty list"),
        ('{"birth": [0.5]}', "unknown MotrRuleConfig fields"),
        ("{birth", "must be a JSON object"),
    ]:
        assert main([*argv, "--grid", bad]) == 2
        assert match in capsys.readouterr().err


def test_fit_association_and_tune_first_check_their_input(tiny_data, tmp_path, capsys):
    """fit-association needs a run time that reports detections and keeps lost tracks; it
    fits nothing when no pair has both a same- and a different-person example; tune --first
    must name an existing sequence."""
    from jitgym.tracking.model.checkpoint import save_checkpoint

    torch.set_num_threads(1)
    ckpt = tiny_baseline_checkpoint(tiny_data, tmp_path / "r")
    split = str(tiny_data / "train")
    fit = ["track", "fit-association", "--val", split, "--out-dir", str(tmp_path / "fit")]
    assert main(fit + ["--checkpoint", str(ckpt)]) == 2
    err = capsys.readouterr().err
    assert "must be the detection-reporting rule" in err and "got MotrRuleConfig" in err
    loaded = load_checkpoint(ckpt)
    model = loaded.model
    model.config = model.config.replace(runtime=DetectionRuleConfig(revive_frames=5))
    ready = save_checkpoint(tmp_path / "ready.pt", model)
    # Two training steps detect nobody: there are no pairs to fit on.
    assert main(fit + ["--checkpoint", str(ready)]) == 2
    assert "needs both same-person and different-person pairs" in capsys.readouterr().err
    tune = ["track", "tune", "--checkpoint", str(ready), "--val", split, "--first", "3"]
    assert main(tune + ["--grid", '{"birth_score": [0.5]}']) == 2
    assert "first=3 must be an int in [0, 0]" in capsys.readouterr().err
    # Feature names and run-time changes are checked before any sequence is read.
    bad_names = ["--revive-features", "iou,nope,bias"]
    assert main(fit + ["--checkpoint", str(ready)] + bad_names) == 2
    assert "revival features ['iou', 'nope', 'bias'] must be distinct names" in (
        capsys.readouterr().err
    )
    assert main(fit + ["--checkpoint", str(ready), "--runtime", '{"velocity_gain": 2}']) == 2
    assert "velocity_gain=2 is outside" in capsys.readouterr().err
    assert main(fit + ["--checkpoint", str(ready), "--revive-hidden", "-1"]) == 2
    assert "revive_hidden must be an int >= 1, got -1" in capsys.readouterr().err
    assert main(fit + ["--checkpoint", str(ready), "--revive-members", "0"]) == 2
    assert "revive_members must be an int >= 1" in capsys.readouterr().err


def test_fit_appearance_checks_its_input(tiny_data, tmp_path, capsys):
    """fit-appearance names what is wrong: no checkpoint file, a bad count, a checkpoint whose
    detector finds nobody to fit on."""
    torch.set_num_threads(1)
    split = str(tiny_data / "train")
    fit = ["track", "fit-appearance", "--data", split, "--val", split]
    fit += ["--out-dir", str(tmp_path / "app"), "--threads", "1"]
    assert main(fit + ["--checkpoint", str(tmp_path / "none.pt")]) == 2
    assert "none.pt: no such file" in capsys.readouterr().err
    ckpt = tiny_baseline_checkpoint(tiny_data, tmp_path / "r")
    assert main(fit + ["--checkpoint", str(ckpt), "--val-sequences", "0"]) == 2
    assert "--val-sequences must be >= 1, got 0" in capsys.readouterr().err
    # Two training steps detect nobody: no detection matches a person.
    assert main(fit + ["--checkpoint", str(ckpt)]) == 2
    assert "no detection matched a ground-truth person" in capsys.readouterr().err


def test_detector_pretraining_resumes_exactly(tiny_data, tmp_path, capsys):
    from jitgym.cli import main
    from jitgym.tracking.pretrain import PretrainConfig, pretrain_detector

    torch.set_num_threads(1)
    base = dict(data_root=str(tiny_data), steps=4, batch_size=2, threads=1, checkpoint_every=2)
    whole = pretrain_detector(
        PretrainConfig(out_dir=str(tmp_path / "whole"), **base), progress=False
    )
    # The same run stopped after every step (max_minutes ~ 0 stops after one step) and resumed.
    parts = tmp_path / "parts"
    for _ in range(3):
        cfg = PretrainConfig(out_dir=str(parts), max_minutes=1e-9, **base)
        stopped = torch.load(pretrain_detector(cfg, progress=False, resume=True), weights_only=True)
    assert stopped["meta"]["steps"] == 3
    path = pretrain_detector(
        PretrainConfig(out_dir=str(parts), **base), progress=False, resume=True
    )
    a, b = torch.load(whole, weights_only=True), torch.load(path, weights_only=True)
    assert b["meta"]["steps"] == 4
    assert [s["steps"] for s in b["meta"]["segments"]] == [[0, 1], [1, 2], [2, 3], [3, 4]]
    assert a["state_dict"].keys() == b["state_dict"].keys()
    for k, v in a["state_dict"].items():
        assert torch.equal(v, b["state_dict"][k]), k
    assert a["meta"]["final_loss"] == b["meta"]["final_loss"]
    # Without --resume a run starts again from step 0.
    again = pretrain_detector(
        PretrainConfig(out_dir=str(parts), max_minutes=1e-9, **base), progress=False
    )
    assert torch.load(again, weights_only=True)["meta"]["steps"] == 1
    # A resumed run with other settings is refused, by name.
    bad = ["track", "pretrain", "--data-root", str(tiny_data), "--out", str(parts), "--resume"]
    assert main([*bad, "--steps", "8", "--batch-size", "2", "--threads", "1"]) == 2
    err = capsys.readouterr().err
    assert "the run was started with steps=4" in err and "resuming it with steps=8" in err
    (parts / "resume.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable stage-1 resume file"):
        pretrain_detector(PretrainConfig(out_dir=str(parts), **base), progress=False, resume=True)


@pytest.mark.parametrize(
    ("name", "precision"), [("detector-v2", "float32"), ("detector-v5", "bfloat16")]
)
def test_shipped_stage_one_detector_loads_into_both_presets(tmp_path, name, precision):
    from pathlib import Path

    import jitgym
    from jitgym.tracking.model.config import ModelConfig, jittrack, motr_baseline
    from jitgym.tracking.model.model import JitTrackModel
    from jitgym.tracking.pretrain import detector_state, load_detector

    path = Path(jitgym.__file__).parent / "assets" / "detectors" / f"{name}.pt"
    blob = torch.load(path, weights_only=True)
    assert blob["meta"]["steps"] == blob["meta"]["pretrain_config"]["steps"] == 12000
    assert blob["meta"]["pretrain_config"].get("backbone_precision", "float32") == precision
    for factory in (jittrack, motr_baseline):
        model = JitTrackModel(factory())
        meta = load_detector(model, path)
        assert meta["steps"] == 12000
        for k, v in detector_state(model).items():
            assert torch.equal(v, blob["state_dict"][k]), k
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(ValueError, match="not a readable detector checkpoint"):
        load_detector(JitTrackModel(jittrack()), truncated)
    # A smaller decoder takes the same detector; a wider encoder does not.
    small = JitTrackModel(jittrack(ModelConfig(dec_layers=2, num_det_queries=40)))
    load_detector(small, path)
    for k, v in detector_state(small).items():
        assert torch.equal(v, blob["state_dict"][k]), k
    assert len(small.decoder.layers) == 2 and small.det_content.num_embeddings == 40
    with pytest.raises(ValueError, match=r"detector fields \['enc_layers'\]"):
        load_detector(JitTrackModel(jittrack(ModelConfig(enc_layers=3))), path)


def test_model_overrides_reach_the_trained_network(tiny_data, tmp_path, capsys):
    cfg = TrainConfig(preset="+MIDT", model={"dec_layers": 2, "backbone_blocks": [1, 1, 1]})
    built = cfg.tracker_config()
    assert built.model.dec_layers == 2 and built.model.backbone_blocks == (1, 1, 1)
    assert built.denoising == "motion" and not built.sqr
    with pytest.raises(ValueError, match=r"unknown model keys \['layers'\]"):
        TrainConfig(model={"layers": 2})
    with pytest.raises(ValueError, match="dec_layers=0 is outside"):
        TrainConfig(model={"dec_layers": 0})
    out = tmp_path / "run"
    args = [
        "track",
        "train",
        "--preset",
        "motr-baseline",
        "--data-root",
        str(tiny_data),
        "--out-dir",
        str(out),
        "--total-steps",
        "1",
        "--threads",
        "1",
    ]
    assert main(args + ["--model", '{"dec_layers": 1, "num_det_queries": 20}']) == 0
    model = load_checkpoint(out / "last.pt").model
    assert len(model.decoder.layers) == 1 and model.det_content.num_embeddings == 20
    capsys.readouterr()
    assert main(args + ["--model", "[1]"]) == 2
    assert "--model must be a JSON object of ModelConfig field -> value" in capsys.readouterr().err


def test_set_runtime_writes_a_copy_with_the_donors_runtime(tiny_data, tmp_path, capsys):
    ckpt, loaded, donor, donor_runtime = runtime_donor(tiny_data, tmp_path)
    out = tmp_path / "copy.pt"
    base = ["track", "set-runtime", "--checkpoint", str(ckpt), "--out", str(out), "--json"]
    assert main(base + ["--runtime-from", str(donor), "--runtime", '{"birth_score": 0.9}']) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["changes"] == {"birth_score": 0.9}
    copy = load_checkpoint(out)
    assert copy.config.runtime == dataclasses.replace(donor_runtime, birth_score=0.9)
    assert copy.config.replace(runtime=loaded.config.runtime) == loaded.config
    original = load_checkpoint(ckpt)  # untouched, and the weights are the same
    assert original.config.runtime == loaded.config.runtime
    for name, tensor in original.model.state_dict().items():
        assert torch.equal(tensor, copy.model.state_dict()[name]), name
    assert copy.meta["set_runtime"][-1]["runtime_from"] == str(donor)
    assert copy.extra == {}

    assert main(["track", "set-runtime", "--checkpoint", str(ckpt), "--out", str(out)]) == 2
    assert "give --runtime-from TRACKER and / or --runtime JSON" in capsys.readouterr().err
    assert main(base[:-3] + ["--out", str(ckpt), "--runtime", '{"birth_score": 0.9}']) == 2
    assert "is the --checkpoint itself" in capsys.readouterr().err
    assert main(base + ["--runtime", '{"birth_score": 2}']) == 2
    assert "birth_score=2 is outside the accepted range" in capsys.readouterr().err
    assert main(base + ["--runtime-from", str(tmp_path / "none.pt")]) == 2
    assert "none.pt: no such file" in capsys.readouterr().err


def test_bfloat16_backbone_trains_both_stages_and_is_recorded(tiny_data, tmp_path, capsys):
    from jitgym.tracking.pretrain import PretrainConfig, pretrain_detector

    torch.set_num_threads(1)
    with pytest.raises(ValueError, match="backbone_precision must be one of.*'half'"):
        PretrainConfig(backbone_precision="half")
    with pytest.raises(ValueError, match="backbone_precision must be one of.*'fp16'"):
        TrainConfig(backbone_precision="fp16")
    base = dict(data_root=str(tiny_data), steps=2, batch_size=2, threads=1)
    det = pretrain_detector(
        PretrainConfig(out_dir=str(tmp_path / "det"), backbone_precision="bfloat16", **base),
        progress=False,
    )
    blob = torch.load(det, weights_only=True)
    assert blob["meta"]["pretrain_config"]["backbone_precision"] == "bfloat16"
    assert np.isfinite(blob["meta"]["final_loss"])
    assert all(v.dtype == torch.float32 for v in blob["state_dict"].values())
    # Resuming it in float32 would make another run: refused by name.
    with pytest.raises(ValueError, match="backbone_precision='bfloat16'"):
        pretrain_detector(
            PretrainConfig(out_dir=str(tmp_path / "det"), **base),
            progress=False,
            resume=True,
        )
    # Stage 2 from it, with the flag on the command line.
    out = tmp_path / "s2"
    args = [
        "track",
        "train",
        "--preset",
        "jittrack",
        "--data-root",
        str(tiny_data),
        "--out-dir",
        str(out),
        "--total-steps",
        "2",
        "--threads",
        "1",
        "--init-detector",
        str(det),
        "--backbone-precision",
        "bfloat16",
    ]
    assert main(args) == 0
    loaded = load_checkpoint(out / "last.pt")
    assert loaded.meta["train_config"]["backbone_precision"] == "bfloat16"
    assert loaded.meta["step"] == 2
    with pytest.raises(SystemExit):
        main([*args[:-1], "float16"])
    assert "invalid choice: 'float16'" in capsys.readouterr().err
