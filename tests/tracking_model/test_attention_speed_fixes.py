"""The run-time speed fixes change no result: the floored spatial-prior bias and the allocator
setting."""

from __future__ import annotations

import ctypes.util

import pytest
import torch

from jitgym.tracking.model import allocator
from jitgym.tracking.model.layers import CrossAttentionBias, MemoryProjection, PointerCrossAttention


def _bias_module() -> CrossAttentionBias:
    torch.manual_seed(0)
    return CrossAttentionBias(4, [(18, 32), (9, 16)], (1 / 32, 1 / 18), True, True)


def test_bias_is_floored_and_unchanged_near_the_box() -> None:
    module = _bias_module()
    boxes = torch.tensor([[[0.5, 0.5, 0.03, 0.08], [0.1, 0.9, 0.02, 0.05]]])
    heat = torch.rand(1, 18 * 32 + 9 * 16)
    bias = module(boxes, heat)
    assert bias.shape == (1, 4, 2, 18 * 32 + 9 * 16)
    assert bias.min().item() == pytest.approx(-module.BIAS_FLOOR)
    # The unfloored value: Gaussian term plus heat guidance, by hand.
    coef = -0.5 * torch.exp(-2.0 * module.log_scale)[None, :, None, None]
    raw = coef * module.distance(boxes)[:, None] + (
        module.heat_gain[None, :, None, None] * torch.log(heat + 0.01)[:, None, None, :]
    )
    assert raw.min().item() < -500  # far tokens would reach the subnormal range
    keep = raw > -module.BIAS_FLOOR
    assert keep.float().mean() > 0.05
    assert torch.equal(bias[keep], raw[keep])


def test_floored_attention_equals_the_unfloored_one() -> None:
    module = _bias_module()
    torch.manual_seed(1)
    s = 18 * 32 + 9 * 16
    proj, attn = MemoryProjection(96, 4), PointerCrossAttention(96, 4)
    kv = proj(torch.randn(1, s, 96), torch.randn(1, s, 96), torch.rand(s, 2))
    boxes = torch.rand(1, 20, 4) * torch.tensor([1.0, 1.0, 0.1, 0.2])
    heat = torch.rand(1, s)
    floored = module(boxes, heat)
    coef = -0.5 * torch.exp(-2.0 * module.log_scale)[None, :, None, None]
    raw = coef * module.distance(boxes)[:, None] + (
        module.heat_gain[None, :, None, None] * torch.log(heat + 0.01)[:, None, None, :]
    )
    assert not torch.equal(floored, raw)
    q = torch.randn(1, 20, 96)
    with torch.no_grad():
        out_f, exp_f = attn(q, kv, floored)
        out_r, exp_r = attn(q, kv, raw)
    assert torch.allclose(out_f, out_r, atol=1e-6) and torch.allclose(exp_f, exp_r, atol=1e-6)


@pytest.fixture()
def fresh_allocator(monkeypatch):
    monkeypatch.setattr(allocator, "_done", None)
    yield
    monkeypatch.setattr(allocator, "_done", None)


def test_allocator_tuning_honours_the_opt_out(fresh_allocator, monkeypatch) -> None:
    monkeypatch.setenv("JITGYM_MALLOC_TUNING", "0")
    assert allocator.keep_freed_memory() is False
    assert allocator.keep_freed_memory() is False  # once per process: the first answer stays


def test_allocator_tuning_applies_on_glibc(fresh_allocator, monkeypatch) -> None:
    monkeypatch.delenv("JITGYM_MALLOC_TUNING", raising=False)
    libc = ctypes.util.find_library("c")
    has_mallopt = bool(libc) and hasattr(ctypes.CDLL(libc), "mallopt")
    assert allocator.keep_freed_memory() is has_mallopt


def test_allocator_tuning_rejects_bad_thresholds(fresh_allocator) -> None:
    with pytest.raises(ValueError, match="mmap_mb=64"):
        allocator.keep_freed_memory(trim_mb=128, mmap_mb=64)
    with pytest.raises(ValueError, match="trim_mb=8"):
        allocator.keep_freed_memory(trim_mb=8, mmap_mb=16)
