"""Paired comparison of two trackers on the same sequences, with bootstrap intervals.

A difference of a few tenths of MOTA between two trackers on 20 test sequences may be the
sequences, not the trackers. :func:`paired_bootstrap` answers how much: it draws the scored
sequences with replacement (the same draw for both trackers, so the comparison stays paired),
recombines each draw with TrackEval's own ``combine_sequences`` (HOTA, CLEAR, Identity), and
reports, per metric, the difference ``a − b`` on all sequences, its percentile interval over
the draws, and the fraction of draws in which ``a`` is the better one (ties count half).

The high-shake row uses the frames' camera shake: each draw counts ID switches per 1,000
ground-truth boxes in the frames above the upper bin edge of the full analysis (the edges are
fixed from all sequences, as in :func:`~jitgym.tracking.evaluation.evaluate`, so every draw
bins the same frames).

What the intervals cover: which sequences a test split happens to hold. They say nothing of
training noise (a second training seed of either tracker can move the numbers further).

``jitgym track compare --gt DIR --pred A --pred B --json`` prints the table and the summary.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numpy as np

from jitgym.tracking.evaluation import TrackingResults, TrackingScores, _json_safe, trackeval

__all__ = [
    "BOOTSTRAP_METRICS",
    "MetricComparison",
    "TrackerComparison",
    "format_comparison_table",
    "paired_bootstrap",
]

BOOTSTRAP_METRICS: Mapping[str, bool] = {
    "hota": True,
    "mota": True,
    "idf1": True,
    "id_switches": False,
    "false_positives": False,
    "false_negatives": False,
}
"""Metrics compared (a :class:`~jitgym.tracking.evaluation.TrackingScores` field) → whether
higher is better. The high-shake row, ``high_shake_ids_per_1000``, is added when both results
have a jitter analysis (lower is better)."""

HIGH_SHAKE = "high_shake_ids_per_1000"


@dataclass(frozen=True)
class MetricComparison:
    """One metric of a :class:`TrackerComparison`.

    Attributes:
        metric: The metric's name.
        higher_is_better: Whether a larger value is the better one.
        a: The metric of tracker ``a`` on all the sequences.
        b: The metric of tracker ``b`` on all the sequences.
        difference: ``a − b``.
        low: Lower end of the percentile interval of ``a − b`` over the draws.
        high: Upper end of that interval.
        a_better: Fraction of draws in which ``a`` is better (ties count half).
    """

    metric: str
    higher_is_better: bool
    a: float
    b: float
    difference: float
    low: float
    high: float
    a_better: float


@dataclass(frozen=True)
class TrackerComparison:
    """What :func:`paired_bootstrap` measured.

    Attributes:
        names: The two trackers' names, ``(a, b)``.
        sequences: The sequences drawn from.
        resamples: Number of draws.
        confidence: Coverage of the intervals.
        seed: Seed of the draws.
        metrics: One row per metric.
    """

    names: tuple[str, str]
    sequences: tuple[str, ...]
    resamples: int
    confidence: float
    seed: int
    metrics: tuple[MetricComparison, ...]

    def metric(self, name: str) -> MetricComparison:
        """The row of ``name``; KeyError naming the rows there are."""
        for row in self.metrics:
            if row.metric == name:
                return row
        raise KeyError(f"no metric {name!r}; rows: {[r.metric for r in self.metrics]}")

    def to_dict(self) -> dict:
        """JSON-ready summary (NaN becomes None)."""
        return _json_safe(
            {
                "names": list(self.names),
                "sequences": list(self.sequences),
                "resamples": self.resamples,
                "confidence": self.confidence,
                "seed": self.seed,
                "metrics": [asdict(m) for m in self.metrics],
            }
        )


def _check_pair(a: TrackingResults, b: TrackingResults) -> list[str]:
    names = list(a.per_sequence)
    if set(names) != set(b.per_sequence):
        only_a = sorted(set(names) - set(b.per_sequence))
        only_b = sorted(set(b.per_sequence) - set(names))
        raise ValueError(
            f"the two results must score the same sequences; only in a: {only_a}, only in b: "
            f"{only_b}"
        )
    for name in names:
        if name not in a.trackeval or name not in b.trackeval:
            raise ValueError(
                f"sequence {name} has no TrackEval per-sequence results; pass results of "
                "jitgym.tracking.evaluation.evaluate"
            )
        if a.per_sequence[name].gt_boxes != b.per_sequence[name].gt_boxes:
            raise ValueError(
                f"sequence {name} has {a.per_sequence[name].gt_boxes} scored ground-truth boxes "
                f"in a and {b.per_sequence[name].gt_boxes} in b: not the same ground truth or "
                "settings"
            )
    if a.config != b.config:
        raise ValueError(
            f"the two results were scored with different settings: {a.config} vs {b.config}"
        )
    return names


def _trackeval_metrics() -> dict:
    """TrackEval's metric objects by result key (only their ``combine_sequences`` is used)."""
    return {
        "HOTA": trackeval.metrics.HOTA(),
        "CLEAR": trackeval.metrics.CLEAR({"PRINT_CONFIG": False}),
        "Identity": trackeval.metrics.Identity({"PRINT_CONFIG": False}),
    }


def _combined(
    results: TrackingResults, names: list[str], draw: np.ndarray, metrics: dict
) -> TrackingScores:
    """Scores of the sequences ``names[draw]`` (repeats kept) through TrackEval's combine."""
    picked = [results.trackeval[names[i]] for i in draw]
    parts = {
        key: metric.combine_sequences({f"{k}": r[key] for k, r in enumerate(picked)})
        for key, metric in metrics.items()
    }
    return TrackingScores.from_trackeval(parts["HOTA"], parts["CLEAR"], parts["Identity"])


