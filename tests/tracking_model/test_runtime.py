"""Runtime tracker: identities persist on a translated scene, ids belong to the instance."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from jitgym.tracking.model.box_ops import pairwise_iou
from jitgym.tracking.model.config import (
    DetectionRuleConfig,
    MotrRuleConfig,
    motr_baseline,
)
from jitgym.tracking.model.model import JitTrackModel
from jitgym.tracking.model.runtime import (
    DetectionRuleTracker,
    JitTrackTracker,
    MotrRuleTracker,
)
from jitgym.types import Track, iou_cxcywh

from .synthetic import HEIGHT, WIDTH, gate_network, render, rgb_uint8, tiny_model_config

RUNTIME = MotrRuleConfig(birth_score=0.5, death_score=0.3, output_score=0.5, min_area_px=16.0)
REPORT = DetectionRuleConfig(birth_score=0.5, miss_tolerance=2, revive_frames=5)
# The scene translates by (2, 1) px per frame, a motion never seen as this exact clip in training.
OFFSETS = [(2 * t - 5, t - 2) for t in range(6)]


def xyxy(xywh: np.ndarray) -> torch.Tensor:
    b = torch.as_tensor(np.asarray(xywh, dtype=np.float32)).reshape(-1, 4)
    return torch.cat((b[:, :2], b[:, :2] + b[:, 2:]), dim=1)


def run(tracker: JitTrackTracker, scale: int = 1) -> list[tuple[list[Track], np.ndarray]]:
    out = []
    for offset in OFFSETS:
        image, gt, _ = render(offset)
        rgb = rgb_uint8(image)
        if scale != 1:
            rgb = np.repeat(np.repeat(rgb, scale, axis=0), scale, axis=1)
        out.append((tracker.update(rgb), gt * scale))
    return out


@pytest.mark.parametrize(
    "runtime",
    [RUNTIME, REPORT, dataclasses.replace(REPORT, camera_motion=True)],
    ids=["motr", "detections", "detections-camera-motion"],
)
def test_identities_persist_and_follow_a_translated_scene(trained_tiny, runtime) -> None:
    tracker = JitTrackTracker(trained_tiny.model, runtime)
    assert type(tracker) is (MotrRuleTracker if runtime is RUNTIME else DetectionRuleTracker)
    owner: dict[int, int] = {}  # ground-truth object → track id
    for t, (tracks, gt) in enumerate(run(tracker)):
        assert len(tracks) == 3, f"frame {t}: {tracks}"
        iou, _ = pairwise_iou(xyxy(np.stack([tr.box_xywh_px for tr in tracks])), xyxy(gt))
        best_iou, best_gt = iou.max(dim=1)
        assert bool((best_iou > 0.5).all()), f"frame {t}: IoU {best_iou.tolist()}"
        for track, obj in zip(tracks, best_gt.tolist(), strict=True):
            assert owner.setdefault(obj, track.id) == track.id, f"frame {t}: id switch"
    assert sorted(owner.values()) == [1, 2, 3]


def test_camera_motion_on_its_own_thread_gives_the_same_tracks(trained_tiny, monkeypatch) -> None:
    runtime = dataclasses.replace(REPORT, camera_motion=True)
    results = {}
    for overlap in (False, True):
        tracker = JitTrackTracker(trained_tiny.model, runtime)
        tracker.overlap_camera_motion = overlap
        results[overlap] = [
            [(tr.id, tr.box_xywh_px.tolist(), tr.score) for tr in tracks]
            for tracks, _ in run(tracker)
        ]
        assert (tracker.network._motion_worker is not None) == overlap
    assert results[True] == results[False]
    assert sum(len(tracks) for tracks in results[True]) == 3 * len(OFFSETS)

    def broken(rgb):
        raise RuntimeError("motion estimate failed")

    tracker = JitTrackTracker(trained_tiny.model, runtime)
    monkeypatch.setattr(tracker.network._camera_motion, "update", broken)
    image, _, _ = render(OFFSETS[0])
    with pytest.raises(RuntimeError, match="motion estimate failed"):
        tracker.update(rgb_uint8(image))  # the worker's error reaches the caller


def test_boxes_are_in_input_pixels_for_any_input_size(trained_tiny) -> None:
    small = run(JitTrackTracker(trained_tiny.model, RUNTIME))
    large = run(JitTrackTracker(trained_tiny.model, RUNTIME), scale=2)
    for (a, _), (b, gt) in zip(small, large, strict=True):
        # The same objects (ids may be dealt in another order; a score near the threshold may
        # report an object in one run only): every box found in both is twice as large.
        boxes_a = np.stack([t.box_xywh_px for t in a]) * 2
        boxes_b = np.stack([t.box_xywh_px for t in b])
        dist = np.abs(boxes_b[:, None, :2] - boxes_a[None, :, :2]).sum(-1)
        common = dist.min(1) < 6.0
        assert common.sum() >= 2
        np.testing.assert_allclose(boxes_b[common], boxes_a[dist.argmin(1)[common]], atol=3.0)
        assert bool((pairwise_iou(xyxy(boxes_b), xyxy(gt))[0].max(1).values > 0.5).all())


def test_ids_belong_to_the_instance_and_reset_restarts_them(trained_tiny) -> None:
    first = JitTrackTracker(trained_tiny.model, RUNTIME)
    second = JitTrackTracker(trained_tiny.model, RUNTIME)
    image, _, _ = render(OFFSETS[0])
    ids_a = sorted(t.id for t in first.update(rgb_uint8(image)))
    ids_b = sorted(t.id for t in second.update(rgb_uint8(image)))
    assert ids_a == ids_b == [1, 2, 3]  # no counter shared between instances
    first.reset()
    assert first.num_live_tracks == 0 and first.frame_index == 0
    assert sorted(t.id for t in first.update(rgb_uint8(image))) == [1, 2, 3]


def test_tracks_die_after_the_miss_tolerance(trained_tiny) -> None:
    # Trained with objects leaving the scene, the tiny model scores a vanished track ≤ 0.5.
    tracker = JitTrackTracker(
        trained_tiny.model,
        MotrRuleConfig(birth_score=0.5, death_score=0.5, output_score=0.5, miss_tolerance=2),
    )
    image, _, _ = render(OFFSETS[0])
    assert len(tracker.update(rgb_uint8(image))) == 3
    empty = np.full((HEIGHT, WIDTH, 3), 128, dtype=np.uint8)
    assert tracker.update(empty) == []
    assert tracker.num_live_tracks == 3  # one miss: still alive, not reported
    tracker.update(empty)
    assert tracker.num_live_tracks == 0  # second miss: dead
    assert sorted(t.id for t in tracker.update(rgb_uint8(image))) == [4, 5, 6]  # ids never reused


@pytest.mark.parametrize(("revive_frames", "gap"), [(5, 3), (5, 8)], ids=["within", "too-late"])
def test_dead_tracks_get_their_ids_back_within_revive_frames(
    trained_tiny, revive_frames, gap
) -> None:
    runtime = DetectionRuleConfig(
        birth_score=0.5, miss_tolerance=2, revive_frames=revive_frames, **gate_network("iou", 0.3)
    )
    tracker = JitTrackTracker(trained_tiny.model, runtime)
    image, gt, _ = render(OFFSETS[0])
    first = {t.id: t.box_xywh_px for t in tracker.update(rgb_uint8(image))}
    empty = np.full((HEIGHT, WIDTH, 3), 128, dtype=np.uint8)
    for _ in range(gap):
        tracker.update(empty)
    assert tracker.num_live_tracks == 0  # all dead after two misses
    back = {t.id: t.box_xywh_px for t in tracker.update(rgb_uint8(image))}
    if gap <= revive_frames:
        assert sorted(back) == sorted(first) == [1, 2, 3]  # the same objects, the same ids
        for tid, box in back.items():
            np.testing.assert_allclose(box, first[tid], atol=3.0)
    else:
        assert sorted(back) == [4, 5, 6]  # forgotten: new ids


def test_untrained_model_reports_nothing_and_input_is_checked() -> None:
    tracker = JitTrackTracker(JitTrackModel(motr_baseline(tiny_model_config())))
    assert tracker.update(np.zeros((HEIGHT, WIDTH, 3), dtype=np.uint8)) == []  # prior 0.01
    with pytest.raises(ValueError, match=r"uint8 \(H, W, 3\)"):
        tracker.update(np.zeros((HEIGHT, WIDTH, 3), dtype=np.float32))
    with pytest.raises(ValueError, match=r"uint8 \(H, W, 3\)"):
        tracker.update(np.zeros((HEIGHT, WIDTH), dtype=np.uint8))


def test_track_is_a_frozen_record() -> None:
    track = Track(3, [1, 2, 3, 4], 0.9)
    assert track.box_xywh_px.dtype == np.float32 and track.box_xywh_px.shape == (4,)
    assert track == Track(3, np.array([1, 2, 3, 4]), 0.9)
    with pytest.raises(ValueError):
        track.box_xywh_px[0] = 5.0  # read-only
    with pytest.raises(AttributeError):
        track.id = 4  # type: ignore[misc]
    with pytest.raises(ValueError, match="4 values"):
        Track(1, [1, 2, 3], 0.5)


def test_max_tracks_caps_births_without_skipping_ids(trained_tiny) -> None:
    runtime = MotrRuleConfig(birth_score=0.5, death_score=0.3, output_score=0.5, max_tracks=2)
    tracker = JitTrackTracker(trained_tiny.model, runtime)
    image, _, _ = render(OFFSETS[0])
    for _ in range(3):
        tracks = tracker.update(rgb_uint8(image))
        assert sorted(t.id for t in tracks) == [1, 2]


def test_reference_noise_shares_one_camera_shift() -> None:
    from jitgym.tracking.model.config import QIMConfig
    from jitgym.tracking.model.qim import perturb_track_boxes

    boxes = torch.tensor([[0.3, 0.4, 0.1, 0.2], [0.6, 0.5, 0.1, 0.2], [0.5, 0.7, 0.1, 0.2]])
    shared_only = QIMConfig(ref_noise_prob=1.0, ref_shift=1.0, ref_jitter=0.0)
    moved = perturb_track_boxes(boxes, shared_only, torch.Generator().manual_seed(3))
    shift = moved[:, :2] - boxes[:, :2]
    torch.testing.assert_close(shift, shift[:1].expand(3, 2))  # one shift for every track
    assert bool((shift.abs() <= torch.tensor([0.1, 0.2])).all())  # within ±1 box size
    assert float(shift.abs().sum()) > 0
    torch.testing.assert_close(moved[:, 2:], boxes[:, 2:])
    off = QIMConfig(ref_noise_prob=0.0)
    assert perturb_track_boxes(boxes, off, torch.Generator()) is boxes


def test_runtime_box_overlaps_match_hand_values() -> None:
    from jitgym.tracking.model.runtime import _pairwise_iou

    boxes = np.array([[0.5, 0.5, 0.2, 0.2], [0.51, 0.5, 0.2, 0.2], [0.2, 0.2, 0.1, 0.1]])
    iou = _pairwise_iou(boxes)
    np.testing.assert_allclose(np.diag(iou), 1.0)
    assert iou[0, 1] == pytest.approx(0.19 / 0.21, rel=1e-6)
    assert iou[0, 2] == 0.0


def test_report_detections_reports_the_track_free_pass(trained_tiny) -> None:
    """Every reported box and score is one of the track-free decoder pass's detections (score
    ≥ birth), under the id of the track it continues."""
    tracker = JitTrackTracker(trained_tiny.model, REPORT)
    model = trained_tiny.model
    for t, offset in enumerate(OFFSETS[:4]):
        image, _, _ = render(offset)
        rgb = rgb_uint8(image)
        tracks = tracker.update(rgb)
        assert len(tracks) == 3, f"frame {t}: {tracks}"
        with torch.inference_mode():
            det = model.decode_frame(model.encode(tracker.network.preprocess(rgb)), 0, None)
        scores = det.logits[-1].sigmoid().numpy()
        cx, cy, w, h = (det.boxes[-1].numpy() * [WIDTH, HEIGHT, WIDTH, HEIGHT]).T
        boxes = np.stack((cx - w / 2, cy - h / 2, w, h), axis=1)
        for track in tracks:
            q = np.abs(boxes - track.box_xywh_px).sum(1).argmin()
            np.testing.assert_allclose(track.box_xywh_px, boxes[q], atol=1e-3)
            assert track.score == pytest.approx(float(scores[q]), abs=1e-5)
            assert scores[q] >= REPORT.birth_score
    assert sorted(t.id for t in tracks) == [1, 2, 3]


def test_report_detections_hides_unmatched_tracks_until_they_die(trained_tiny) -> None:
    tracker = JitTrackTracker(trained_tiny.model, REPORT)
    image, _, _ = render(OFFSETS[0])
    assert len(tracker.update(rgb_uint8(image))) == 3
    empty = np.full((HEIGHT, WIDTH, 3), 128, dtype=np.uint8)
    assert tracker.update(empty) == []
    assert tracker.num_live_tracks == 3  # one miss: alive, not reported
    assert tracker.update(empty) == [] and tracker.num_live_tracks == 0


@pytest.mark.parametrize("by_distance", [False, True], ids=["iou", "distance"])
def test_revival_by_distance_finds_people_who_moved_off_their_box(
    trained_tiny, by_distance
) -> None:
    """After a gap the scene is back 12 px to the right: no box overlaps its old place
    (IoU 0), but each centre lies within 2 box sizes of where it was."""
    gate = gate_network("distance", 2.0, below=True) if by_distance else gate_network("iou", 0.1)
    runtime = dataclasses.replace(REPORT, **gate)
    tracker = JitTrackTracker(trained_tiny.model, runtime)
    image, gt, _ = render(OFFSETS[0])
    first = {t.id: t.box_xywh_px for t in tracker.update(rgb_uint8(image))}
    assert sorted(first) == [1, 2, 3]
    empty = np.full((HEIGHT, WIDTH, 3), 128, dtype=np.uint8)
    for _ in range(2):
        tracker.update(empty)
    assert tracker.num_live_tracks == 0
    moved, moved_gt, _ = render((OFFSETS[0][0] + 12, OFFSETS[0][1]))
    iou, _ = pairwise_iou(xyxy(moved_gt), xyxy(gt))
    assert float(iou.max()) == 0.0
    back = {t.id: t.box_xywh_px for t in tracker.update(rgb_uint8(moved))}
    assert len(back) == 3
    if not by_distance:
        assert sorted(back) == [4, 5, 6]
    else:
        assert sorted(back) == [1, 2, 3]
        for tid, box in back.items():  # each id went to its own object, 12 px on
            np.testing.assert_allclose(box[0] - first[tid][0], 12.0, atol=3.0)


def test_box_colours_of_a_two_coloured_person() -> None:
    from jitgym.tracking.model.runtime import box_colours, colour_distance

    rgb = np.zeros((40, 80, 3), dtype=np.uint8)
    rgb[10:20, 30:40] = (255, 0, 0)  # shirt: rows 10-19
    rgb[20:30, 30:40] = (0, 0, 255)  # trousers: rows 20-29
    box = np.array([[35 / 80, 20 / 40, 10 / 80, 20 / 40]])  # the person: x 30-40, y 10-30
    colours = box_colours(rgb, box)
    np.testing.assert_allclose(colours, [[1, 0, 0, 0, 0, 1]], atol=1e-6)
    outside = box_colours(rgb, np.array([[0.5, -0.8, 0.1, 0.5]]))  # above the image
    assert np.isnan(outside).all()
    same = colour_distance(colours, colours)
    assert same[0, 0] == 0.0
    other = colour_distance(colours, np.array([[0, 0, 1, 0, 0, 1]], dtype=np.float32))
    assert other[0, 0] == pytest.approx(np.sqrt(2.0))  # the shirts differ, trousers agree
    half = np.array([[np.nan, np.nan, np.nan, 0, 0, 1]], dtype=np.float32)
    assert colour_distance(colours, half)[0, 0] == 0.0  # unknown shirt: only trousers count


def _part_means_by_slicing(rgb: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """box_colours spelled out: the mean of each part's pixel slice (NaN when empty)."""
    height, width = rgb.shape[:2]
    out = np.full((len(boxes), 6), np.nan, dtype=np.float32)
    for k, (cx, cy, w, h) in enumerate(boxes):
        x0 = int(np.floor((cx - 0.25 * w) * width))
        x1 = max(int(np.ceil((cx + 0.25 * w) * width)), x0 + 1)
        for part, (a, b) in enumerate(((0.2, 0.5), (0.55, 0.9))):
            y0 = int(np.floor((cy - 0.5 * h + a * h) * height))
            y1 = max(int(np.ceil((cy - 0.5 * h + b * h) * height)), y0 + 1)
            patch = rgb[max(y0, 0) : max(min(y1, height), 0), max(x0, 0) : max(min(x1, width), 0)]
            if patch.size:
                out[k, 3 * part : 3 * part + 3] = patch.reshape(-1, 3).mean(0) / 255.0
    return out


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_box_colours_equal_the_slice_means_to_the_bit(dtype) -> None:
    from jitgym.tracking.model.runtime import box_colours, colour_sums

    rng = np.random.default_rng(0)
    for _ in range(200):
        height, width = rng.integers(8, 200, 2)
        rgb = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
        n = int(rng.integers(0, 12))  # boxes partly or wholly outside the image too
        boxes = np.concatenate([rng.uniform(-0.3, 1.3, (n, 2)), rng.uniform(0, 0.6, (n, 2))], 1)
        boxes = boxes.astype(dtype)
        expected = _part_means_by_slicing(rgb, boxes)
        np.testing.assert_array_equal(box_colours(rgb, boxes), expected)
        np.testing.assert_array_equal(box_colours(rgb, boxes, colour_sums(rgb)), expected)


