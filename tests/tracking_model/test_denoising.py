"""Motion-inspired denoising: perturbation geometry and the attention mask."""

from __future__ import annotations

import math

import torch

from jitgym.tracking.model.config import DenoisingConfig, jittrack
from jitgym.tracking.model.denoising import (
    build_attention_mask,
    gaussian_noise,
    make_denoising_queries,
    motion_noise,
    pitch_shift,
    roll_rotate,
    yaw_shift,
)
from jitgym.tracking.model.model import JitTrackModel, TrackQueries

from .synthetic import frame, tiny_model_config

BOX = torch.tensor([[0.5, 0.4, 0.2, 0.1]])


def test_yaw_and_pitch_shift_by_the_box_size() -> None:
    # x' = x + (1 + ε) λ₁ w = 0.5 + 1.1 · 0.5 · 0.2
    torch.testing.assert_close(yaw_shift(BOX, 0.5, 0.1), torch.tensor([[0.61, 0.4, 0.2, 0.1]]))
    # y' = y + (1 + ε) λ₂ h = 0.4 - 1.1 · 2 · 0.1
    torch.testing.assert_close(pitch_shift(BOX, -2.0, 0.1), torch.tensor([[0.5, 0.18, 0.2, 0.1]]))


def test_roll_rotates_a_known_centre_to_the_known_point() -> None:
    image_wh = (200, 100)  # image centre (100, 50) px
    box = torch.tensor([[0.75, 0.5, 0.1, 0.1]])  # centre (150, 50) px: 50 px right of centre
    # θ = 90°: (50, 0) → (0, 50) about the centre → (100, 100) px → (0.5, 1.0); y points down.
    out = roll_rotate(box, math.pi / 2, image_wh)
    torch.testing.assert_close(out, torch.tensor([[0.5, 1.0, 0.1, 0.1]]), atol=1e-6, rtol=0)
    # θ = Θ = π/30 on the same point: (100 + 50 cos θ, 50 + 50 sin θ) px.
    theta = math.pi / 30
    out = roll_rotate(box, theta, image_wh)
    expected = [(100 + 50 * math.cos(theta)) / 200, (50 + 50 * math.sin(theta)) / 100]
    torch.testing.assert_close(out[0, :2], torch.tensor(expected))
    # The image centre is the fixed point and the residual ε is added in pixels.
    centre = torch.tensor([[0.5, 0.5, 0.2, 0.2]])
    torch.testing.assert_close(roll_rotate(centre, 0.3, image_wh), centre)
    moved = roll_rotate(centre, 0.3, image_wh, residual_px=torch.tensor([[10.0, -5.0]]))
    torch.testing.assert_close(moved, torch.tensor([[0.55, 0.45, 0.2, 0.2]]))


def test_roll_keeps_the_pixel_distance_to_the_image_centre() -> None:
    gen = torch.Generator().manual_seed(0)
    boxes = torch.cat((torch.rand(20, 2, generator=gen), torch.full((20, 2), 0.05)), dim=1)
    out = roll_rotate(boxes, 0.2, (256, 144))
    scale = torch.tensor([256.0, 144.0])
    r_in = ((boxes[:, :2] - 0.5) * scale).norm(dim=1)
    r_out = ((out[:, :2] - 0.5) * scale).norm(dim=1)
    torch.testing.assert_close(r_in, r_out)


def test_motion_noise_is_one_camera_motion_per_group() -> None:
    # Without roll and per-box ε, every box of a group moves by the same multiple of its size.
    cfg = DenoisingConfig(num_groups=3, epsilon=0.0, roll_max_rad=0.0, motion_shift_max=0.5)
    boxes = torch.tensor([[0.3, 0.3, 0.1, 0.2], [0.6, 0.5, 0.05, 0.1], [0.5, 0.7, 0.2, 0.1]])
    noised = motion_noise(boxes, cfg, (256, 144), torch.Generator().manual_seed(1))
    assert noised.shape == (3, 3, 4)
    rel = (noised[..., :2] - boxes[:, :2]) / boxes[:, 2:]  # (G, N, 2) shift in box sizes
    torch.testing.assert_close(rel, rel[:, :1].expand_as(rel))
    assert bool((rel.abs() <= 0.5 + 1e-6).all())
    torch.testing.assert_close(noised[..., 2:], boxes[:, 2:].expand(3, 3, 2))  # sizes kept
    assert not torch.allclose(rel[0], rel[1])  # groups differ


def test_noise_is_reproducible_from_the_generator() -> None:
    cfg = jittrack().dn
    a = motion_noise(BOX, cfg, (256, 144), torch.Generator().manual_seed(3))
    b = motion_noise(BOX, cfg, (256, 144), torch.Generator().manual_seed(3))
    assert torch.equal(a, b)
    g = gaussian_noise(BOX, cfg, torch.Generator().manual_seed(3))
    assert g.shape == (cfg.num_groups, 1, 4) and bool((g[..., 2:] > 0).all())
    assert make_denoising_queries(BOX, "none", cfg, (256, 144)) is None
    assert make_denoising_queries(BOX[:0], "motion", cfg, (256, 144)) is None


def test_attention_mask_blocks_exactly_the_leaking_pairs() -> None:
    # Order [dn group 0 (1 query), dn group 1 (1 query), det, track]; True = blocked.
    got = build_attention_mask(num_groups=2, group_size=1, num_matching=2)
    expected = torch.tensor(
        [
            [False, True, False, False],  # dn0 sees itself and the matching queries
            [True, False, False, False],  # dn1
            [True, True, False, False],  # det: no denoising query
            [True, True, False, False],  # track: no denoising query
        ]
    )
    assert torch.equal(got, expected)
    big = build_attention_mask(num_groups=3, group_size=2, num_matching=5)
    group = torch.arange(11).div(2, rounding_mode="floor").clamp(max=3)  # 3 = matching
    for i in range(11):
        for j in range(11):
            leak = group[j] < 3 and group[i] != group[j]
            assert bool(big[i, j]) == bool(leak), (i, j)


def test_denoising_queries_do_not_change_detection_or_track_outputs() -> None:
    """The mask in the model: matching-query outputs ignore any denoising queries."""
    cfg = jittrack(tiny_model_config())
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        model = JitTrackModel(cfg).eval()
    f = frame((0, 0))
    gt = f["boxes"]
    tracks = TrackQueries(torch.randn(2, cfg.model.d_model), gt[:2].clone())
    with torch.no_grad():
        enc = model.encode(f["image"][None])
        plain = model.decode_frame(enc, 0, tracks)
        outs = [
            model.decode_frame(
                enc,
                0,
                tracks,
                make_denoising_queries(
                    gt, "motion", cfg.dn, cfg.model.image_wh, torch.Generator().manual_seed(s)
                ),
            )
            for s in (0, 1)
        ]
    for out in outs:
        assert out.dn_boxes is not None and out.dn_boxes.shape[1] == cfg.dn.num_groups * 3
        torch.testing.assert_close(out.logits, plain.logits, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(out.boxes, plain.boxes, atol=1e-5, rtol=1e-5)
    assert plain.dn_boxes is None
    assert outs[0].logits.shape[1] == cfg.model.num_det_queries + 2  # dn outputs split off
