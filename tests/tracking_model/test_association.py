"""The learned association scores (run time v1.4): features, the rules in the tracker, the fit."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from jitgym.tracking.association_fit import (
    AssociationPairs,
    collect_pairs,
    fit_network,
    fit_weights,
    hand_rule_scores,
    pairing_counts,
)
from jitgym.tracking.data.motchallenge import mot_image_path, write_motchallenge_sequence
from jitgym.tracking.data.sequence import MotSequence
from jitgym.tracking.model.association import (
    UNKNOWN_COLOUR,
    association_scores,
    box_speed,
    match_features,
    moved_boxes,
    revival_features,
    select_features,
)
from jitgym.tracking.model.box_ops import pairwise_iou
from jitgym.tracking.model.config import (
    MATCH_FEATURE_CATALOGUE,
    MATCH_FEATURES,
    REVIVAL_FEATURE_CATALOGUE,
    REVIVAL_FEATURES,
    RuntimeConfig,
    score_weight_count,
)
from jitgym.tracking.model.runtime import JitTrackTracker, blend_boxes

from .synthetic import HEIGHT, WIDTH, render, rgb_uint8
from .test_runtime import OFFSETS, REPORT, assert_ids_after_swapping_seen_boxes, xyxy

F = {name: k for k, name in enumerate(REVIVAL_FEATURE_CATALOGUE)}
FM = {name: k for k, name in enumerate(MATCH_FEATURE_CATALOGUE)}
F14 = {name: k for k, name in enumerate(REVIVAL_FEATURES)}  # run time v1.4's weights
FM14 = {name: k for k, name in enumerate(MATCH_FEATURES)}


def weights(names: dict[str, int] = F14, **named: float) -> tuple[float, ...]:
    w = [0.0] * len(names)
    for name, value in named.items():
        w[names[name]] = value
    return tuple(w)


def test_features_match_hand_geometry() -> None:
    # Image 200 x 100 (aspect 2). Birth: 10 x 20 px at centre (50, 50); lost track: 10 x 40 px
    # at centre (80, 50), lost 4 frames ago. Box size = sqrt(10 * 40) = 20 px (the larger box),
    # centre distance 30 px = 1.5 sizes; the boxes do not overlap; heights 20 / 40.
    born = np.array([[50 / 200, 50 / 100, 10 / 200, 20 / 100]])
    lost = np.array(
        [[80 / 200, 50 / 100, 10 / 200, 40 / 100], [50 / 200, 50 / 100, 10 / 200, 20 / 100]]
    )
    f = revival_features(born, lost, np.array([4, 0]), np.array([[np.nan, 0.2]]), aspect=2.0)
    assert f.shape == (1, 2, len(REVIVAL_FEATURE_CATALOGUE))
    expected = {
        "distance": 1.5,
        "log1p_distance": math.log(2.5),
        "iou": 0.0,
        "colour": UNKNOWN_COLOUR,  # NaN: unknown
        "abs_log_height_ratio": math.log(2.0),
        "age": 4.0,
        "age_x_log1p_distance": 4.0 * math.log(2.5),
        "bias": 1.0,
    }
    for name, value in expected.items():
        assert f[0, 0, F[name]] == pytest.approx(value), name
    # No velocity given: the moved box is the lost box.
    for name in ("distance", "log1p_distance", "iou", "age_x_log1p_distance"):
        moved = {"iou": "predicted_iou"}.get(name, name.replace("distance", "predicted_distance"))
        assert f[0, 0, F[moved]] == pytest.approx(f[0, 0, F[name]]), name
    assert f[0, 0, F["log1p_speed"]] == 0.0
    # The same box lost this frame: distance 0, IoU 1, equal heights, age 0.
    same = f[0, 1]
    assert same[F["distance"]] == 0 and same[F["iou"]] == pytest.approx(1.0)
    assert same[F["abs_log_height_ratio"]] == 0 and same[F["age"]] == 0
    assert same[F["colour"]] == pytest.approx(0.2)
    w = weights(F, distance=-2.0, bias=1.0)
    np.testing.assert_allclose(association_scores(f, w), [[1.0 - 3.0, 1.0]])
    with pytest.raises(ValueError, match="ages must have shape"):
        revival_features(born, lost, np.array([1]), None, 1.0)


def test_revive_weights_are_checked() -> None:
    ok = RuntimeConfig(revive_frames=30, revive_weights=[1] * len(REVIVAL_FEATURES))
    assert ok.revive_weights == (1.0,) * len(REVIVAL_FEATURES)  # stored as a tuple of floats
    with pytest.raises(ValueError, match=r"revive_weights=\(1.0, 2.0\) must be empty or hold 8"):
        RuntimeConfig(revive_frames=30, revive_weights=(1.0, 2.0))
    with pytest.raises(ValueError, match="must be empty or hold 8 finite numbers"):
        RuntimeConfig(revive_frames=30, revive_weights=(math.nan,) * 8)
    with pytest.raises(ValueError, match="must be empty or hold 8 finite numbers"):
        RuntimeConfig(revive_frames=30, revive_weights=0.5)
    with pytest.raises(ValueError, match="revive_weights needs revive_frames > 0"):
        RuntimeConfig(revive_weights=(0.0,) * 8)
    with pytest.raises(ValueError, match="revive_threshold=99 is outside"):
        RuntimeConfig(revive_threshold=99)


def _gap_and_return(tracker: JitTrackTracker) -> tuple[dict, dict]:
    """The scene, two empty frames (every track dies), the scene 12 px to the right."""
    first = {t.id: t.box_xywh_px for t in tracker.update(rgb_uint8(render(OFFSETS[0])[0]))}
    empty = np.full((HEIGHT, WIDTH, 3), 128, dtype=np.uint8)
    for _ in range(2):
        tracker.update(empty)
    assert tracker.num_live_tracks == 0
    moved = rgb_uint8(render((OFFSETS[0][0] + 12, OFFSETS[0][1]))[0])
    return first, {t.id: t.box_xywh_px for t in tracker.update(moved)}


@pytest.mark.parametrize("bias", [3.0, 0.2], ids=["wide-gate", "narrow-gate"])
def test_learned_score_revives_within_its_gate(trained_tiny, bias) -> None:
    """Score = bias − 2 · distance: each person came back 12 px on, under one box size from
    where they were, so bias 3 revives all three (each its own id: the Hungarian takes the
    nearest) and bias 0.2 (distance < 0.1) none."""
    runtime = dataclasses.replace(REPORT, revive_weights=weights(distance=-2.0, bias=bias))
    tracker = JitTrackTracker(trained_tiny.model, runtime)
    first, back = _gap_and_return(tracker)
    assert sorted(first) == [1, 2, 3] and len(back) == 3
    if bias == 0.2:
        assert sorted(back) == [4, 5, 6]
    else:
        assert sorted(back) == [1, 2, 3]
        for tid, box in back.items():
            np.testing.assert_allclose(box[0] - first[tid][0], 12.0, atol=3.0)


def test_revival_log_records_every_pair(trained_tiny) -> None:
    tracker = JitTrackTracker(trained_tiny.model, dataclasses.replace(REPORT, revive_distance=3.0))
    tracker.revival_log = []
    _gap_and_return(tracker)
    (entry,) = tracker.revival_log  # births met remembered tracks in one frame only
    assert entry["frame"] == 4 and sorted(entry["lost_ids"]) == [1, 2, 3]
    assert entry["features"].shape == (3, 3, len(REVIVAL_FEATURE_CATALOGUE))
    assert entry["born"].shape == (3, 4)
    ages = entry["features"][..., F["age"]]
    assert np.all(ages == ages[0, 0]) and ages[0, 0] >= 1  # all lost in the same frame


def _write_gap_sequence(root, name: str = "gap-000") -> None:
    """A MOTChallenge sequence of the tiny scene: 2 frames, 2 empty, 2 frames 12 px on."""
    offsets = [OFFSETS[0], OFFSETS[0], None, None] + [(OFFSETS[0][0] + 12, OFFSETS[0][1])] * 2
    frame, ids, boxes = [], [], []
    seq_dir = root / name
    for t, off in enumerate(offsets, start=1):
        if off is None:
            rgb = np.full((HEIGHT, WIDTH, 3), 128, dtype=np.uint8)
        else:
            image, gt, gid = render(off)
            rgb = rgb_uint8(image)
            frame += [t] * len(gid)
            ids += gid.tolist()
            boxes += gt.tolist()
        path = mot_image_path(seq_dir, t)
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 100])
    seq = MotSequence.from_flat(
        name=name,
        frame_rate=10.0,
        length=len(offsets),
        width=WIDTH,
        height=HEIGHT,
        image_paths=(),
        frame=np.array(frame),
        track_id=np.array(ids),
        box_xywh=np.array(boxes, dtype=np.float32),
        visibility=np.ones(len(frame)),
        category=np.ones(len(frame), dtype=np.int64),
    )
    write_motchallenge_sequence(seq, seq_dir)


def test_collected_pairs_are_labelled_by_ground_truth_and_fit(trained_tiny, tmp_path) -> None:
    _write_gap_sequence(tmp_path)
    runtime = dataclasses.replace(REPORT, revive_distance=3.0)
    tracker = JitTrackTracker(trained_tiny.model, runtime)
    collected = collect_pairs(tracker, tmp_path / "gap-000")
    assert tracker.revival_log is None and tracker.match_log is None  # restored
    # Revival: one frame (5) with 3 births × 3 lost tracks; each person pairs with itself once.
    pairs = collected["revival"]
    assert len(pairs) == 9 and pairs.known.all()
    assert int(pairs.same.sum()) == 3
    same_rows, other_rows = pairs.features[pairs.same], pairs.features[~pairs.same]
    assert same_rows[:, F["distance"]].max() < other_rows[:, F["distance"]].min()
    w = fit_weights(pairs)
    scores = pairs.features @ w
    assert scores[pairs.same].min() > scores[~pairs.same].max()
    assert pairing_counts(pairs, scores, 0.0) == {"correct": 3, "wrong": 0, "unknown": 0}
    assert pairing_counts(pairs, hand_rule_scores("revival", pairs, runtime), 0.0) == {
        "correct": 3,
        "wrong": 0,
        "unknown": 0,
    }
    # Matching: frames 2 and 6 match 3 tracks to 3 detections of the same people.
    match = collected["match"]
    assert sorted(set(match.group.tolist())) == [0, 1] and len(match) == 18
    assert match.known.all() and int(match.same.sum()) == 6
    hand = pairing_counts(match, hand_rule_scores("match", match, runtime), 0.0)
    assert hand == {"correct": 6, "wrong": 0, "unknown": 0}
    with pytest.raises(ValueError, match="needs both same-person and different-person pairs"):
        fit_weights(dataclasses.replace(pairs, same=np.zeros(9, bool)))


def test_match_features_match_hand_geometry() -> None:
    # Aspect 1. Track: predicted box (0.5, 0.5, 0.1, 0.2), last box 0.1 to the left; the
    # detection sits on the predicted box with height 0.1 (half) and score 0.8.
    predicted = np.array([[0.5, 0.5, 0.1, 0.2]])
    seen = np.array([[0.4, 0.5, 0.1, 0.2]])
    det = np.array([[0.5, 0.5, 0.1, 0.1]])
    f = match_features(predicted, seen, det, np.array([0.8]), None, aspect=1.0)[0, 0]
    size = math.sqrt(0.1 * 0.2)  # of the larger box
    assert f[FM["iou_predicted"]] == pytest.approx(0.5)  # the detection is half the box
    assert f[FM["iou_seen"]] == pytest.approx(0.0)  # 0.1 apart, 0.1 wide: touching
    assert f[FM["log1p_distance_predicted"]] == pytest.approx(0.0)
    assert f[FM["log1p_distance_seen"]] == pytest.approx(math.log1p(0.1 / size))
    assert f[FM["abs_log_height_ratio"]] == pytest.approx(math.log(2.0))
    assert f[FM["colour"]] == UNKNOWN_COLOUR and f[FM["score"]] == pytest.approx(0.8)
    assert f[FM["bias"]] == 1.0
    with pytest.raises(ValueError, match="seen and moved must match predicted"):
        match_features(predicted, seen[:0], det, np.array([0.8]), None, 1.0)


@pytest.mark.parametrize("on", ["predicted", "seen"])
def test_learned_matching_follows_its_weights(trained_tiny, on) -> None:
    """Swapping two tracks' remembered boxes swaps their ids only when the learned score reads
    the remembered box (as ``seen_weight`` 1 does for the IoU blend)."""
    w = weights(FM14, **{f"iou_{on}": 8.0, "bias": -2.0})
    tracker = JitTrackTracker(
        trained_tiny.model, dataclasses.replace(REPORT, seen_weight=0.0, match_weights=w)
    )
    assert_ids_after_swapping_seen_boxes(tracker, swapped=on == "seen")
    with pytest.raises(ValueError, match="match_weights needs report_detections=True"):
        RuntimeConfig(match_weights=w)


def test_pairing_counts_match_one_to_one_by_hand() -> None:
    # Group 0: births 0, 1 x lost 0, 1. Scores prefer (0, 1) and (1, 0) jointly (4 + 3 > 5 + 1).
    # (0, 1) is the same person, (1, 0) is not; group 1: one pair with an unmatched side.
    pairs = AssociationPairs(
        features=np.zeros((5, len(REVIVAL_FEATURES))),
        same=np.array([False, True, False, False, False]),
        known=np.array([True, True, True, True, False]),
        group=np.array([0, 0, 0, 0, 1]),
        a=np.array([0, 0, 1, 1, 0]),
        b=np.array([0, 1, 0, 1, 0]),
    )
    scores = np.array([5.0, 4.0, 3.0, 1.0, 2.0])
    assert pairing_counts(pairs, scores, 0.0) == {"correct": 1, "wrong": 1, "unknown": 1}
    # Threshold 3.5: only (0, 0) and (0, 1) pass; (0, 0) wins (5 > 4) and is wrong.
    assert pairing_counts(pairs, scores, 3.5) == {"correct": 0, "wrong": 1, "unknown": 0}
    both = AssociationPairs.concatenate([pairs, pairs], len(REVIVAL_FEATURES))
    assert len(both) == 10 and sorted(set(both.group.tolist())) == [0, 1, 2, 3]
    assert pairing_counts(both, np.r_[scores, scores], 0.0) == {
        "correct": 2,
        "wrong": 2,
        "unknown": 2,
    }


def test_moved_features_match_hand_geometry() -> None:
    # Image 200 x 100 (aspect 2). Lost track: 10 x 20 px at (80, 50), moving 5 px right per
    # frame, last seen 4 frames ago: it should now be at (100, 50), where the birth is.
    lost = np.array([[80 / 200, 50 / 100, 10 / 200, 20 / 100]])
    velocity = np.array([[5 / 200, 0.0]])
    predicted = moved_boxes(lost, velocity, np.array([4]))
    np.testing.assert_allclose(predicted, [[100 / 200, 0.5, 10 / 200, 0.2]])
    speed = box_speed(velocity, lost, aspect=2.0)
    np.testing.assert_allclose(speed, [5 / math.sqrt(10 * 20)])  # px per frame / box size
    born = np.array([[100 / 200, 50 / 100, 10 / 200, 20 / 100]])
    f = revival_features(born, lost, np.array([3]), None, 2.0, predicted=predicted, speed=speed)
    size = math.sqrt(10 * 20)
    assert f[0, 0, F["distance"]] == pytest.approx(20 / size)
    assert f[0, 0, F["predicted_distance"]] == pytest.approx(0.0, abs=1e-12)
    assert f[0, 0, F["predicted_iou"]] == pytest.approx(1.0)
    assert f[0, 0, F["iou"]] == 0.0
    assert f[0, 0, F["log1p_speed"]] == pytest.approx(math.log1p(5 / size))
    with pytest.raises(ValueError, match="predicted must have shape"):
        revival_features(born, lost, np.array([3]), None, 2.0, predicted=predicted[:0])
    # Matching: the detection sits on the moved last box, 20 px from where it was seen.
    m = match_features(lost, lost, born, np.array([0.9]), None, 2.0, moved=predicted)[0, 0]
    assert m[FM["iou_moved"]] == pytest.approx(1.0) and m[FM["iou_seen"]] == 0.0
    assert m[FM["log1p_distance_moved"]] == pytest.approx(0.0, abs=1e-12)
    assert m[FM["log1p_distance_seen"]] == pytest.approx(math.log1p(20 / size))


def test_select_features_takes_named_columns() -> None:
    f = np.arange(2 * len(REVIVAL_FEATURE_CATALOGUE), dtype=float).reshape(2, -1)
    out = select_features(f, ("iou", "bias"), REVIVAL_FEATURE_CATALOGUE)
    np.testing.assert_array_equal(out, f[:, [F["iou"], F["bias"]]])
    with pytest.raises(ValueError, match="cannot give"):
        select_features(f, ("iou", "nope"), REVIVAL_FEATURE_CATALOGUE)
    with pytest.raises(ValueError, match="cannot give"):
        select_features(f[:, :3], ("iou",), REVIVAL_FEATURE_CATALOGUE)


def test_feature_names_are_checked() -> None:
    rc = RuntimeConfig()
    assert rc.revive_feature_names == REVIVAL_FEATURES  # run time v1.4 by default
    assert rc.match_feature_names == MATCH_FEATURES
    names = ["predicted_distance", "colour", "bias"]
    ok = RuntimeConfig(revive_frames=30, revive_feature_names=names, revive_weights=[1, 2, 3])
    assert ok.revive_feature_names == tuple(names)
    with pytest.raises(ValueError, match=r"revive_weights=\(1.0, 2.0\) must be empty or hold 3"):
        RuntimeConfig(revive_frames=30, revive_feature_names=names, revive_weights=(1.0, 2.0))
    for bad in (["colour", "nope", "bias"], ["colour", "bias", "colour"], ["bias", "colour"]):
        with pytest.raises(ValueError, match="must be distinct names of .* the last one 'bias'"):
            RuntimeConfig(revive_feature_names=bad)
    with pytest.raises(ValueError, match="match_feature_names="):
        RuntimeConfig(match_feature_names="iou_moved,bias")
    with pytest.raises(ValueError, match="velocity_gain=1.5 is outside"):
        RuntimeConfig(velocity_gain=1.5)


def _tracker_with_velocity(model, gain: float, **changes) -> JitTrackTracker:
    return JitTrackTracker(model, dataclasses.replace(REPORT, velocity_gain=gain, **changes))


def test_velocity_follows_the_motion(trained_tiny) -> None:
    """The scene moves (2, 1) px per frame: after 5 updates with gain 0.5 every track's
    velocity is (2, 1) × (1 − 0.5⁵) px per frame; with gain 0 it stays 0."""
    for gain, expected in ((0.5, 1 - 0.5**5), (0.0, 0.0)):
        tracker = _tracker_with_velocity(trained_tiny.model, gain)
        for offset in OFFSETS:
            tracker.update(rgb_uint8(render(offset)[0]))
        assert sorted(tracker._live.ids) == [1, 2, 3]
        px = tracker._live.velocity * [WIDTH, HEIGHT]
        # Each track's velocity carries its detections' sub-pixel box noise; their mean less.
        np.testing.assert_allclose(px, [[2 * expected, expected]] * 3, atol=0.75)
        np.testing.assert_allclose(px.mean(0), [2 * expected, expected], atol=0.25)


@pytest.mark.parametrize("gain", [0.5, 0.0], ids=["moving", "at-rest"])
def test_revival_reads_the_moved_box(trained_tiny, gain) -> None:
    """People walk (2, 1) px per frame, vanish for 2 frames and come back where they walked
    to. A narrow gate on the distance to the moved box (< 0.2 box sizes) revives them all when
    tracks keep a velocity, none when they do not (6.7 px ≈ 0.5 box sizes from the last box)."""
    names = ("predicted_distance", "bias")
    tracker = _tracker_with_velocity(
        trained_tiny.model, gain, revive_feature_names=names, revive_weights=(-2.0, 0.4)
    )
    for offset in OFFSETS[:4]:
        tracker.update(rgb_uint8(render(offset)[0]))
    empty = np.full((HEIGHT, WIDTH, 3), 128, dtype=np.uint8)
    for _ in range(2):
        tracker.update(empty)
    assert tracker.num_live_tracks == 0
    t = 6  # the frame the walk has reached
    back = tracker.update(rgb_uint8(render((2 * t - 5, t - 2))[0]))
    assert len(back) == 3
    assert sorted(tr.id for tr in back) == ([1, 2, 3] if gain else [4, 5, 6])


def _people_scores(tracker: JitTrackTracker, rgb: np.ndarray) -> np.ndarray:
    """The three best detection scores of the track-free decoder pass on ``rgb``."""
    import torch

    model = tracker.model
    with torch.inference_mode():
        det = model.decode_frame(model.encode(tracker._preprocess(rgb)), 0, None)
    return np.sort(det.logits[-1].sigmoid().numpy().ravel())[-3:]


@pytest.mark.parametrize(
    ("low_score", "low_threshold", "revived"),
    [(0.05, 0.0, True), (1.0, 0.0, False), (0.05, 40.0, False)],
    ids=["weak-revival", "off", "above-threshold"],
)
def test_weak_detections_only_revive_lost_ids(
    trained_tiny, low_score, low_threshold, revived
) -> None:
    """The people vanish for two frames (every track dies) and come back 12 px on, their
    detections now below the birth score. With ``revive_low_score`` they take their ids back
    (score = 3 − 2 · distance > 0); off, or with a threshold no pair reaches, nothing is born
    and no new id is spent."""
    runtime = dataclasses.replace(
        REPORT,
        revive_weights=weights(distance=-2.0, bias=3.0),
        revive_low_score=low_score,
        revive_low_threshold=low_threshold,
    )
    tracker = JitTrackTracker(trained_tiny.model, runtime)
    first = {t.id: t.box_xywh_px for t in tracker.update(rgb_uint8(render(OFFSETS[0])[0]))}
    assert sorted(first) == [1, 2, 3]
    empty = np.full((HEIGHT, WIDTH, 3), 128, dtype=np.uint8)
    for _ in range(2):
        tracker.update(empty)
    assert tracker.num_live_tracks == 0
    moved = rgb_uint8(render((OFFSETS[0][0] + 12, OFFSETS[0][1]))[0])
    scores = _people_scores(tracker, moved)
    assert scores.min() >= 0.05 and scores.max() < 1.0
    # Every returning person is now a weak detection: no birth can happen.
    tracker.runtime = dataclasses.replace(runtime, birth_score=(1.0 + scores.max()) / 2)
    back = {t.id: t.box_xywh_px for t in tracker.update(moved)}
    if revived:
        assert sorted(back) == [1, 2, 3]
        for tid, box in back.items():
            np.testing.assert_allclose(box[0] - first[tid][0], 12.0, atol=3.0)
        assert tracker.num_live_tracks == 3 and not tracker._lost_ids
    else:
        assert back == {} and tracker.num_live_tracks == 0
        assert sorted(tracker._lost_ids) == [1, 2, 3]  # still remembered
    assert tracker._next_id == 4  # no new id either way


def test_revive_low_score_is_checked() -> None:
    with pytest.raises(ValueError, match=r"revive_low_score=1.5 is outside"):
        RuntimeConfig(revive_low_score=1.5)
    with pytest.raises(ValueError, match="revive_low_score=0.3 needs report_detections=True"):
        RuntimeConfig(revive_low_score=0.3, revive_frames=30)
    with pytest.raises(ValueError, match="revive_low_threshold=-60 is outside"):
        RuntimeConfig(revive_low_threshold=-60)


@pytest.mark.parametrize(
    ("coast_score", "coast_report"),
    [(1.0, False), (0.01, False), (0.01, True)],
    ids=["off", "coast-unreported", "coast-reported"],
)
def test_unmatched_tracks_coast_on_their_own_score(trained_tiny, coast_score, coast_report) -> None:
    """Three tracked people stay in view while every detection is put below the match
    scores (no track is matched). Off, each track dies at its first miss; coasting, the
    tracks live on their own scores for ``coast_frames`` = 2 misses (reported on their own
    boxes, on the people, when ``coast_report``), die at the third, and until then are
    matched again under their ids when the detections count again."""
    runtime = dataclasses.replace(
        REPORT,
        miss_tolerance=1,
        coast_score=coast_score,
        coast_frames=2,
        coast_report=coast_report,
    )
    tracker = JitTrackTracker(trained_tiny.model, runtime)
    frames = [render(offset) for offset in OFFSETS]
    for image, _, _ in frames[:3]:
        tracks = tracker.update(rgb_uint8(image))
    assert sorted(t.id for t in tracks) == [1, 2, 3]
    blind = dataclasses.replace(runtime, birth_score=0.999999, confirm_score=0.999999)
    for k in (3, 4):
        image, gt, _ = frames[k]
        tracker.runtime = blind
        tracks = tracker.update(rgb_uint8(image))
        if coast_score == 1.0:
            assert tracker.num_live_tracks == 0 and tracks == []
            break
        assert tracker.num_live_tracks == 3
        if not coast_report:
            assert tracks == []
            continue
        assert sorted(t.id for t in tracks) == [1, 2, 3]
        # Each reported box lies on one of the people (IoU with its ground truth ≥ 0.5).
        iou, _ = pairwise_iou(xyxy(np.stack([t.box_xywh_px for t in tracks])), xyxy(gt))
        assert (iou.max(dim=1).values >= 0.5).all(), iou
    if coast_score < 1.0:
        tracker.runtime = runtime  # the detections count again: the same ids come back
        assert sorted(t.id for t in tracker.update(rgb_uint8(frames[5][0]))) == [1, 2, 3]
        assert tracker._next_id == 4
        tracker.runtime = blind
        for _ in range(3):
            tracker.update(rgb_uint8(frames[5][0]))
        assert tracker.num_live_tracks == 0  # the third miss in a row ends a coast


def test_coast_options_are_checked() -> None:
    with pytest.raises(ValueError, match="coast_score=0.5 needs report_detections=True"):
        RuntimeConfig(coast_score=0.5)
    with pytest.raises(ValueError, match="coast_frames"):
        RuntimeConfig(coast_frames=-1)
    with pytest.raises(ValueError, match="coast_report=1 must be a bool"):
        RuntimeConfig(coast_report=1)


def test_blend_boxes_against_hand_values() -> None:
    a = np.array([0.2, 0.2, 0.1, 0.4])
    b = np.array([0.4, 0.6, 0.4, 0.1])
    # Centres halfway; sizes the geometric means sqrt(0.1 * 0.4) = 0.2.
    np.testing.assert_allclose(blend_boxes(a, b, 0.5), [0.3, 0.4, 0.2, 0.2])
    np.testing.assert_allclose(blend_boxes(a, b, 0.0), a)
    np.testing.assert_allclose(blend_boxes(a, b, 1.0), b)
    np.testing.assert_allclose(
        blend_boxes(a, b, 0.25)[2:], [0.1**0.75 * 0.4**0.25, 0.4**0.75 * 0.1**0.25]
    )


def _reported(tracker: JitTrackTracker, scale: float = 1.0) -> list[dict[int, np.ndarray]]:
    """Per frame of the walk (people growing by ``scale`` per frame about their top-left
    corner: sizes change), id → reported cxcywh box in pixels."""
    out = []
    for t, offset in enumerate(OFFSETS):
        image = rgb_uint8(render(offset)[0])
        if scale != 1.0:
            size = (round(WIDTH * scale**t), round(HEIGHT * scale**t))
            image = cv2.resize(image, size, interpolation=cv2.INTER_NEAREST)[:HEIGHT, :WIDTH]
        out.append({
            tr.id: np.r_[tr.box_xywh_px[:2] + tr.box_xywh_px[2:] / 2, tr.box_xywh_px[2:]]
            for tr in tracker.update(image)
        })  # fmt: skip
    return out


def test_reported_sizes_are_each_ids_running_log_mean(trained_tiny) -> None:
    """With ``report_size_momentum`` m the reported sizes of each id are the running mean
    ``m · old + (1 − m) · new`` of the log sizes reported without it, the centres and ids
    unchanged (only what is reported changes)."""
    raw = _reported(JitTrackTracker(trained_tiny.model, REPORT), scale=1.04)
    m = 0.6
    smooth_rt = dataclasses.replace(REPORT, report_size_momentum=m)
    smooth = _reported(JitTrackTracker(trained_tiny.model, smooth_rt), scale=1.04)
    running: dict[int, np.ndarray] = {}
    changed = 0.0
    for before, after in zip(raw, smooth, strict=True):
        assert sorted(before) == sorted(after) and len(before) >= 2
        for tid, box in before.items():
            log_wh = np.log(box[2:])
            running[tid] = log_wh if tid not in running else m * running[tid] + (1 - m) * log_wh
            np.testing.assert_allclose(after[tid][:2], box[:2], atol=1e-3)
            np.testing.assert_allclose(after[tid][2:], np.exp(running[tid]), rtol=1e-4)
            changed = max(changed, float(np.abs(after[tid][2:] - box[2:]).max()))
    assert changed > 0.5  # the people grow, so the smoothed sizes lag by pixels


def test_track_blend_moves_reported_boxes_not_ids(trained_tiny) -> None:
    """``report_track_blend`` 1 reports each matched track on its own predicted box: the ids
    are the same, the boxes differ from the detections' yet stay on the people."""
    raw = _reported(JitTrackTracker(trained_tiny.model, REPORT))
    blend_rt = dataclasses.replace(REPORT, report_track_blend=1.0)
    blended = _reported(JitTrackTracker(trained_tiny.model, blend_rt))
    moved = 0.0
    for t, (before, after) in enumerate(zip(raw, blended, strict=True)):
        assert sorted(before) == sorted(after) == [1, 2, 3]
        for tid in before:
            moved = max(moved, float(np.abs(after[tid] - before[tid]).max()))
            if t:  # from the second frame on a track query predicted the box
                a = np.r_[after[tid][:2] - after[tid][2:] / 2, after[tid][2:]]
                b = np.r_[before[tid][:2] - before[tid][2:] / 2, before[tid][2:]]
                assert pairwise_iou(xyxy(a), xyxy(b))[0].item() > 0.5
    assert moved > 0.05


