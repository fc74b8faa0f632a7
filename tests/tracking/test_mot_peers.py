"""Peers from the `trackers` package on a tiny synthetic sequence, scored by TrackEval."""

from __future__ import annotations

import numpy as np
import pytest

from jitgym.tracking.data.motchallenge import read_mot_file
from jitgym.tracking.evaluation import evaluate
from jitgym.tracking.peers import (
    PEER_TRACKERS,
    NoisyDetectorConfig,
    NoisyGroundTruthDetector,
    make_tracker,
    run_peers,
    run_tracker,
    tune_peers,
)


@pytest.fixture(scope="module")
def tiny_split(tmp_path_factory, make_sequence, write_images):
    root = tmp_path_factory.mktemp("peers") / "split"
    sequence = write_images(make_sequence("lin01", length=40, num_objects=3), root / "lin01")
    return root, sequence


def test_all_peers_write_valid_files_that_score_well(tmp_path, tiny_split):
    root, sequence = tiny_split
    detector = NoisyGroundTruthDetector(
        NoisyDetectorConfig(miss_rate=0.05, false_positives_per_frame=0.3, box_noise_std=0.02),
        seed=0,
    )
    result_dirs = run_peers([sequence], tmp_path / "out", list(PEER_TRACKERS), detector)
    assert sorted(result_dirs) == sorted(PEER_TRACKERS)
    detections = read_mot_file(tmp_path / "out" / "detections" / "lin01.txt", "det")
    assert len(detections) > 100
    for name, folder in result_dirs.items():
        rows = read_mot_file(folder / "lin01.txt", "result")  # valid MOT rows, unique ids
        assert rows.track_id.min() >= 1 and rows.frame.max() <= sequence.length
        scores = evaluate(root, folder).combined
        assert scores.mota > 50.0, (name, scores)


def test_detector_is_seeded_and_follows_its_noise_model(make_sequence):
    sequence = make_sequence("many", length=200, num_objects=6, size=(1000, 480))
    config = NoisyDetectorConfig(miss_rate=0.2, false_positives_per_frame=1.0, box_noise_std=0.0)
    first = NoisyGroundTruthDetector(config, seed=1).detect_sequence(sequence)
    again = NoisyGroundTruthDetector(config, seed=1).detect_sequence(sequence)
    other = NoisyGroundTruthDetector(config, seed=2).detect_sequence(sequence)
    assert all(np.array_equal(first[t].box_xywh, again[t].box_xywh) for t in sequence.frames)
    assert any(not np.array_equal(first[t].box_xywh, other[t].box_xywh) for t in sequence.frames)
    true_positives = sum(int((~d.is_false_positive).sum()) for d in first.values())
    false_positives = sum(int(d.is_false_positive.sum()) for d in first.values())
    assert true_positives / sequence.num_boxes == pytest.approx(0.8, abs=0.04)
    assert false_positives / sequence.length == pytest.approx(1.0, abs=0.2)
    # Without box noise a detection is its ground-truth box.
    frame = first[10]
    gt = {tuple(b) for b in sequence.boxes[10].tolist()}
    assert all(tuple(b) in gt for b in frame.box_xywh[~frame.is_false_positive].tolist())


def test_bad_tracker_requests():
    with pytest.raises(ValueError, match="unknown tracker 'deepsort'"):
        make_tracker("deepsort", 30.0)
    with pytest.raises(ValueError, match=r"miss_rate must be in \[0, 1\), got 1.0"):
        NoisyDetectorConfig(miss_rate=1.0)


def test_botsort_needs_frames(make_sequence):
    sequence = make_sequence(length=3)
    with pytest.raises(ValueError, match="needs frames"):
        run_tracker("botsort", sequence, {})
    assert len(run_tracker("sort", sequence, {}).frame) == 0  # no detections, no tracks


def test_tuning_picks_the_best_thresholds_and_run_peers_uses_them(tmp_path, tiny_split):
    root, sequence = tiny_split
    detector = NoisyGroundTruthDetector(NoisyDetectorConfig(miss_rate=0.1), seed=0)
    # A grid with one useless value: nothing is confirmed at an activation score above 1.
    grid = {"bytetrack": {"track_activation_threshold": (0.5, 1.01)}}
    tuned = tune_peers([sequence], root, ["bytetrack"], detector, grid)
    best, rows = tuned["bytetrack"]
    assert [r["track_activation_threshold"] for r in rows] == [0.5, 1.01]
    assert best == {"track_activation_threshold": 0.5}
    assert rows[0]["mota"] > 50.0 and rows[1]["mota"] <= 0.0
    # The overrides reach the tracker: with the useless threshold nothing is reported.
    dirs = run_peers([sequence], tmp_path / "o", ["bytetrack"], detector, {"bytetrack": {
        "track_activation_threshold": 1.01}})  # fmt: skip
    assert read_mot_file(dirs["bytetrack"] / "lin01.txt", "result").frame.size == 0
    with pytest.raises(ValueError, match="cannot tune trackers"):
        tune_peers([sequence], root, ["deepsort"], detector)
