"""The model learns: loss falls on one clip for every preset; one code path for all rows."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from jitgym.tracking.model.clip_forward import clip_images, clip_targets, forward_clip
from jitgym.tracking.model.config import ablation_rows, jittrack, motr_baseline
from jitgym.tracking.model.losses import LOSS_NAMES, ClipCriterion
from jitgym.tracking.model.model import JitTrackModel

from .synthetic import moving_clip, tiny_model_config


def overfit(config, steps: int, lr: float = 2e-3) -> list[float]:
    clip = moving_clip(start=(0, 0), velocity=(3, 1), length=3)
    gen = torch.Generator().manual_seed(0)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        model = JitTrackModel(config)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    losses = []
    for _ in range(steps):
        loss = forward_clip(model, clip, generator=gen)["loss"]
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        losses.append(float(loss.detach()))
    return losses


@pytest.mark.parametrize("factory", [motr_baseline, jittrack], ids=["baseline", "jittrack"])
def test_overfits_one_short_clip(factory) -> None:
    losses = overfit(factory(tiny_model_config()), steps=60)
    start, end = losses[0], float(np.mean(losses[-5:]))
    assert np.isfinite(losses).all()
    assert start / end >= 5.0, f"loss fell only {start:.2f} → {end:.2f}"


def test_every_ablation_row_runs_and_backpropagates() -> None:
    clip = moving_clip(start=(0, 0), velocity=(2, 0), length=3)
    for name, config in ablation_rows(tiny_model_config()).items():
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(0)
            model = JitTrackModel(config)
        out = forward_clip(model, clip, generator=torch.Generator().manual_seed(0))
        assert set(LOSS_NAMES) | {"loss"} <= set(out), name
        assert all(v.dim() == 0 and torch.isfinite(v) for v in out.values()), name
        out["loss"].backward()
        grads = [p.grad for p in model.parameters() if p.requires_grad]
        assert any(g is not None and g.abs().sum() > 0 for g in grads), name
        assert (float(out["loss_dn"].detach()) > 0) == (config.denoising != "none"), name
        # Only components that are switched on exist in the network.
        assert (model.sqr is not None) == config.sqr and (model.mar is not None) == config.mar


def test_baseline_has_no_paper_components_and_eval_loss_is_deterministic() -> None:
    config = motr_baseline(tiny_model_config())
    model = JitTrackModel(config).eval()
    assert model.sqr is None and model.mar is None and model.dn_content is None
    clip = moving_clip(start=(0, 0), velocity=(1, 1), length=2)
    with torch.no_grad():
        a = forward_clip(model, clip)
        b = forward_clip(model, clip)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert float(a["loss_nuc"]) == 0.0 and float(a["loss_dn"]) == 0.0


def test_track_free_detection_loss_trains_the_detection_pass_on_every_object() -> None:
    config = motr_baseline(tiny_model_config())
    # Seeded: an untrained model keeps a track into the next frame only if a box happens to
    # overlap its object (eval-mode QIM), and without tracks there is no second decoding.
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        model = JitTrackModel(config).eval()
    clip = moving_clip(start=(0, 0), velocity=(2, 1), length=3)
    off = dataclasses.replace(config, loss=dataclasses.replace(config.loss, free_det_weight=0.0))
    with torch.no_grad():
        on_loss = forward_clip(model, clip)
        off_loss = forward_clip(model, clip, ClipCriterion(off))
        one = forward_clip(model, clip[:1])
    # A one-frame clip has no tracks, so no second decoding; the others have one per frame.
    assert float(one["loss_free"]) == 0.0 and float(on_loss["loss_free"]) > 0.0
    assert torch.allclose(
        on_loss["loss"] - off_loss["loss"],
        config.loss.free_det_weight * on_loss["loss_free"],
        rtol=1e-5,
        atol=1e-6,
    )
    # The free decoding matches every object of the frame to a detection query, tracked or not.
    criterion = ClipCriterion(config)
    targets = clip_targets(clip, config, torch.device("cpu"))
    with torch.no_grad():
        enc = model.encode(clip_images(clip, config, torch.device("cpu")))
        free = model.decode_frame(enc, 1, None)
        fl = criterion.frame_loss(free, targets[1], torch.zeros(0, dtype=torch.long), None, True)
    assert fl.free and sorted(fl.match.gt.tolist()) == list(range(len(targets[1].ids)))
    assert all(float(fl.sums[k]) == 0.0 for k in ("loss_cls", "loss_heatmap", "loss_nuc"))
    with pytest.raises(ValueError, match="takes no track or denoising queries"):
        criterion.frame_loss(free, targets[1], torch.tensor([1]), None, True)


def test_clip_images_of_another_size_are_resized() -> None:
    config = motr_baseline(tiny_model_config())
    model = JitTrackModel(config).eval()
    clip = moving_clip(start=(0, 0), velocity=(1, 0), length=2)
    big = [
        dict(f, image=torch.nn.functional.interpolate(f["image"][None], scale_factor=2)[0])
        for f in clip
    ]
    with torch.no_grad():
        out = forward_clip(model, big)
    assert torch.isfinite(out["loss"])
    with pytest.raises(ValueError, match="at least one frame"):
        forward_clip(model, [])


@pytest.mark.parametrize("preset", ["motr-baseline", "jittrack"])
def test_checked_decoding_equals_the_two_passes_it_replaces(preset) -> None:
    """decode_frame_checked gives decode_frame(tracks) and decode_frame(None) in one pass."""
    from jitgym.tracking.model.model import TrackQueries

    torch.manual_seed(0)
    config = (jittrack if preset == "jittrack" else motr_baseline)(tiny_model_config())
    model = JitTrackModel(config).eval()
    m = config.model
    with torch.inference_mode():
        enc = model.encode(torch.rand(1, 3, m.image_height, m.image_width))
        tracks = TrackQueries(torch.randn(4, m.d_model), torch.rand(4, 4) * 0.3 + 0.1)
        with_tracks, without = model.decode_frame(enc, 0, tracks), model.decode_frame(enc, 0)
        fused, free = model.decode_frame_checked(enc, 0, tracks)
    for a, b in ((with_tracks, fused), (without, free)):
        assert b.num_det == a.num_det and b.logits.shape == a.logits.shape
        for name in ("logits", "boxes", "hidden", "query_content", "det_ref"):
            torch.testing.assert_close(getattr(b, name), getattr(a, name), atol=1e-5, rtol=1e-5)
    assert free.num_tracks == 0 and fused.num_tracks == 4
    if config.mar:
        torch.testing.assert_close(fused.motion_bias, with_tracks.motion_bias)
    if config.sqr:
        torch.testing.assert_close(fused.dilution, with_tracks.dilution)
        assert float(free.dilution.abs().max()) == 0.0


def test_shared_detections_keep_the_track_free_half_exact() -> None:
    """decode_frame_checked(shared_detections=True): the detection rows are the track-free
    pass; the track rows are decoded beside those rows (not the two-pass result)."""
    from jitgym.tracking.model.model import TrackQueries

    torch.manual_seed(1)
    model = JitTrackModel(jittrack(tiny_model_config())).eval()
    m = model.config.model
    with torch.inference_mode():
        enc = model.encode(torch.rand(1, 3, m.image_height, m.image_width))
        tracks = TrackQueries(torch.randn(3, m.d_model), torch.rand(3, 4) * 0.3 + 0.1)
        without = model.decode_frame(enc, 0)
        with_tracks = model.decode_frame(enc, 0, tracks)
        out, free = model.decode_frame_checked(enc, 0, tracks, shared_detections=True)
    for name in ("logits", "boxes", "hidden", "query_content"):
        torch.testing.assert_close(getattr(free, name), getattr(without, name), atol=1e-5, rtol=0)
    torch.testing.assert_close(out.boxes[:, : out.num_det], free.boxes)  # the same rows
    assert out.num_tracks == 3 and free.num_tracks == 0
    torch.testing.assert_close(out.motion_bias, with_tracks.motion_bias)
    track_rows = out.boxes[-1, out.num_det :]
    assert track_rows.shape == (3, 4) and bool(torch.isfinite(track_rows).all())
    # the track rows see other detection queries than in training, so they differ a little
    assert not torch.allclose(out.hidden[out.num_det :], with_tracks.hidden[out.num_det :])


def test_bfloat16_backbone_is_mixed_precision_and_still_overfits() -> None:
    from jitgym.tracking.model.model import BACKBONE_PRECISIONS, check_backbone_precision

    assert check_backbone_precision("float32") is None
    assert check_backbone_precision("bfloat16") is torch.bfloat16
    with pytest.raises(ValueError, match=r"one of \['float32', 'bfloat16'\], got 'float16'"):
        check_backbone_precision("float16")
    assert BACKBONE_PRECISIONS == ("float32", "bfloat16")
    clip = moving_clip(start=(0, 0), velocity=(3, 1), length=2)
    config = jittrack(tiny_model_config())
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        model = JitTrackModel(config).eval()
    images = clip_images(clip, config, torch.device("cpu"))
    with torch.no_grad():
        exact = model.encode(images)
        model.backbone_autocast = torch.bfloat16
        mixed = model.encode(images)
    # The features leave the backbone as float32, rounded through bfloat16 (8 bits of
    # mantissa: a relative error of a few 1e-3, not zero).
    assert mixed.memory.dtype == torch.float32 and mixed.heatmap.logits.dtype == torch.float32
    err = (mixed.memory - exact.memory).norm() / exact.memory.norm()
    assert 1e-4 < float(err) < 3e-2, float(err)
    # The weights stay float32 and the tracker still learns a clip.
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3, weight_decay=1e-4)
    gen = torch.Generator().manual_seed(0)
    losses = []
    for _ in range(40):
        loss = forward_clip(model, clip, generator=gen)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert all(p.dtype == torch.float32 for p in model.parameters())
    assert np.isfinite(losses).all() and losses[0] / np.mean(losses[-5:]) >= 3.0