@pytest.mark.parametrize("gain", [0.0, 1.0], ids=["at-rest", "moving"])
def test_centre_blend_reads_the_last_matched_box_moved_on(trained_tiny, gain) -> None:
    """``report_centre_blend`` 1 reports a matched track at its last matched box's centre
    moved to this frame. People walk (2, 1) px per frame (no camera motion here): at rest
    (no velocity) that is the previous frame's centre, one step behind; with velocity gain 1
    the velocity is the last step, so the centre is the previous one plus a step."""
    base = dataclasses.replace(REPORT, velocity_gain=gain)
    raw = _reported(JitTrackTracker(trained_tiny.model, base))
    blend_rt = dataclasses.replace(base, report_centre_blend=1.0)
    blended = _reported(JitTrackTracker(trained_tiny.model, blend_rt))
    for t in range(2, len(OFFSETS)):
        assert sorted(raw[t]) == sorted(blended[t]) == [1, 2, 3]
        for tid in raw[t]:
            np.testing.assert_allclose(blended[t][tid][2:], raw[t][tid][2:], atol=1e-3)
            last_step = raw[t - 1][tid][:2] - raw[t - 2][tid][:2]
            expected = raw[t - 1][tid][:2] + gain * last_step
            np.testing.assert_allclose(blended[t][tid][:2], expected, atol=1e-2)
            assert np.abs(raw[t][tid][:2] - expected).max() > 0.3 or gain  # at rest it lags


