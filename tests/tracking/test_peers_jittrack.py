"""Tracking-by-detection peers on a JitTrack model's own detections (``ModelDetector``)."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
import torch

from jitgym.cli import main
from jitgym.tracking.data.motchallenge import read_mot_file, read_motchallenge_split
from jitgym.tracking.data.synthetic import DatasetSpec, make_dataset
from jitgym.tracking.model.checkpoint import save_checkpoint
from jitgym.tracking.model.config import motr_baseline
from jitgym.tracking.model.model import JitTrackModel
from jitgym.tracking.peers import ModelDetector, model_output_to_detections, nms_xywh, run_peers
from jitgym.types import iou_xywh


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    root = tmp_path_factory.mktemp("jitdata")
    make_dataset(
        DatasetSpec(out=root, split="test", sequences=1, frames=6, seed=9),
        workers=1,
        progress=False,
    )
    return root / "test"


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    model = JitTrackModel(motr_baseline()).eval()
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "random.pt", model)


@pytest.fixture(scope="module")
def detector(checkpoint):
    # An untrained model scores about 0.02: keep every query to get detections. Its boxes are
    # the heatmap's reference boxes, overlapping by IoU 0.3 to 0.7; NMS at 0.3 removes some.
    return ModelDetector(checkpoint, min_score=0.0, nms_iou=0.3, threads=1)


def test_detections_per_frame_in_image_pixels_after_nms(split, detector):
    (sequence,) = read_motchallenge_split(split)
    detections = detector.detect_sequence(sequence)
    assert sorted(detections) == list(sequence.frames)
    queries = detector.model.config.model.num_det_queries
    assert all(0 < len(d.confidence) < queries for d in detections.values())  # NMS removed some
    for found in detections.values():
        n = len(found.confidence)
        assert found.box_xywh.shape == (n, 4) and found.box_xywh.dtype == np.float32
        assert found.confidence.dtype == np.float32
        assert found.is_false_positive.dtype == bool and not found.is_false_positive.any()
        x, y, w, h = found.box_xywh.T
        assert (x >= 0).all() and (y >= 0).all() and (w >= 1).all() and (h >= 1).all()
        assert (x + w <= sequence.width + 1e-3).all()
        assert (y + h <= sequence.height + 1e-3).all()
        assert ((found.confidence >= detector.min_score) & (found.confidence <= 1)).all()
        assert (np.diff(found.confidence) <= 0).all()  # best first
        boxes = found.box_xywh.astype(np.float64)
        iou = iou_xywh(boxes, boxes)
        np.fill_diagonal(iou, 0.0)
        assert (iou <= detector.nms_iou + 1e-6).all()


def test_boxes_follow_the_sequence_image_size(split, detector, tmp_path):
    # The same frames at twice the size (nearest upscaling, lossless PNG): INTER_AREA brings
    # them back to the exact model input, so the boxes must be the small ones times two.
    (small,) = read_motchallenge_split(split)
    paths = []
    for t in small.frames:
        image = cv2.imread(str(small.image_path(t)), cv2.IMREAD_COLOR)
        path = tmp_path / f"{t:06d}.png"
        cv2.imwrite(str(path), cv2.resize(image, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST))
        paths.append(path)
    big = dataclasses.replace(
        small,
        name="big",
        width=2 * small.width,
        height=2 * small.height,
        image_paths=tuple(paths),
        boxes={t: b * 2 for t, b in small.boxes.items()},
        ignore_regions={t: b * 2 for t, b in small.ignore_regions.items()},
    )
    small_dets = detector.detect_sequence(small)
    big_dets = detector.detect_sequence(big)
    for t in small.frames:
        np.testing.assert_allclose(big_dets[t].confidence, small_dets[t].confidence, atol=1e-6)
        np.testing.assert_allclose(big_dets[t].box_xywh, 2 * small_dets[t].box_xywh, atol=1e-2)


def test_threshold_clip_and_nms_of_query_outputs():
    scores = np.array([0.9, 0.8, 0.05, 0.7, 0.6], np.float32)
    boxes = np.array(
        [
            [0.25, 0.5, 0.2, 0.4],  # kept (best)
            [0.26, 0.5, 0.2, 0.4],  # IoU ~0.9 with the best: suppressed
            [0.75, 0.5, 0.2, 0.4],  # below min_score
            [0.75, 0.5, 0.2, 0.4],  # kept
            [1.0, 0.5, 0.2, 0.4],  # half outside: clipped to x in [90, 100]
        ],
        np.float32,
    )
    found = model_output_to_detections(scores, boxes, 100, 50, min_score=0.1, nms_iou=0.7)
    np.testing.assert_allclose(found.confidence, [0.9, 0.7, 0.6])
    np.testing.assert_allclose(
        found.box_xywh, [[15, 15, 20, 20], [65, 15, 20, 20], [90, 15, 10, 20]], atol=1e-4
    )
    assert len(model_output_to_detections(scores, boxes, 100, 50, 0.95, 0.7).confidence) == 0
    # NMS at IoU 1 keeps everything, best first; at 0 it drops any overlap.
    xywh = np.array([[0, 0, 10, 10], [1, 0, 10, 10], [50, 50, 5, 5]], np.float32)
    assert nms_xywh(xywh, np.array([0.2, 0.9, 0.5]), 1.0).tolist() == [1, 2, 0]
    assert nms_xywh(xywh, np.array([0.2, 0.9, 0.5]), 0.0).tolist() == [1, 2]


def test_bad_arguments(checkpoint, tmp_path, make_sequence, detector):
    for kwargs, message in [
        ({"min_score": 1.5}, r"min_score must be a number in \[0, 1\], got 1.5"),
        ({"min_score": float("nan")}, r"min_score must be a number in \[0, 1\], got nan"),
        ({"nms_iou": -0.1}, r"nms_iou must be a number in \[0, 1\], got -0.1"),
        ({"threads": 0}, r"threads must be an int ≥ 1 or None, got 0"),
    ]:
        with pytest.raises(ValueError, match=message):
            ModelDetector(checkpoint, **kwargs)
    with pytest.raises(ValueError, match="no such file"):
        ModelDetector(tmp_path / "missing.pt", threads=1)
    with pytest.raises(ValueError, match="read without images"):
        detector.detect_sequence(make_sequence(length=2))


def test_shipped_name_resolves():
    from jitgym.tracking.shipped import shipped_checkpoint

    try:
        expected = shipped_checkpoint("motr-baseline")
    except FileNotFoundError:
        pytest.skip("no shipped motr-baseline checkpoint")
    assert ModelDetector("motr-baseline", threads=1).checkpoint == expected


def test_run_peers_on_model_detections(split, detector, tmp_path):
    sequences = read_motchallenge_split(split)
    result_dirs = run_peers(sequences, tmp_path, ["bytetrack"], detector)
    name = sequences[0].name
    assert (result_dirs["bytetrack"] / f"{name}.txt").is_file()
    rows = read_mot_file(tmp_path / "detections" / f"{name}.txt", "det")
    assert len(rows) > 0 and rows.frame.max() <= sequences[0].length


def test_cli_peers_with_model_detector(split, checkpoint, tmp_path, capsys):
    common = ["track", "peers", "--seq-root", str(split), "--trackers", "bytetrack"]
    argv = [*common, "--out", str(tmp_path / "out"), "--detector", "model", "--threads", "1"]
    assert main([*argv, "--checkpoint", str(checkpoint), "--min-score", "0.0"]) == 0
    (sequence,) = read_motchallenge_split(split)
    assert (tmp_path / "out" / "bytetrack" / f"{sequence.name}.txt").is_file()
    assert (tmp_path / "out" / "detections" / f"{sequence.name}.txt").is_file()
    capsys.readouterr()
    assert main(argv) == 2
    assert "--detector model needs --checkpoint" in capsys.readouterr().err
    assert main([*argv, "--checkpoint", str(checkpoint), "--min-score", "2"]) == 2
    assert "min_score must be a number in [0, 1], got 2.0" in capsys.readouterr().err
    assert main([*common, "--out", str(tmp_path / "o2"), "--checkpoint", str(checkpoint)]) == 2
    assert "only used with --detector model" in capsys.readouterr().err
    assert main([*common, "--out", str(tmp_path / "o3"), "--detector", "noisy-gt"]) == 0
    assert (tmp_path / "o3" / "bytetrack" / f"{sequence.name}.txt").is_file()