def test_suppress_is_greedy_nms_in_score_order() -> None:
    from jitgym.tracking.model.runtime import _suppress

    rng = np.random.default_rng(1)
    for _ in range(200):
        n = int(rng.integers(0, 15))
        boxes = np.concatenate([rng.uniform(0, 1, (n, 2)), rng.uniform(0.05, 0.4, (n, 2))], 1)
        order = rng.permutation(n)
        kept: list[int] = []
        for q in order:  # keep a box unless an earlier kept one overlaps it by IoU > 0.5
            if not kept or iou_cxcywh(boxes[q : q + 1], boxes[kept]).max() <= 0.5:
                kept.append(int(q))
        np.testing.assert_array_equal(_suppress(order, boxes, 0.5), kept)


def test_shared_detections_track_alike(trained_tiny) -> None:
    runtime = dataclasses.replace(REPORT, shared_detections=True)
    tracker = JitTrackTracker(trained_tiny.model, runtime)
    owner: dict[int, int] = {}
    for t, (tracks, gt) in enumerate(run(tracker)):
        assert len(tracks) == 3, f"frame {t}: {tracks}"
        iou, _ = pairwise_iou(xyxy(np.stack([tr.box_xywh_px for tr in tracks])), xyxy(gt))
        for track, obj in zip(tracks, iou.max(dim=1).indices.tolist(), strict=True):
            assert owner.setdefault(obj, track.id) == track.id, f"frame {t}: id switch"