def _network_weights(f: int, hidden: int, rng: np.random.Generator) -> np.ndarray:
    mean, scale = rng.normal(size=f), rng.uniform(0.5, 2.0, size=f)
    w1, b1 = rng.normal(size=(hidden, f)), rng.normal(size=hidden)
    w2, b2 = rng.normal(size=hidden), rng.normal()
    return np.concatenate((mean, scale, w1.ravel(), b1, w2, [b2]))


def test_network_score_matches_a_hand_forward_pass() -> None:
    """s = w₂ · tanh(W₁ (f − μ) / σ + b₁) + b₂, the weights flat as μ, σ, W₁, b₁, w₂, b₂."""
    rng = np.random.default_rng(0)
    f, hidden = 5, 3
    flat = _network_weights(f, hidden, rng)
    mean, scale = flat[:f], flat[f : 2 * f]
    w1 = flat[2 * f : 2 * f + hidden * f].reshape(hidden, f)
    b1 = flat[2 * f + hidden * f : 2 * f + hidden * f + hidden]
    w2, b2 = flat[-hidden - 1 : -1], flat[-1]
    features = rng.normal(size=(4, 2, f))
    want = np.zeros((4, 2))
    for i in range(4):
        for j in range(2):
            z = (features[i, j] - mean) / scale
            want[i, j] = sum(w2[h] * math.tanh(w1[h] @ z + b1[h]) for h in range(hidden)) + b2
    np.testing.assert_allclose(association_scores(features, flat, hidden), want, atol=1e-12)
    assert len(flat) == score_weight_count(f, hidden) == 2 * f + hidden * f + 2 * hidden + 1
    np.testing.assert_allclose(association_scores(features, flat[:f], 0), features @ flat[:f])
    with pytest.raises(ValueError, match="must hold 32 values for 5 features and 3 hidden"):
        association_scores(features, flat[:-1], hidden)


