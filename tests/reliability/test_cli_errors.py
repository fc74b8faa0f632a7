"""User errors are one line naming the value, exit status 2, no traceback; plain footage runs.

Each test is one defect of issue 40, item 5 (tracebacks for user errors; unlabelled footage
refused), except ``train_rl.py --total-timesteps``, which is not a ``jitgym`` command.
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np
import pytest

from jitgym.cli import build_parser
from jitgym.tracking.data.motchallenge import SeqInfo, mot_image_path, write_seqinfo


def _one_line_error(code: int, err: list[str], prog: str, *names: str) -> None:
    assert code == 2, err
    assert len(err) == 1, err
    assert err[0].startswith(f"{prog}: error: "), err
    for name in names:
        assert name in err[0], (name, err)


def _footage(seq_dir, frames: int = 3, corrupt: int | None = None) -> None:
    """A sequence of plain footage: seqinfo.ini and images, no gt/gt.txt."""
    write_seqinfo(seq_dir / "seqinfo.ini", SeqInfo("cam", 10.0, frames, 256, 144))
    rng = np.random.default_rng(0)
    for t in range(1, frames + 1):
        path = mot_image_path(seq_dir, t)
        path.parent.mkdir(parents=True, exist_ok=True)
        if t == corrupt:
            path.write_bytes(b"\xff\xd8 not a jpeg")
        else:
            cv2.imwrite(str(path), rng.integers(0, 255, (144, 256, 3), dtype=np.uint8))


@pytest.mark.parametrize("kind", ["missing", "empty", "corrupt"])
def test_track_run_on_a_bad_video_is_one_line(tmp_path, cli, kind):
    video = tmp_path / "flight.mp4"
    if kind == "empty":
        video.write_bytes(b"")
    elif kind == "corrupt":
        video.write_bytes(np.random.default_rng(1).bytes(4096))
    out = tmp_path / "out"
    code, err = cli(["track", "run", "--video", str(video), "--out", str(out), "--threads", "1"])
    _one_line_error(code, err, "jitgym track run", str(video))
    assert not out.exists() or not any(out.iterdir())


def test_track_run_on_a_sequence_without_seqinfo_is_one_line(tmp_path, cli):
    (tmp_path / "seq" / "img1").mkdir(parents=True)
    code, err = cli(["track", "run", "--seq", str(tmp_path / "seq"), "--out", str(tmp_path)])
    _one_line_error(code, err, "jitgym track run", "seqinfo.ini", str(tmp_path / "seq"))


def test_track_run_tracks_plain_footage_without_gt(tmp_path, cli):
    _footage(tmp_path / "cam")
    out = tmp_path / "out"
    code, err = cli(["track", "run", "--seq", str(tmp_path / "cam"), "--out", str(out),
                     "--threads", "1"])  # fmt: skip
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["cam.mp4", "cam.txt"]
    assert cv2.VideoCapture(str(out / "cam.mp4")).get(cv2.CAP_PROP_FRAME_COUNT) == 3


def test_a_corrupt_frame_leaves_no_partial_video(tmp_path, cli):
    _footage(tmp_path / "cam", corrupt=2)
    out = tmp_path / "out"
    code, err = cli(["track", "run", "--seq", str(tmp_path / "cam"), "--out", str(out),
                     "--threads", "1"])  # fmt: skip
    _one_line_error(code, err, "jitgym track run", "000002.jpg")
    assert not out.exists() or list(out.iterdir()) == []


def test_benchmark_follow_with_an_unknown_policy_is_one_line(tmp_path, cli):
    code, err = cli(["benchmark", "follow", "--policies", "nope", "--scenarios", "straight",
                     "--episodes", "1", "--out", str(tmp_path / "b"), "--no-progress"])  # fmt: skip
    _one_line_error(code, err, "jitgym benchmark follow", "'nope'")


def _parsers(parser: argparse.ArgumentParser):
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _parsers(sub)


def test_every_help_text_renders():
    parsers = list(_parsers(build_parser()))
    assert len(parsers) > 20
    for parser in parsers:
        assert parser.prog in parser.format_help()  # a stray "%" raised ValueError here


def test_bench_soak_with_zero_resets_is_refused(capsys):
    from jitgym.cli import main

    with pytest.raises(SystemExit) as stop:  # argparse's usage error: status 2
        main(["bench", "soak", "--resets", "0"])
    assert stop.value.code == 2
    assert "argument --resets: must be ≥ 1, got 0" in capsys.readouterr().err


def test_debug_shows_the_traceback(tmp_path, capsys):
    from jitgym.cli import main

    video = tmp_path / "none.mp4"
    assert main(["track", "run", "--video", str(video), "--out", str(tmp_path), "--debug"]) == 2
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err and "FileNotFoundError" in err
    assert err.rstrip().endswith(f"jitgym track run: error: video not found: {video}")


def test_dataset_make_bad_values_are_one_line(tmp_path, cli):
    code, err = cli(["dataset", "make", "--out", str(tmp_path), "--split", "test",
                     "--frames", "1"])  # fmt: skip
    _one_line_error(code, err, "jitgym dataset make", "frames", "1")
    out_file = tmp_path / "file"
    out_file.write_text("x")
    code, err = cli(["dataset", "make", "--out", str(out_file), "--split", "test",
                     "--frames", "4", "--sequences", "1"])  # fmt: skip
    _one_line_error(code, err, "jitgym dataset make", str(out_file))
