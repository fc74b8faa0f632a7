"""Semantic query refinement: the dilution formula on hand tensors."""

from __future__ import annotations

import math

import torch

from jitgym.tracking.model.sqr import SemanticQueryRefinement, dilute, dilution_weights


def sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x))


def test_dilution_matches_the_formula_by_hand() -> None:
    q_sem = torch.tensor([[1.0, 0.0], [0.0, 2.0]])
    q_track = torch.tensor([[2.0, 0.0], [0.0, 0.0], [1.0, 1.0]])
    # Q_sem Q_tᵀ = [[2, 0, 1], [0, 0, 2]]; mean over tracks / sqrt(d=2)
    w0 = sigmoid((2 + 0 + 1) / 3 / math.sqrt(2))
    w1 = sigmoid((0 + 0 + 2) / 3 / math.sqrt(2))
    w = dilution_weights(q_sem, q_track)
    torch.testing.assert_close(w, torch.tensor([w0, w1]))
    out, w_again = dilute(q_sem, q_track, strength=0.5)
    expected = torch.tensor([[1.0 - 0.5 * w0, 0.0], [0.0, 2.0 * (1.0 - 0.5 * w1)]])
    torch.testing.assert_close(out, expected)
    torch.testing.assert_close(w_again, w)


def test_no_track_queries_means_no_dilution() -> None:
    q_sem = torch.randn(5, 8)
    out, w = dilute(q_sem, torch.zeros(0, 8), strength=0.9)
    assert torch.equal(w, torch.zeros(5))
    assert torch.equal(out, q_sem)


def test_similar_detection_queries_are_diluted_more() -> None:
    track = torch.tensor([[3.0, 0.0, 0.0, 0.0]])
    q_sem = torch.tensor([[3.0, 0.0, 0.0, 0.0], [0.0, 3.0, 0.0, 0.0], [-3.0, 0.0, 0.0, 0.0]])
    w = dilution_weights(q_sem, track)
    assert w[0] > w[1] > w[2]  # duplicate of the track > unrelated > opposite


def test_module_shapes_and_batch_dims() -> None:
    torch.manual_seed(0)
    from jitgym.tracking.model.layers import MemoryProjection

    d, heads, n, m, s = 16, 2, 6, 3, 10
    sqr = SemanticQueryRefinement(d, heads, strength=0.5, dropout=0.0)
    kv = MemoryProjection(d, heads)(torch.randn(1, s, d), torch.randn(1, s, d), torch.rand(s, 2))
    out, w = sqr(torch.randn(1, n, d), torch.randn(1, n, d), kv, None, torch.randn(1, m, d))
    assert out.shape == (1, n, d) and w.shape == (1, n)
    assert bool(((w > 0) & (w < 1)).all())