def test_seen_weight_blends_the_predicted_and_the_last_matched_box() -> None:
    from jitgym.tracking.model.runtime import _match_iou

    # Two tracks whose predicted boxes have slid onto each other's person, while their last
    # matched boxes are still on their own: the blend decides who gets which detection.
    dets = np.array([[0.2, 0.5, 0.1, 0.2], [0.4, 0.5, 0.1, 0.2]])
    predicted = dets[::-1].copy()  # IoU 1 with the other detection, 0 with their own
    seen = dets + [0.01, 0.0, 0.0, 0.0]  # IoU 0.82 with their own detection (9/11)
    assert _match_iou(predicted, dets, 0.3) == [(0, 1), (1, 0)]
    assert _match_iou(predicted, dets, 0.3, seen, 1.0) == [(0, 0), (1, 1)]
    # w = 0.5: own 0.5 * 9/11 = 0.41 against the swap's 0.5 * 1 = 0.5 → the swap still wins.
    assert _match_iou(predicted, dets, 0.3, seen, 0.5) == [(0, 1), (1, 0)]
    # w = 0.7: 0.7 * 9/11 = 0.57 beats 0.3 → own boxes; a gate of 0.6 refuses both pairs.
    assert _match_iou(predicted, dets, 0.3, seen, 0.7) == [(0, 0), (1, 1)]
    assert _match_iou(predicted, dets, 0.6, seen, 0.7) == []
    with pytest.raises(ValueError, match=r"seen_weight=1.5 is outside the accepted range"):
        DetectionRuleConfig(seen_weight=1.5)


