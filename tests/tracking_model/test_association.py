"""The revival network: features, the rule in the tracker, the fit."""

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
    pairing_counts,
)
from jitgym.tracking.data.motchallenge import mot_image_path, write_motchallenge_sequence
from jitgym.tracking.data.sequence import MotSequence
from jitgym.tracking.model.association import (
    UNKNOWN_COLOUR,
    association_scores,
    box_speed,
    moved_boxes,
    revival_features,
    select_features,
)
from jitgym.tracking.model.config import (
    REVIVAL_FEATURE_CATALOGUE,
    REVIVAL_FEATURES,
    DetectionRuleConfig,
    score_weight_count,
)
from jitgym.tracking.model.runtime import JitTrackTracker

from .synthetic import HEIGHT, WIDTH, gate_network, render, rgb_uint8
from .test_runtime import OFFSETS, REPORT

F = {name: k for k, name in enumerate(REVIVAL_FEATURE_CATALOGUE)}
F14 = {name: k for k, name in enumerate(REVIVAL_FEATURES)}  # the default feature set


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
    linear = np.array(weights(F, distance=-2.0, bias=1.0))
    eps = 1e-4  # one nearly linear unit: tanh(eps x) / eps ≈ x
    n = len(F)
    w = np.concatenate((np.zeros(n), np.ones(n), eps * linear, [0.0], [1.0 / eps], [0.0]))
    np.testing.assert_allclose(association_scores(f, w, 1), [[1.0 - 3.0, 1.0]], rtol=1e-6)
    with pytest.raises(ValueError, match="ages must have shape"):
        revival_features(born, lost, np.array([1]), None, 1.0)


def _gap_and_return(tracker: JitTrackTracker) -> tuple[dict, dict]:
    """The scene, two empty frames (every track dies), the scene 12 px to the right."""
    first = {t.id: t.box_xywh_px for t in tracker.update(rgb_uint8(render(OFFSETS[0])[0]))}
    empty = np.full((HEIGHT, WIDTH, 3), 128, dtype=np.uint8)
    for _ in range(2):
        tracker.update(empty)
    assert tracker.num_live_tracks == 0
    moved = rgb_uint8(render((OFFSETS[0][0] + 12, OFFSETS[0][1]))[0])
    return first, {t.id: t.box_xywh_px for t in tracker.update(moved)}


def revival_pairs(tracker: JitTrackTracker) -> list:
    """Observe ``tracker``'s revival pairs into the returned list."""
    seen: list = []
    tracker.observer = lambda event: seen.append(event) if event.revival is not None else None
    return seen


def test_observer_records_every_revival_pair(trained_tiny) -> None:
    tracker = JitTrackTracker(trained_tiny.model, REPORT)  # a memory, no network: no revival
    events = revival_pairs(tracker)
    first, back = _gap_and_return(tracker)
    assert sorted(back) == [4, 5, 6]
    (event,) = events  # births met remembered tracks in one frame only
    entry = event.revival
    assert event.frame == 4 and sorted(entry.lost_ids) == [1, 2, 3]
    assert entry.features.shape == (3, 3, len(REVIVAL_FEATURE_CATALOGUE))
    assert entry.born.shape == (3, 4)
    ages = entry.features[..., F["age"]]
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
    tracker = JitTrackTracker(trained_tiny.model, REPORT)
    pairs = collect_pairs(tracker, tmp_path / "gap-000")
    assert tracker.observer is None  # restored
    # One frame (5) with 3 births × 3 lost tracks; each person pairs with itself once.
    assert len(pairs) == 9 and pairs.known.all()
    assert int(pairs.same.sum()) == 3
    same_rows, other_rows = pairs.features[pairs.same], pairs.features[~pairs.same]
    assert same_rows[:, F["distance"]].max() < other_rows[:, F["distance"]].min()
    flat = fit_network(pairs, hidden=2, members=1, steps=300)
    scores = association_scores(pairs.features, flat, 2)
    assert scores[pairs.same].min() > scores[~pairs.same].max()
    assert pairing_counts(pairs, scores, 0.0) == {"correct": 3, "wrong": 0, "unknown": 0}
    with pytest.raises(ValueError, match="needs both same-person and different-person pairs"):
        fit_network(dataclasses.replace(pairs, same=np.zeros(9, bool)))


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