def test_revive_hidden_is_checked() -> None:
    n = len(REVIVAL_FEATURES)
    count = score_weight_count(n, 2)
    ok = RuntimeConfig(revive_frames=30, revive_hidden=2, revive_weights=[0.5] * count)
    assert ok.revive_weights == (0.5,) * count
    with pytest.raises(ValueError, match=f"must be empty or hold {count} finite numbers, a 2-unit"):
        RuntimeConfig(revive_frames=30, revive_hidden=2, revive_weights=(1.0,) * n)
    with pytest.raises(ValueError, match=r"revive_hidden=-1 is outside the accepted range \[0, 40"):
        RuntimeConfig(revive_hidden=-1)
    zero_scale = [0.5] * count
    zero_scale[n] = 0.0
    with pytest.raises(ValueError, match=f"input scales of a network score \\(values {n}–"):
        RuntimeConfig(revive_frames=30, revive_hidden=2, revive_weights=zero_scale)
    with pytest.raises(ValueError, match="revive_hidden=1.5 must be an int"):
        RuntimeConfig(revive_hidden=1.5)


def _xor_pairs(n: int = 400) -> AssociationPairs:
    """Same person where two features agree in sign: no logistic score separates them."""
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=n), rng.normal(size=n)
    features = np.stack((a, b, np.ones(n)), axis=1)
    ints = np.arange(n)
    return AssociationPairs(features, (a * b) > 0, np.ones(n, bool), ints, ints * 0, ints * 0)