def test_appearance_weight_and_gate_in_the_iou_matching() -> None:
    from jitgym.tracking.model.runtime import _match_iou

    # Two people side by side, both tracks' boxes half way between: IoU 1/3 with either.
    dets = np.array([[0.40, 0.5, 0.1, 0.2], [0.45, 0.5, 0.1, 0.2]])
    tracks = np.array([[0.425, 0.5, 0.1, 0.2], [0.425, 0.5, 0.1, 0.2]])
    iou = 0.075 / 0.125  # overlap 0.075 of union 0.125 (widths) → 0.6 with either detection
    np.testing.assert_allclose(iou_cxcywh(tracks, dets), np.full((2, 2), iou))
    # Track 0 looks like detection 1, track 1 like detection 0: appearance breaks the tie.
    distance = np.array([[0.9, 0.1], [0.1, 0.9]])
    assert sorted(_match_iou(tracks, dets, 0.3, distance=distance, appearance_weight=0.5)) == [
        (0, 1),
        (1, 0),
    ]
    # The weight only orders admissible pairs: with a blend below min_iou nothing matches.
    assert _match_iou(tracks, dets, 0.7, distance=distance, appearance_weight=0.5) == []
    # A gate of 0.5 refuses the unlike pairs even at weight 0; unknown distances pass.
    assert sorted(_match_iou(tracks, dets, 0.3, distance=distance, gate=0.5)) == [(0, 1), (1, 0)]
    unknown = np.full((2, 2), np.nan)
    assert len(_match_iou(tracks, dets, 0.3, distance=unknown, gate=0.0)) == 2
    # Against IoU: a like pair at IoU 0.6 beats an unlike one at IoU 1 when 0.5 × 0.8 > 0.4.
    dets2 = np.array([[0.425, 0.5, 0.1, 0.2], [0.40, 0.5, 0.1, 0.2]])
    d2 = np.array([[0.9, 0.1]])
    assert _match_iou(tracks[:1], dets2, 0.3, distance=d2, appearance_weight=0.3) == [(0, 0)]
    assert _match_iou(tracks[:1], dets2, 0.3, distance=d2, appearance_weight=0.6) == [(0, 1)]