def test_select_features_takes_named_columns() -> None:
    f = np.arange(2 * len(REVIVAL_FEATURE_CATALOGUE), dtype=float).reshape(2, -1)
    out = select_features(f, ("iou", "bias"), REVIVAL_FEATURE_CATALOGUE)
    np.testing.assert_array_equal(out, f[:, [F["iou"], F["bias"]]])
    with pytest.raises(ValueError, match="cannot give"):
        select_features(f, ("iou", "nope"), REVIVAL_FEATURE_CATALOGUE)
    with pytest.raises(ValueError, match="cannot give"):
        select_features(f[:, :3], ("iou",), REVIVAL_FEATURE_CATALOGUE)


def test_feature_names_are_checked() -> None:
    assert DetectionRuleConfig().revive_feature_names == REVIVAL_FEATURES
    names = ["predicted_distance", "colour", "bias"]
    count = score_weight_count(3, 1)
    ok = DetectionRuleConfig(revive_frames=30, revive_feature_names=names, revive_hidden=1,
                             revive_weights=[1] * count)  # fmt: skip
    assert ok.revive_feature_names == tuple(names)
    bad = rf"revive_weights=\(1.0, 2.0\) must be empty or hold {count}"
    with pytest.raises(ValueError, match=bad):
        DetectionRuleConfig(revive_frames=30, revive_feature_names=names, revive_hidden=1,
                            revive_weights=(1.0, 2.0))  # fmt: skip
    for bad in (["colour", "nope", "bias"], ["colour", "bias", "colour"], ["bias", "colour"]):
        with pytest.raises(ValueError, match="must be distinct names of .* the last one 'bias'"):
            DetectionRuleConfig(revive_feature_names=bad)
    with pytest.raises(ValueError, match="velocity_gain=1.5 is outside"):
        DetectionRuleConfig(velocity_gain=1.5)
    with pytest.raises(ValueError, match="revive_weights needs revive_frames > 0"):
        DetectionRuleConfig(revive_hidden=1, revive_weights=(1.0,) * score_weight_count(8, 1))
    with pytest.raises(ValueError, match="revive_threshold=99 is outside"):
        DetectionRuleConfig(revive_threshold=99)


def _tracker_with_velocity(model, gain: float, **changes) -> JitTrackTracker:
    return JitTrackTracker(model, dataclasses.replace(REPORT, velocity_gain=gain, **changes))


def test_velocity_follows_the_motion(trained_tiny) -> None:
    """The scene moves (2, 1) px per frame: after 5 updates with gain 0.5 every track's
    velocity is (2, 1) × (1 − 0.5⁵) px per frame; with gain 0 it stays 0."""
    for gain, expected in ((0.5, 1 - 0.5**5), (0.0, 0.0)):
        tracker = _tracker_with_velocity(trained_tiny.model, gain)
        for offset in OFFSETS:
            tracker.update(rgb_uint8(render(offset)[0]))
        assert sorted(t.id for t in tracker.tracklets) == [1, 2, 3]
        px = np.stack([t.velocity for t in tracker.tracklets]) * [WIDTH, HEIGHT]
        # Each track's velocity carries its detections' sub-pixel box noise; their mean less.
        np.testing.assert_allclose(px, [[2 * expected, expected]] * 3, atol=0.75)
        np.testing.assert_allclose(px.mean(0), [2 * expected, expected], atol=0.25)


