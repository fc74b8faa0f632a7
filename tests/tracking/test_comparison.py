"""Paired bootstrap comparison of two trackers: full-data rows, hand recombination, signs."""

from __future__ import annotations

import dataclasses
import json
from types import MappingProxyType

import numpy as np
import pytest
from test_mot_evaluation import noisy_tracker_output, write_gt_as_results

from jitgym.cli import main
from jitgym.tracking import comparison
from jitgym.tracking.comparison import format_comparison_table, paired_bootstrap
from jitgym.tracking.data.motchallenge import write_mot_results, write_motchallenge_sequence
from jitgym.tracking.evaluation import evaluate


@pytest.fixture(scope="module")
def scored(tmp_path_factory, make_sequence):
    """Four sequences with shake; a perfect tracker, a noisy one, and a second noisy one."""
    root = tmp_path_factory.mktemp("compare")
    gt_dir = root / "gt"
    rng = np.random.default_rng(5)
    for k in range(4):
        seq = make_sequence(f"s{k}", length=30 + 5 * k, num_objects=3)
        write_motchallenge_sequence(seq, gt_dir / seq.name)
        write_gt_as_results(seq, root / "perfect" / f"{seq.name}.txt")
        noisy_tracker_output(seq, rng, root / "noisy" / f"{seq.name}.txt")
        noisy_tracker_output(seq, rng, root / "noisy2" / f"{seq.name}.txt")
    results = {name: evaluate(gt_dir, root / name) for name in ("perfect", "noisy", "noisy2")}
    return root, gt_dir, results


def test_full_data_rows_are_the_combined_scores(scored):
    _, _, results = scored
    a, b = results["noisy"], results["noisy2"]
    out = paired_bootstrap(a, b, resamples=200, names=("n1", "n2"))
    assert out.names == ("n1", "n2") and out.sequences == ("s0", "s1", "s2", "s3")
    for metric in ("hota", "mota", "idf1", "id_switches", "false_positives"):
        row = out.metric(metric)
        assert row.a == pytest.approx(getattr(a.combined, metric))
        assert row.b == pytest.approx(getattr(b.combined, metric))
        assert row.difference == pytest.approx(row.a - row.b)
        assert row.low <= row.high
    shake = out.metric("high_shake_ids_per_1000")
    assert not shake.higher_is_better
    assert shake.a == pytest.approx(a.jitter.bins[2].id_switches_per_1000_gt)
    assert shake.b == pytest.approx(b.jitter.bins[2].id_switches_per_1000_gt)
    json.dumps(out.to_dict())
    assert "high_shake_ids_per_1000" in format_comparison_table(out)
    with pytest.raises(KeyError, match="no metric 'recall'"):
        out.metric("recall")


def test_a_draw_recombines_like_the_clear_sums(scored):
    _, _, results = scored
    noisy = results["noisy"]
    names = list(noisy.per_sequence)
    draw = np.array([2, 2, 0, 3])  # repeats count twice, s1 left out
    combined = comparison._combined(noisy, names, draw, comparison._trackeval_metrics())
    seqs = [noisy.per_sequence[names[i]] for i in draw]
    errors = sum(s.false_negatives + s.false_positives + s.id_switches for s in seqs)
    gt = sum(s.gt_boxes for s in seqs)
    assert combined.mota == pytest.approx(100.0 * (1 - errors / gt))
    assert combined.gt_boxes == gt
    assert combined.id_switches == sum(s.id_switches for s in seqs)


def test_a_clearly_better_tracker_wins_every_draw_and_the_order_flips(scored):
    _, _, results = scored
    better = paired_bootstrap(results["perfect"], results["noisy"], resamples=300, seed=1)
    mota = better.metric("mota")
    assert mota.a == pytest.approx(100.0)
    assert mota.difference > 10 and mota.low > 0 and mota.a_better == 1.0
    ids = better.metric("id_switches")
    assert ids.difference < 0 and ids.high < 0 and ids.a_better == 1.0  # fewer is better
    worse = paired_bootstrap(results["noisy"], results["perfect"], resamples=300, seed=1)
    flipped = worse.metric("mota")
    assert flipped.difference == pytest.approx(-mota.difference)
    assert (flipped.low, flipped.high) == pytest.approx((-mota.high, -mota.low))
    assert flipped.a_better == 0.0


def test_a_tracker_against_itself_ties(scored):
    _, _, results = scored
    out = paired_bootstrap(results["noisy"], results["noisy"], resamples=150)
    for row in out.metrics:
        assert row.difference == 0.0 and row.low == row.high == 0.0
        assert row.a_better == 0.5


def test_bad_input_is_named(scored, tmp_path, make_sequence):
    _, _, results = scored
    a, b = results["noisy"], results["noisy2"]
    with pytest.raises(ValueError, match="resamples must be an int >= 100, got 10"):
        paired_bootstrap(a, b, resamples=10)
    with pytest.raises(ValueError, match=r"confidence must be a number in \(0, 1\), got 1.0"):
        paired_bootstrap(a, b, confidence=1.0)
    fewer = dataclasses.replace(
        b,
        per_sequence=MappingProxyType({k: v for k, v in b.per_sequence.items() if k != "s3"}),
    )
    with pytest.raises(ValueError, match=r"only in a: \['s3'\]"):
        paired_bootstrap(a, fewer)
    bare = dataclasses.replace(b, trackeval=MappingProxyType({}))
    with pytest.raises(ValueError, match="no TrackEval per-sequence results"):
        paired_bootstrap(a, bare)
    # Other ground truth for the same sequence names.
    gt2 = tmp_path / "gt2"
    for k in range(4):
        seq = make_sequence(f"s{k}", length=30 + 5 * k, num_objects=2)
        write_motchallenge_sequence(seq, gt2 / seq.name)
        write_mot_results(tmp_path / "p" / f"{seq.name}.txt", [], [], np.zeros((0, 4)))
    other = evaluate(gt2, tmp_path / "p")
    with pytest.raises(ValueError, match="scored ground-truth boxes"):
        paired_bootstrap(a, other)


def test_compare_command(scored, capsys):
    root, gt_dir, results = scored
    argv = ["track", "compare", "--gt", str(gt_dir), "--pred", str(root / "perfect")]
    argv += ["--pred", str(root / "noisy"), "--resamples", "200", "--json"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["names"] == ["perfect", "noisy"] and out["resamples"] == 200
    mota = next(m for m in out["metrics"] if m["metric"] == "mota")
    assert mota["b"] == pytest.approx(results["noisy"].combined.mota)
    assert mota["a_better"] == 1.0
    assert main(argv[:6]) == 2
    assert "give --pred exactly twice" in capsys.readouterr().err
    assert main([*argv, "--name", "x"]) == 2
    assert "give --name twice" in capsys.readouterr().err