def test_appearance_matching_and_report_score_config_checks(trained_tiny) -> None:
    with pytest.raises(ValueError, match=r"match_appearance_gate=2.5 is outside"):
        DetectionRuleConfig(match_appearance_gate=2.5)
    with pytest.raises(ValueError, match=r"report_score=-0.1 is outside"):
        DetectionRuleConfig(report_score=-0.1)
    with pytest.raises(ValueError, match=r"need a model with an appearance head"):
        JitTrackTracker(trained_tiny.model, dataclasses.replace(REPORT, match_appearance=0.5))
    # Assigning a run time later is checked the same way (the ablation and `track run
    # --runtime` set it on a built tracker), and the rejected one is not kept.
    tracker = JitTrackTracker(trained_tiny.model, REPORT)
    with pytest.raises(ValueError, match=r"match_appearance_gate=0.5 need a model"):
        tracker.runtime = dataclasses.replace(REPORT, match_appearance_gate=0.5)
    assert tracker.runtime is REPORT
    with pytest.raises(TypeError, match=r"runtime must be a DetectionRuleConfig, got dict"):
        tracker.runtime = {"birth_score": 0.5}
    with pytest.raises(TypeError, match=r"must be a DetectionRuleConfig, got MotrRuleConfig"):
        tracker.runtime = RUNTIME