@pytest.mark.parametrize("gain", [0.5, 0.0], ids=["moving", "at-rest"])
def test_revival_reads_the_moved_box(trained_tiny, gain) -> None:
    """People walk (2, 1) px per frame, vanish for 2 frames and come back where they walked
    to. A narrow gate on the distance to the moved box (< 0.2 box sizes) revives them all when
    tracks keep a velocity, none when they do not (6.7 px ≈ 0.5 box sizes from the last box)."""
    gate = gate_network("predicted_distance", 0.2, below=True)
    tracker = _tracker_with_velocity(trained_tiny.model, gain, **gate)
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
    with pytest.raises(ValueError, match=r"and 0 \(≥ 1\) hidden units"):
        association_scores(features, flat[:f], 0)
    with pytest.raises(ValueError, match=r"must hold 32 values for 5 features and 3 \(≥"):
        association_scores(features, flat[:-1], hidden)


def test_revive_hidden_is_checked() -> None:
    n = len(REVIVAL_FEATURES)
    count = score_weight_count(n, 2)
    ok = DetectionRuleConfig(revive_frames=30, revive_hidden=2, revive_weights=[0.5] * count)
    assert ok.revive_weights == (0.5,) * count
    with pytest.raises(ValueError, match=f"must be empty or hold {count} finite numbers, a 2-unit"):
        DetectionRuleConfig(revive_frames=30, revive_hidden=2, revive_weights=(1.0,) * n)
    with pytest.raises(ValueError, match=r"revive_hidden=-1 is outside the accepted range \[1, 40"):
        DetectionRuleConfig(revive_hidden=-1)
    zero_scale = [0.5] * count
    zero_scale[n] = 0.0
    with pytest.raises(ValueError, match=f"input scales of a network score \\(values {n}–"):
        DetectionRuleConfig(revive_frames=30, revive_hidden=2, revive_weights=zero_scale)
    with pytest.raises(ValueError, match="revive_hidden=1.5 must be an int"):
        DetectionRuleConfig(revive_hidden=1.5)


def _xor_pairs(n: int = 400) -> AssociationPairs:
    """Same person where two features agree in sign: no logistic score separates them."""
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=n), rng.normal(size=n)
    features = np.stack((a, b, np.ones(n)), axis=1)
    ints = np.arange(n)
    return AssociationPairs(features, (a * b) > 0, np.ones(n, bool), ints, ints * 0, ints * 0)


def test_network_fit_learns_an_interaction_of_features() -> None:
    pairs = _xor_pairs()
    flat = fit_network(pairs, hidden=8, members=2, steps=1500)
    network = association_scores(pairs.features, flat, 16)
    assert float(np.mean((network > 0) == pairs.same)) > 0.9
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
    """A network that outputs bias − 2 · distance through one nearly linear unit: each person
    came back 12 px on, under one box size from where they were, so bias 3 revives all three
    (each its own id: the Hungarian takes the nearest); a threshold above the bias none."""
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
    model.config = saved.replace(runtime=REPORT)
    try:
        ckpt = save_checkpoint(tmp_path / "tiny.pt", model)
    finally:
        model.config = saved
    summary = fit_association(
        [ckpt], tmp_path / "val", tmp_path / "fit", revive_hidden=4, revive_members=2
    )
    info = summary["revival"]
    assert info["model"] == "network 2 x 4 tanh" and info["hidden"] == 8
    assert info["per_checkpoint"][0]["fitted"] == {"correct": 3, "wrong": 0, "unknown": 0}
    fitted = load_checkpoint(tmp_path / "fit" / "tiny.assoc.pt").model
    rt = fitted.config.runtime
    n = len(rt.revive_feature_names)
    assert rt.revive_hidden == 8 and len(rt.revive_weights) == score_weight_count(n, 8)
    first, back = _gap_and_return(JitTrackTracker(fitted, rt))
    assert sorted(first) == [1, 2, 3] and sorted(back) == [1, 2, 3]