def _high_shake_counts(results: TrackingResults, names: list[str]) -> np.ndarray | None:
    """(S, 2) ground-truth boxes and ID switches per sequence in the frames above the upper
    shake edge of ``results.jitter``; None without a jitter analysis."""
    jitter = results.jitter
    if jitter is None:
        return None
    measure, upper = jitter.measure, jitter.edges[1]
    counts = np.zeros((len(names), 2), dtype=np.int64)
    for i, name in enumerate(names):
        stats = results.frame_stats[name]
        shake = stats.shake(measure)  # type: ignore[arg-type]
        if shake is None:
            raise ValueError(
                f"sequence {name} has no shake data while others do; the high-shake row needs "
                "every sequence's shake.txt"
            )
        high = shake > upper
        counts[i] = stats.gt_boxes[high].sum(), stats.id_switches[high].sum()
    return counts


def paired_bootstrap(
    a: TrackingResults,
    b: TrackingResults,
    *,
    resamples: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
    names: tuple[str, str] = ("a", "b"),
) -> TrackerComparison:
    """Compare ``a`` and ``b`` (results of :func:`~jitgym.tracking.evaluation.evaluate` on the
    same sequences and ground truth) by a paired bootstrap over the sequences; see the module
    notes.

    Raises:
        ValueError: ``resamples`` not an int ≥ 100, ``confidence`` outside (0, 1), fewer than
            two sequences, or results that do not score the same sequences with the same
            ground truth and settings.
    """
    if isinstance(resamples, bool) or not isinstance(resamples, int) or resamples < 100:
        raise ValueError(f"resamples must be an int >= 100, got {resamples!r}")
    if not (isinstance(confidence, float | int) and 0.0 < confidence < 1.0):
        raise ValueError(f"confidence must be a number in (0, 1), got {confidence!r}")
    seq_names = _check_pair(a, b)
    if len(seq_names) < 2:
        raise ValueError(f"a bootstrap over sequences needs >= 2 sequences, got {seq_names}")
    rng = np.random.default_rng(seed)
    draws = rng.integers(len(seq_names), size=(resamples, len(seq_names)))

    combiners = _trackeval_metrics()
    metrics = dict(BOOTSTRAP_METRICS)
    shake_a, shake_b = _high_shake_counts(a, seq_names), _high_shake_counts(b, seq_names)
    with_shake = shake_a is not None and shake_b is not None
    if with_shake:
        if a.jitter.edges != b.jitter.edges:  # type: ignore[union-attr]
            raise ValueError(
                f"the two jitter analyses bin at different edges ({a.jitter.edges} vs "  # type: ignore[union-attr]
                f"{b.jitter.edges}); score both with the same ground truth and settings"  # type: ignore[union-attr]
            )
        metrics[HIGH_SHAKE] = False

    def values(results: TrackingResults, counts: np.ndarray | None, draw: np.ndarray) -> dict:
        scores = _combined(results, seq_names, draw, combiners)
        out = {m: float(getattr(scores, m)) for m in BOOTSTRAP_METRICS}
        if with_shake:
            boxes, switches = counts[draw].sum(0)  # type: ignore[index]
            out[HIGH_SHAKE] = 1000.0 * switches / boxes if boxes else math.nan
        return out

    everything = np.arange(len(seq_names))
    full_a, full_b = values(a, shake_a, everything), values(b, shake_b, everything)
    diffs = {m: np.empty(resamples) for m in metrics}
    for r, draw in enumerate(draws):
        va, vb = values(a, shake_a, draw), values(b, shake_b, draw)
        for m in metrics:
            diffs[m][r] = va[m] - vb[m]

    tail = 100.0 * (1.0 - confidence) / 2.0
    rows = []
    for m, higher in metrics.items():
        d = diffs[m][np.isfinite(diffs[m])]
        if d.size == 0:  # e.g. no high-shake boxes in any draw
            low = high = a_better = math.nan
        else:
            low, high = (float(v) for v in np.percentile(d, [tail, 100.0 - tail]))
            better = d > 0 if higher else d < 0
            a_better = float(np.mean(better) + 0.5 * np.mean(d == 0))
        rows.append(
            MetricComparison(
                metric=m,
                higher_is_better=higher,
                a=full_a[m],
                b=full_b[m],
                difference=full_a[m] - full_b[m],
                low=low,
                high=high,
                a_better=a_better,
            )
        )
    return TrackerComparison(
        names=(str(names[0]), str(names[1])),
        sequences=tuple(seq_names),
        resamples=resamples,
        confidence=float(confidence),
        seed=seed,
        metrics=tuple(rows),
    )


def format_comparison_table(comparison: TrackerComparison) -> str:
    """A fixed-width text table of :func:`paired_bootstrap`'s rows."""
    a, b = comparison.names
    pct = round(100 * comparison.confidence)
    interval_title = f"{pct}% interval"
    header = f"{'metric':<24} {a:>12} {b:>12} {'a - b':>8} {interval_title:>18} {'P(a better)':>11}"
    lines = [
        f"paired bootstrap over {len(comparison.sequences)} sequences, {comparison.resamples} "
        f"draws (seed {comparison.seed}); a = {a}, b = {b}",
        header,
    ]
    for m in comparison.metrics:
        interval = f"[{m.low:+.2f}, {m.high:+.2f}]"
        lines.append(
            f"{m.metric:<24} {m.a:12.2f} {m.b:12.2f} {m.difference:+8.2f} {interval:>18} "
            f"{m.a_better:11.3f}"
        )
    return "\n".join(lines)