def test_report_score_hides_weak_matches_but_keeps_their_tracks(trained_tiny) -> None:
    shown = JitTrackTracker(trained_tiny.model, REPORT)
    hidden = JitTrackTracker(trained_tiny.model, dataclasses.replace(REPORT, report_score=0.999))
    for (a, _), (b, _) in zip(run(shown), run(hidden), strict=True):
        assert len(a) == 3 and all(t.score < 0.999 for t in a)
        assert b == []  # nothing reaches 0.999 ...
        assert hidden.num_live_tracks == shown.num_live_tracks == 3  # ... the tracks live on


@pytest.mark.parametrize("seen_weight", [0.0, 1.0], ids=["predicted-box", "last-matched-box"])
def test_seen_weight_matches_detections_on_the_tracks_last_boxes(trained_tiny, seen_weight) -> None:
    """Swapping two tracks' remembered boxes swaps their ids only when the matching reads
    them (seen_weight 1); on the predicted boxes (0) every id stays on its object."""
    tracker = JitTrackTracker(
        trained_tiny.model, dataclasses.replace(REPORT, seen_weight=seen_weight)
    )
    assert_ids_after_swapping_seen_boxes(tracker, swapped=seen_weight == 1.0)


def assert_ids_after_swapping_seen_boxes(tracker: JitTrackTracker, swapped: bool) -> None:
    """Track the tiny scene, swap tracks 1 and 2's last matched boxes, track it again: ids 1
    and 2 trade objects if ``swapped``, else every id stays on its object."""
    image, _, _ = render(OFFSETS[0])
    rgb = rgb_uint8(image)
    first = {t.id: t.box_xywh_px for t in tracker.update(rgb)}
    assert sorted(first) == [1, 2, 3]
    by_id = {t.id: t for t in tracker.tracklets}
    by_id[1].seen_box, by_id[2].seen_box = by_id[2].seen_box, by_id[1].seen_box
    second = {t.id: t.box_xywh_px for t in tracker.update(rgb)}
    assert sorted(second) == [1, 2, 3]
    owner = {1: 2, 2: 1, 3: 3} if swapped else {1: 1, 2: 2, 3: 3}
    for tid, box in second.items():
        np.testing.assert_allclose(box, first[owner[tid]], atol=1.0)


