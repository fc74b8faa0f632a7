"""TrackEval scoring: golden cases, bad input, and the shake-binned ID-switch analysis."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from jitgym.tracking.data.motchallenge import (
    SeqInfo,
    write_mot_results,
    write_motchallenge_sequence,
    write_seqinfo,
)
from jitgym.tracking.data.sequence import MotSequence
from jitgym.tracking.evaluation import (
    EvaluationConfig,
    FrameStats,
    analyse_jitter,
    evaluate,
    format_results_table,
    plot_jitter_figure,
)


def write_gt_as_results(sequence: MotSequence, path: Path) -> None:
    flat = sequence.to_flat()
    write_mot_results(path, flat["frame"], flat["track_id"], flat["box_xywh"])


@pytest.fixture
def two_sequences(tmp_path, make_sequence):
    gt_dir = tmp_path / "gt"
    sequences = [make_sequence("a", length=20), make_sequence("b", length=12, num_objects=2)]
    for seq in sequences:
        write_motchallenge_sequence(seq, gt_dir / seq.name)
    return gt_dir, sequences


def test_ground_truth_against_itself_scores_100(tmp_path, two_sequences):
    gt_dir, sequences = two_sequences
    for seq in sequences:
        write_gt_as_results(seq, tmp_path / "pred" / f"{seq.name}.txt")
    results = evaluate(gt_dir, tmp_path / "pred")
    assert list(results.per_sequence) == ["a", "b"]
    for scores in [*results.per_sequence.values(), results.combined]:
        assert scores.mota == pytest.approx(100.0)
        assert scores.idf1 == pytest.approx(100.0)
        assert scores.hota == pytest.approx(100.0)
        assert scores.motp == pytest.approx(100.0)
        assert scores.false_positives == scores.false_negatives == scores.id_switches == 0
    assert results.combined.gt_boxes == 20 * 3 + 12 * 2
    assert results.combined.mostly_tracked == 5
    json.dumps(results.to_dict())  # JSON-ready


def write_swap_case(root: Path) -> tuple[Path, Path]:
    """Two pedestrians A (id 1) and B (id 2), 4 frames, far apart.

    Tracker id 1 follows A in frames 1-2 and B in 3-4, tracker id 2 follows B in 1-2 and A in
    frame 3 (A is missed in frame 4); tracker id 3 is a false positive in frame 2.

    Hand count (CLEAR, IoU ≥ 0.5): GT = 8, TP = 7, FN = 1, FP = 1, IDSW = 2 (A and B both
    change tracker in frame 3) -> MOTA = (7 - 1 - 2) / 8 = 50 %. MT: B 4/4 = MT, A 3/4 = PT.
    Identity: the best one-to-one id matching is A-1, B-2 with 2 + 2 = 4 IDTP; 8 GT boxes and
    8 predicted boxes give IDFN = IDFP = 4, IDF1 = 2·4 / (8 + 8) = 50 %, IDP = IDR = 50 %.
    """
    a = [10.0, 10.0, 20.0, 40.0]
    b = [200.0, 10.0, 20.0, 40.0]
    far = [100.0, 150.0, 20.0, 40.0]
    gt_dir = root / "gt"
    write_seqinfo(gt_dir / "swap" / "seqinfo.ini", SeqInfo("swap", 30.0, 4, 320, 240))
    gt_lines = [
        f"{t},{i},{','.join(map(str, box))},1,1,1"
        for t in range(1, 5)
        for i, box in ((1, a), (2, b))
    ]
    (gt_dir / "swap" / "gt").mkdir()
    (gt_dir / "swap" / "gt" / "gt.txt").write_text("\n".join(gt_lines) + "\n")
    rows = [
        (1, 1, a),
        (1, 2, b),
        (2, 1, a),
        (2, 2, b),
        (2, 3, far),
        (3, 1, b),
        (3, 2, a),
        (4, 1, b),
    ]
    pred_dir = root / "pred"
    write_mot_results(
        pred_dir / "swap.txt",
        [r[0] for r in rows],
        [r[1] for r in rows],
        np.array([r[2] for r in rows]),
    )
    return gt_dir, pred_dir


def test_hand_built_swap_miss_and_false_positive(tmp_path):
    gt_dir, pred_dir = write_swap_case(tmp_path)
    results = evaluate(gt_dir, pred_dir)
    s = results.combined
    assert (s.gt_boxes, s.false_negatives, s.false_positives, s.id_switches) == (8, 1, 1, 2)
    assert s.mota == pytest.approx(50.0)
    assert s.motp == pytest.approx(100.0)
    assert s.idf1 == pytest.approx(50.0)
    assert s.idp == pytest.approx(50.0) and s.idr == pytest.approx(50.0)
    assert s.recall == pytest.approx(87.5) and s.precision == pytest.approx(87.5)
    assert (s.mostly_tracked, s.partly_tracked, s.mostly_lost) == (1, 1, 0)
    assert results.frame_stats["swap"].id_switches.tolist() == [0, 0, 2, 0]
    assert results.jitter is None  # no shake.txt
    assert "swap" in format_results_table(results)


def test_min_height_ignores_short_people_and_the_predictions_on_them(tmp_path):
    """Pedestrian B made 10 px tall in the GT: with min_height 20 only A is scored, and the
    tracks that lie on B are dropped instead of counted as false positives."""
    gt_dir, pred_dir = write_swap_case(tmp_path)
    gt_file = gt_dir / "swap" / "gt" / "gt.txt"
    lines = [line.split(",") for line in gt_file.read_text().split()]
    for cells in lines:
        if cells[1] == "2":
            cells[5] = "36.0"  # still matches B's 40 px predictions (IoU 0.9)
    gt_file.write_text("\n".join(",".join(c) for c in lines) + "\n")
    full = evaluate(gt_dir, pred_dir).combined
    assert full.gt_boxes == 8 and full.false_positives == 1
    s = evaluate(gt_dir, pred_dir, config=EvaluationConfig(min_height_px=37.0)).combined
    # A alone: 4 boxes; tracker 1 on A in frames 1-2, tracker 2 on A in frame 3, missed in 4.
    assert (s.gt_boxes, s.false_negatives, s.id_switches) == (4, 1, 1)
    assert s.false_positives == 1  # the far box; the boxes on B are not counted
    assert s.mota == pytest.approx(100 * (3 - 1 - 1) / 4)
    with pytest.raises(ValueError, match="min_height_px needs preprocess"):
        EvaluationConfig(min_height_px=10.0, preprocess=False)
    with pytest.raises(ValueError, match="min_height_px must be in"):
        EvaluationConfig(min_height_px=-1.0)


@pytest.mark.parametrize("content", ["", "\n\n"])
def test_empty_prediction_scores_all_misses(tmp_path, two_sequences, content):
    gt_dir, sequences = two_sequences
    (tmp_path / "pred").mkdir()
    for seq in sequences:
        (tmp_path / "pred" / f"{seq.name}.txt").write_text(content)
    s = evaluate(gt_dir, tmp_path / "pred").combined
    assert s.false_negatives == s.gt_boxes == 84
    assert s.false_positives == s.id_switches == 0
    assert s.mota == s.recall == s.idf1 == s.hota == 0.0
    assert s.mostly_lost == 5


def test_missing_prediction_file_is_an_error(tmp_path, two_sequences):
    gt_dir, sequences = two_sequences
    write_gt_as_results(sequences[0], tmp_path / "pred" / "a.txt")
    with pytest.raises(FileNotFoundError, match=r"no result file for sequence b: .*b\.txt"):
        evaluate(gt_dir, tmp_path / "pred")
    assert evaluate(gt_dir, tmp_path / "pred", sequences=["a"]).combined.mota == 100.0


def test_missing_sequence_and_folders_are_errors(tmp_path, two_sequences):
    gt_dir, sequences = two_sequences
    for seq in sequences:
        write_gt_as_results(seq, tmp_path / "pred" / f"{seq.name}.txt")
    with pytest.raises(FileNotFoundError, match="no ground truth for sequence 'zzz'"):
        evaluate(gt_dir, tmp_path / "pred", sequences=["a", "zzz"])
    with pytest.raises(FileNotFoundError, match="prediction folder not found"):
        evaluate(gt_dir, tmp_path / "nothing")
    (tmp_path / "pred" / "stray.txt").write_text("")
    with pytest.raises(ValueError, match=r"result files \['stray'\] .* no ground-truth"):
        evaluate(gt_dir, tmp_path / "pred")


def test_prediction_beyond_sequence_length_is_an_error(tmp_path, two_sequences):
    gt_dir, sequences = two_sequences
    for seq in sequences:
        write_gt_as_results(seq, tmp_path / "pred" / f"{seq.name}.txt")
    with (tmp_path / "pred" / "b.txt").open("a") as handle:
        handle.write("13,1,1,1,5,5,1,-1,-1,-1\n")
    with pytest.raises(ValueError, match=r"b\.txt:25: frame 13 is beyond the sequence length 12"):
        evaluate(gt_dir, tmp_path / "pred")


def test_malformed_prediction_row_names_file_and_line(tmp_path, two_sequences):
    gt_dir, sequences = two_sequences
    for seq in sequences:
        write_gt_as_results(seq, tmp_path / "pred" / f"{seq.name}.txt")
    (tmp_path / "pred" / "a.txt").write_text("1,1,1,1,5,5,1,-1,-1,-1\n1,2,1,1,5\n")
    with pytest.raises(ValueError, match=r"a\.txt:2: expected at least 7"):
        evaluate(gt_dir, tmp_path / "pred")
    (tmp_path / "pred" / "a.txt").write_text("1,1,1,1,5,5,1,2,-1,-1\n")
    with pytest.raises(ValueError, match=r"a\.txt:1: result class column must be ≤ 1"):
        evaluate(gt_dir, tmp_path / "pred")


def noisy_tracker_output(sequence: MotSequence, rng: np.random.Generator, path: Path) -> None:
    """GT with random misses, jitter, false positives and identity swaps."""
    frames, ids, boxes = [], [], []
    relabel = {int(i): int(i) for i in np.unique(sequence.to_flat()["track_id"])}
    next_id = 100
    for t in sequence.frames:
        if rng.random() < 0.15:  # a random track gets a new identity
            key = int(rng.choice(list(relabel)))
            relabel[key] = next_id
            next_id += 1
        for box, i in zip(sequence.boxes[t], sequence.ids[t], strict=True):
            if rng.random() < 0.1:
                continue
            frames.append(t)
            ids.append(relabel[int(i)])
            boxes.append(box + rng.normal(0, 1.5, 4))
        if rng.random() < 0.3:
            frames.append(t)
            ids.append(999)
            boxes.append([250.0, 200.0, 20.0, 30.0])
    write_mot_results(path, frames, ids, np.array(boxes).reshape(-1, 4))


def test_jitter_bins_total_the_trackeval_id_switches(tmp_path, make_sequence):
    gt_dir = tmp_path / "gt"
    rng = np.random.default_rng(3)
    for k in range(3):
        seq = make_sequence(f"s{k}", length=40, num_objects=3)
        write_motchallenge_sequence(seq, gt_dir / seq.name)
        noisy_tracker_output(seq, rng, tmp_path / "pred" / f"{seq.name}.txt")
    results = evaluate(gt_dir, tmp_path / "pred")
    total = results.combined.id_switches
    assert total > 5
    per_frame = sum(int(s.id_switches.sum()) for s in results.frame_stats.values())
    assert per_frame == total
    for name, stats in results.frame_stats.items():
        assert int(stats.id_switches.sum()) == results.per_sequence[name].id_switches
    jitter = results.jitter
    assert jitter is not None and jitter.method == "terciles"
    assert jitter.id_switches == total
    assert sum(b.gt_boxes for b in jitter.bins) == results.combined.gt_boxes
    assert sum(b.frames for b in jitter.bins) == 120
    for b in jitter.bins:
        assert b.id_switches_per_1000_gt == pytest.approx(1000 * b.id_switches / b.gt_boxes)

    fixed = evaluate(
        gt_dir,
        tmp_path / "pred",
        config=EvaluationConfig(shake_bins="fixed", shake_thresholds=(1.0, 2.0)),
    )
    assert fixed.jitter is not None and fixed.jitter.edges == (1.0, 2.0)
    assert fixed.jitter.id_switches == total


def test_analyse_jitter_bins_by_hand():
    stats = FrameStats(
        sequence="s",
        gt_boxes=np.array([10, 10, 10, 10, 10, 10]),
        id_switches=np.array([0, 1, 0, 2, 0, 3]),
        shake_deg=np.array([0.0, 0.2, -1.0, 1.5, 3.0, -5.0]),  # magnitude is binned
    )
    jitter = analyse_jitter([stats], thresholds=(0.5, 2.0))
    assert jitter is not None
    assert [b.frames for b in jitter.bins] == [2, 2, 2]
    assert [b.id_switches for b in jitter.bins] == [1, 2, 3]
    assert [b.id_switches_per_1000_gt for b in jitter.bins] == [50.0, 100.0, 150.0]
    terciles = analyse_jitter([stats])
    assert terciles is not None and [b.frames for b in terciles.bins] == [2, 2, 2]
    no_shake = FrameStats("t", np.array([1]), np.array([0]))
    assert analyse_jitter([no_shake]) is None
    mixed = analyse_jitter([stats, no_shake], thresholds=(0.5, 2.0))
    assert mixed is not None and mixed.sequences_without_shake == ("t",)


def test_plot_jitter_figure_writes_png(tmp_path, make_sequence):
    seq = make_sequence("s0", length=30)
    write_motchallenge_sequence(seq, tmp_path / "gt" / "s0")
    noisy_tracker_output(seq, np.random.default_rng(0), tmp_path / "pred" / "s0.txt")
    results = evaluate(tmp_path / "gt", tmp_path / "pred")
    path = plot_jitter_figure(results, tmp_path / "fig" / "jitter.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="no shake data"):
        plot_jitter_figure(results, tmp_path / "x.png", sequence="missing")