def test_network_fit_learns_what_a_logistic_score_cannot() -> None:
    pairs = _xor_pairs()
    logistic = pairs.features @ fit_weights(pairs)
    flat = fit_network(pairs, hidden=8, members=2, steps=1500)
    network = association_scores(pairs.features, flat, 16)
    accuracy = {
        name: float(np.mean((s > 0) == pairs.same))
        for name, s in (("logistic", logistic), ("network", network))
    }
    assert accuracy["logistic"] < 0.7 and accuracy["network"] > 0.9, accuracy
    # The constant bias column is fed as 0 (mean = the constant, scale 1).
    assert flat[2] == 1.0 and flat[5] == 1.0
    with pytest.raises(ValueError, match="members must be an int >= 1, got 0"):
        fit_network(pairs, members=0)


def test_network_ensemble_is_the_mean_of_its_members() -> None:
    pairs = _xor_pairs(200)
    both = fit_network(pairs, hidden=4, members=2, steps=200, seed=3)
    first = fit_network(pairs, hidden=4, members=1, steps=200, seed=3)
    second = fit_network(pairs, hidden=4, members=1, steps=200, seed=4)
    mean = 0.5 * (
        association_scores(pairs.features, first, 4) + association_scores(pairs.features, second, 4)
    )
    np.testing.assert_allclose(association_scores(pairs.features, both, 8), mean, atol=1e-10)