def test_torch_threads_hold_for_the_step_only(trained_tiny, monkeypatch) -> None:
    """``torch_threads`` sets torch's threads while a frame is tracked and restores the
    process's setting after it (also when the step raises); the tracks do not change."""
    import torch

    before = torch.get_num_threads()
    monkeypatch.setattr(torch, "get_num_threads", lambda: 3)  # the process's setting
    calls: list[int] = []
    monkeypatch.setattr(torch, "set_num_threads", calls.append)
    plain = JitTrackTracker(trained_tiny.model, REPORT)
    scoped = JitTrackTracker(trained_tiny.model, REPORT)
    scoped.torch_threads = 1
    for (a, _), (b, _) in zip(run(plain), run(scoped), strict=True):
        assert a == b
    assert calls == [1, 3] * len(run(plain))  # once per scoped frame; none for the plain one
    calls.clear()
    with pytest.raises(ValueError, match="rgb must be a uint8"):
        scoped.update(np.zeros((4, 4), dtype=np.uint8))
    assert calls == [1, 3]  # restored after the failed step
    calls.clear()
    scoped.torch_threads = 3  # the process's own: nothing to set
    run(scoped)
    assert calls == []
    for bad in (0, 1.5, "2"):
        with pytest.raises(ValueError, match=r"torch_threads must be an int >= 1 or None"):
            scoped.torch_threads = bad
    monkeypatch.undo()
    assert torch.get_num_threads() == before
