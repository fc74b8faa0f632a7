"""Clip sampler: length, stride, determinism and one augmentation per clip."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from jitgym.tracking.data.clips import (
    ClipAugmentation,
    ClipSamplerConfig,
    MotClipDataset,
    _apply_to_boxes,
    clip_length_for_epoch,
    collate,
)
from jitgym.tracking.data.sequence import MotSequence

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def static_and_moving(tmp_path_factory, write_images) -> MotSequence:
    """16 frames, 320x180: id 1 is a static 40x60 box, id 2 moves right 4 px per frame."""
    length = 16
    frame, track_id, box = [], [], []
    for t in range(1, length + 1):
        frame += [t, t]
        track_id += [1, 2]
        box += [[140, 60, 40, 60], [20 + 4 * (t - 1), 100, 30, 40]]
    seq = MotSequence.from_flat(
        name="static",
        frame_rate=30.0,
        length=length,
        width=320,
        height=180,
        image_paths=(),
        frame=np.array(frame),
        track_id=np.array(track_id),
        box_xywh=np.array(box, np.float32),
        visibility=np.ones(len(frame)),
        category=np.ones(len(frame)),
        shake_deg=np.arange(length, dtype=float) / 10.0,
    )
    return write_images(seq, tmp_path_factory.mktemp("clips") / "static", im_ext=".png")


def test_length_stride_and_output_format(static_and_moving):
    config = ClipSamplerConfig(clip_length=3, max_stride=4, output_size=(128, 72), seed=1)
    dataset = MotClipDataset([static_and_moving, static_and_moving], config)
    assert len(dataset) == 2 * (16 - 3 + 1)
    strides = set()
    for index in range(len(dataset)):
        clip = dataset[index]
        assert len(clip) == 3
        frames = [f["frame"] for f in clip]
        steps = set(np.diff(frames).tolist())
        assert len(steps) == 1 and 1 <= steps.pop() <= 4
        assert frames[-1] <= 16
        strides.add(frames[1] - frames[0])
        for f in clip:
            assert f["image"].shape == (3, 72, 128) and f["image"].dtype == torch.float32
            assert 0.0 <= float(f["image"].min()) and float(f["image"].max()) <= 1.0
            assert f["boxes"].dtype == torch.float32 and f["boxes"].shape[1] == 4
            assert f["ids"].dtype == torch.int64 and f["ids"].shape[0] == f["boxes"].shape[0]
            assert bool(((f["boxes"] >= 0) & (f["boxes"] <= 1)).all())
            assert f["shake_deg"] == pytest.approx((f["frame"] - 1) / 10.0)
    assert len(strides) > 1  # random strides, not a constant
    with pytest.raises(IndexError):
        dataset[len(dataset)]


def test_clip_length_schedule(static_and_moving):
    assert [clip_length_for_epoch(e) for e in (0, 49, 50, 74, 75, 200)] == [2, 2, 3, 3, 4, 4]
    assert clip_length_for_epoch(5, {0: 1, 5: 7}) == 7
    with pytest.raises(ValueError, match="must start at epoch 0"):
        clip_length_for_epoch(3, {2: 2})
    dataset = MotClipDataset([static_and_moving], ClipSamplerConfig())
    assert len(dataset) == 15 and len(dataset[0]) == 2
    dataset.set_clip_length(clip_length_for_epoch(80))
    assert len(dataset) == 13 and len(dataset[0]) == 4
    with pytest.raises(ValueError, match="longer than every sequence"):
        dataset.set_clip_length(17)


def test_items_are_deterministic_per_epoch(static_and_moving):
    config = ClipSamplerConfig(clip_length=2, zoom_range=(1.0, 2.0), output_size=(64, 36))
    first = MotClipDataset([static_and_moving], config)
    second = MotClipDataset([static_and_moving], config)
    for a, b in zip(first[5], second[5], strict=True):
        assert torch.equal(a["image"], b["image"]) and torch.equal(a["boxes"], b["boxes"])
    boxes_by_epoch = []
    for epoch in range(4):
        first.set_epoch(epoch)
        boxes_by_epoch.append(first[5][0]["boxes"])
    assert any(not torch.equal(boxes_by_epoch[0], b) for b in boxes_by_epoch[1:])


def test_one_crop_per_clip_keeps_static_boxes_static(static_and_moving):
    config = ClipSamplerConfig(
        clip_length=4,
        max_stride=3,
        zoom_range=(1.0, 1.6),
        output_size=(160, 90),
        flip_probability=0.5,
        seed=7,
    )
    dataset = MotClipDataset([static_and_moving], config)
    checked = moving_checked = 0
    for index in range(0, len(dataset), 2):
        clip = dataset[index]
        static = [f["boxes"][f["ids"] == 1] for f in clip]
        if any(b.shape[0] == 0 for b in static):
            continue  # cropped away in this clip
        checked += 1
        for box in static[1:]:
            assert torch.allclose(box, static[0])
        # The white rectangle in the image lies where the transformed box says.
        cx, cy, w, h = (static[0][0] * torch.tensor([160, 90, 160, 90])).tolist()
        inner = clip[-1]["image"][
            :, int(cy - h / 4) : int(cy + h / 4), int(cx - w / 4) : int(cx + w / 4)
        ]
        assert float(inner.mean()) > 0.95
        # The moving box moves by 4 px per frame times the stride, scaled and maybe mirrored.
        moving = [f["boxes"][f["ids"] == 2] for f in clip]
        if all(m.shape[0] for m in moving) and all(
            bool((m[0, 0] - m[0, 2] / 2 > 0.01) & (m[0, 0] + m[0, 2] / 2 < 0.99)) for m in moving
        ):
            dx = np.diff([float(m[0, 0]) for m in moving])
            assert np.allclose(dx, dx[0], atol=1e-5) and abs(dx[0]) > 0
            moving_checked += 1
    assert checked >= 3 and moving_checked >= 2


def test_flip_mirrors_image_and_boxes(static_and_moving):
    plain = MotClipDataset([static_and_moving], ClipSamplerConfig(flip_probability=0.0, seed=3))
    flipped = MotClipDataset([static_and_moving], ClipSamplerConfig(flip_probability=1.0, seed=3))
    a, b = plain[4][0], flipped[4][0]
    assert torch.equal(a["image"].flip(-1), b["image"])
    expected = a["boxes"].clone()
    expected[:, 0] = 1.0 - expected[:, 0]
    assert torch.allclose(expected, b["boxes"], atol=1e-6)
    assert torch.equal(a["ids"], b["ids"])


def test_boxes_mostly_outside_the_crop_are_dropped():
    config = ClipSamplerConfig(output_size=(100, 100), min_visible_fraction=0.5)
    crop = ClipAugmentation(crop_x=50, crop_y=0, crop_w=100, crop_h=100, flip=False)
    boxes = np.array(
        [
            [60, 10, 20, 20],  # inside
            [40, 10, 20, 20],  # half outside on the left: kept (fraction 0.5), clipped
            [35, 10, 20, 20],  # 75 % outside: dropped
            [300, 10, 20, 20],
        ],  # fully outside: dropped
        dtype=np.float32,
    )
    out, keep = _apply_to_boxes(boxes, crop, config)
    assert keep.tolist() == [True, True, False, False]
    np.testing.assert_allclose(out[0], [0.2, 0.2, 0.2, 0.2], atol=1e-6)
    np.testing.assert_allclose(out[1], [0.05, 0.2, 0.1, 0.2], atol=1e-6)


def test_zoom_out_pads_and_collate_keeps_lists(static_and_moving):
    config = ClipSamplerConfig(
        zoom_range=(0.5, 0.5), flip_probability=0.0, output_size=(64, 36), seed=0
    )
    dataset = MotClipDataset([static_and_moving], config)
    clip = dataset[0]
    assert clip[0]["boxes"].shape[0] == 2  # whole image visible, nothing dropped
    loader = DataLoader(dataset, batch_size=3, collate_fn=collate, shuffle=False)
    batch = next(iter(loader))
    assert isinstance(batch, list) and len(batch) == 3 and len(batch[0]) == 2


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="zoom_range"):
        ClipSamplerConfig(zoom_range=(2.0, 1.0))
    with pytest.raises(ValueError, match="max_stride"):
        ClipSamplerConfig(max_stride=0)