def test_network_revival_score_drives_the_tracker(trained_tiny) -> None:
    """A network that outputs bias − 2 · distance through one nearly linear unit revives
    like the logistic score with the same weights (the wide gate of the test above)."""
    n = len(REVIVAL_FEATURES)
    linear = np.array(weights(distance=-2.0, bias=3.0))
    eps = 1e-3  # tanh(eps x) / eps ≈ x
    flat = np.concatenate((np.zeros(n), np.ones(n), eps * linear, [0.0], [1.0 / eps], [0.0]))
    runtime = dataclasses.replace(REPORT, revive_hidden=1, revive_weights=tuple(flat))
    tracker = JitTrackTracker(trained_tiny.model, runtime)
    first, back = _gap_and_return(tracker)
    assert sorted(first) == [1, 2, 3] and sorted(back) == [1, 2, 3]
    runtime = dataclasses.replace(runtime, revive_threshold=3.5)  # above the bias: none
    first, back = _gap_and_return(JitTrackTracker(trained_tiny.model, runtime))
    assert sorted(back) == [4, 5, 6]


def test_fit_association_writes_a_network_revival_score(trained_tiny, tmp_path) -> None:
    """`fit-association --revive-hidden 4 --revive-members 2` on the gap sequence: the written
    run time holds an 8-unit network that takes each person's id back after the gap."""
    from jitgym.tracking.association_fit import fit_association
    from jitgym.tracking.model.checkpoint import load_checkpoint, save_checkpoint

    _write_gap_sequence(tmp_path / "val")
    model = trained_tiny.model
    saved = model.config
    model.config = saved.replace(runtime=dataclasses.replace(REPORT, revive_distance=3.0))
    try:
        ckpt = save_checkpoint(tmp_path / "tiny.pt", model)
    finally:
        model.config = saved
    summary = fit_association(
        [ckpt], tmp_path / "val", tmp_path / "fit", kinds=("revival",), revive_hidden=4,
        revive_members=2,
    )  # fmt: skip
    info = summary["kinds"]["revival"]
    assert info["model"] == "network 2 x 4 tanh" and info["hidden"] == 8
    assert info["per_checkpoint"][0]["fitted"] == {"correct": 3, "wrong": 0, "unknown": 0}
    fitted = load_checkpoint(tmp_path / "fit" / "tiny.assoc.pt").model
    rt = fitted.config.runtime
    n = len(rt.revive_feature_names)
    assert rt.revive_hidden == 8 and len(rt.revive_weights) == score_weight_count(n, 8)
    first, back = _gap_and_return(JitTrackTracker(fitted, rt))
    assert sorted(first) == [1, 2, 3] and sorted(back) == [1, 2, 3]
