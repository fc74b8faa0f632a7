"""Motion-aware rectification: nuclear-norm loss and the rectifier's contract."""

from __future__ import annotations

import numpy as np
import torch

from jitgym.tracking.model.layers import MemoryProjection, grid_centers
from jitgym.tracking.model.mar import MotionRectifier, nuclear_norm_loss


def test_nuclear_norm_equals_the_sum_of_singular_values() -> None:
    rng = np.random.default_rng(0)
    for rows in (1, 2, 7):
        bias = rng.normal(size=(rows, 2)).astype(np.float64)
        expected = np.linalg.svd(bias, compute_uv=False).sum()
        got = nuclear_norm_loss(torch.from_numpy(bias))
        assert abs(float(got) - expected) < 1e-9


def test_nuclear_norm_prefers_a_shared_camera_shift() -> None:
    shared = torch.tensor([[0.1, 0.05]]).repeat(4, 1)  # one global motion: rank 1
    scattered = torch.tensor([[0.1, 0.05], [-0.05, 0.1], [0.1, -0.05], [-0.05, -0.1]])
    assert torch.allclose(shared.norm(), scattered.norm())  # same Frobenius energy
    assert nuclear_norm_loss(shared) < nuclear_norm_loss(scattered)
    torch.testing.assert_close(nuclear_norm_loss(shared), shared.norm())  # rank 1: ‖·‖_* = ‖·‖_F


def test_nuclear_norm_of_no_tracks_is_zero_and_gradients_are_finite() -> None:
    assert float(nuclear_norm_loss(torch.zeros(0, 2))) == 0.0
    bias = torch.zeros(3, 2, requires_grad=True)  # the value at initialisation
    nuclear_norm_loss(bias * 1.0 + torch.tensor([[1e-3, 0.0]])).backward()
    assert bias.grad is not None and bool(torch.isfinite(bias.grad).all())


def test_rectifier_starts_at_zero_bias_and_moves_only_centres() -> None:
    torch.manual_seed(0)
    d, m, hw = 16, 3, (4, 8)
    mar = MotionRectifier(d, num_heads=2, max_offset=0.25, dropout=0.0)
    xy = grid_centers(hw[1], hw[0])
    kv = MemoryProjection(d, 2)(torch.randn(1, 32, d), torch.randn(1, 32, d), xy)
    boxes = torch.rand(1, m, 4) * 0.5 + 0.2
    args = (torch.randn(1, m, d), torch.randn(1, m, d), boxes, kv, torch.rand(1, 32))
    rect, bias = mar(*args)
    assert bias.shape == (1, m, 2)
    assert torch.equal(bias, torch.zeros_like(bias))  # zero-initialised output layer
    torch.testing.assert_close(rect, boxes)
    torch.nn.init.normal_(mar.out[-1].weight)
    rect, bias = mar(*args)
    assert bool((bias.abs() <= 0.25).all()) and bias.abs().sum() > 0
    torch.testing.assert_close(rect[..., 2:], boxes[..., 2:])  # sizes untouched
    torch.testing.assert_close(rect[..., :2], (boxes[..., :2] + bias).clamp(1e-4, 1 - 1e-4))


def test_heatmap_prior_steers_attention_to_the_hot_token() -> None:
    torch.manual_seed(0)
    d, s = 16, 32
    mar = MotionRectifier(d, num_heads=2, max_offset=0.25, dropout=0.0)
    with torch.no_grad():
        mar.heat_gain.fill_(10.0)
    xy = grid_centers(8, 4)
    kv = MemoryProjection(d, 2)(torch.zeros(1, s, d), torch.zeros(1, s, d), xy)
    heat = torch.zeros(1, s)
    heat[0, 13] = 1.0  # the only likely object centre
    _, expected = mar.attn(torch.randn(1, 1, d), kv, mar.spatial_prior(heat))
    torch.testing.assert_close(expected[0, :, 0], xy[13].expand(2, 2), atol=1e-3, rtol=0)
