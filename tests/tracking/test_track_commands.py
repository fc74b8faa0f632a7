"""The `track` command group, driven through argparse as the main CLI will."""

from __future__ import annotations

import argparse
import json

import pytest

from jitgym.tracking.commands import add_commands
from jitgym.tracking.data.motchallenge import write_mot_results, write_motchallenge_sequence


def parse(argv: list[str], extra=()) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="jitgym")
    add_commands(parser.add_subparsers(dest="command", required=True), extra=extra)
    return parser.parse_args(argv)


@pytest.fixture
def scored_folders(tmp_path, make_sequence):
    seq = make_sequence("s1", length=15)
    write_motchallenge_sequence(seq, tmp_path / "gt" / "s1")
    flat = seq.to_flat()
    write_mot_results(
        tmp_path / "pred" / "s1.txt", flat["frame"], flat["track_id"], flat["box_xywh"]
    )
    return tmp_path / "gt", tmp_path / "pred"


def test_eval_prints_table_json_and_figure(tmp_path, capsys, scored_folders):
    gt, pred = scored_folders
    png = tmp_path / "jitter.png"
    args = parse(
        ["track", "eval", "--gt", str(gt), "--pred", str(pred), "--json", "--jitter-png", str(png)]
    )
    assert args.func(args) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].split()[:3] == ["sequence", "HOTA", "MOTA"]
    summary = json.loads(lines[-1])
    assert summary["combined"]["mota"] == 100.0 and summary["combined"]["idf1"] == 100.0
    assert summary["jitter"]["method"] == "terciles"
    assert summary["jitter_png"] == str(png) and png.is_file()
    args = parse(
        [
            "track",
            "eval",
            "--gt",
            str(gt),
            "--pred",
            str(pred),
            "--json",
            "--shake-thresholds",
            "1,2",
        ]
    )
    assert args.func(args) == 0
    jitter = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["jitter"]
    assert jitter["method"] == "fixed" and jitter["edges"] == [1.0, 2.0]


def test_eval_bad_input_exits_2_with_message(tmp_path, capsys, scored_folders):
    gt, pred = scored_folders
    (pred / "s1.txt").write_text("1,1,1,1,5,5,1,-1,-1,-1\n99,1,1,1,5,5,1,-1,-1,-1\n")
    args = parse(["track", "eval", "--gt", str(gt), "--pred", str(pred)])
    assert args.func(args) == 2
    assert "s1.txt:2: frame 99 is beyond the sequence length 15" in capsys.readouterr().err
    args = parse(["track", "eval", "--gt", str(tmp_path / "missing"), "--pred", str(pred)])
    assert args.func(args) == 2


def test_peers_runs_and_scores(tmp_path, capsys, make_sequence, write_images):
    write_images(make_sequence("lin", length=20), tmp_path / "split" / "lin")
    args = parse(
        [
            "track",
            "peers",
            "--seq-root",
            str(tmp_path / "split"),
            "--out",
            str(tmp_path / "out"),
            "--trackers",
            "sort,botsort",
            "--detector",
            "noisy-gt",
            "--seed",
            "3",
            "--eval",
            "--json",
        ]
    )
    assert args.func(args) == 0
    assert (tmp_path / "out" / "sort" / "lin.txt").is_file()
    assert (tmp_path / "out" / "botsort" / "lin.txt").is_file()
    scores = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(scores) == {"sort", "botsort"}
    args = parse(
        [
            "track",
            "peers",
            "--seq-root",
            str(tmp_path / "split"),
            "--out",
            str(tmp_path / "out"),
            "--trackers",
            "deepsort",
        ]
    )
    assert args.func(args) == 2


def test_more_subcommands_can_be_registered():
    def add_train_command(track_subparsers):
        parser = track_subparsers.add_parser("train")
        parser.add_argument("--epochs", type=int, default=1)
        parser.set_defaults(func=lambda args: 0)

    args = parse(["track", "train", "--epochs", "3"], extra=[add_train_command])
    assert args.epochs == 3 and args.func(args) == 0
    with pytest.raises(SystemExit):
        parse(["track"])  # a subcommand is required
