"""Fit the learned association scores (run time v1.4) on a validation split.

A tracker that reports detections (``RuntimeConfig.report_detections``) makes two pairing
decisions per frame: which live track takes which detection (*matching*)
and which birth takes which remembered lost id back (*revival*). This module runs a checkpoint
over validation sequences under its own run time, records every pair it decided between
(:attr:`JitTrackTracker.match_log`, :attr:`JitTrackTracker.revival_log`), labels each pair from
the ground truth (boxes matched to ground-truth people one to one at IoU ≥ 0.5 per frame; a
track or lost track is the person its last reported box matched), and fits a logistic
regression of "same person" on the pair's features
(by default every feature of :data:`~jitgym.tracking.model.config.MATCH_FEATURE_CATALOGUE` /
:data:`~jitgym.tracking.model.config.REVIVAL_FEATURE_CATALOGUE`; the velocity features need the
run time's ``velocity_gain``, which ``runtime_changes`` can set, the embedding distance a
checkpoint with an appearance head). The stored threshold is the one with most correct minus
wrong pairings when the pairs of a frame are matched one to one (Hungarian) as the run time
does; ``jitgym track tune`` can refine it. The test split is never read.

``jitgym track fit-association --checkpoint A.pt --checkpoint B.pt --val data/jit_highv/val
--sequences 10 --out-dir runs/assoc`` pools the pairs of every checkpoint (so that they ship
with one run time) and writes ``<out-dir>/<stem>.assoc.pt`` for each, plus
``association.json``.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from jitgym.tracking.data.motchallenge import (
    find_motchallenge_sequences,
    read_motchallenge_sequence,
)
from jitgym.tracking.model.association import association_scores, select_features
from jitgym.tracking.model.box_ops import numpy_iou_cxcywh
from jitgym.tracking.model.config import (
    MATCH_FEATURE_CATALOGUE,
    REVIVAL_FEATURE_CATALOGUE,
    RuntimeConfig,
    check_feature_names,
)
from jitgym.tracking.model.runtime import JitTrackTracker
from jitgym.tracking.shipped import frames_from_sequence

MATCH_IOU = 0.5
"""IoU at which a box is a ground-truth person (the evaluation's threshold)."""


KINDS = {"match": MATCH_FEATURE_CATALOGUE, "revival": REVIVAL_FEATURE_CATALOGUE}
"""The two learned scores and every feature their logs record (the columns of the pairs)."""
FIELD_PREFIX = {"match": "match", "revival": "revive"}
"""Each kind's ``RuntimeConfig`` fields: ``<prefix>_weights``, ``<prefix>_threshold``."""


@dataclass(frozen=True)
class AssociationPairs:
    """Every pair of some pairing decisions, one row each (K rows).

    features: (K, F); same: (K,) bool, both sides are one ground-truth person; known: (K,)
    bool, both sides matched a ground-truth person (the rest are not fitted on); group: (K,)
    int, the decision the pair belongs to (pairs of one group are matched one to one); a / b:
    (K,) int, the pair's two sides within the group (track and detection, or birth and lost
    track).
    """

    features: np.ndarray
    same: np.ndarray
    known: np.ndarray
    group: np.ndarray
    a: np.ndarray
    b: np.ndarray

    def __len__(self) -> int:
        return int(self.same.shape[0])

    @staticmethod
    def empty(n_features: int) -> AssociationPairs:
        """No pairs (of ``n_features`` features)."""
        ints = np.zeros(0, dtype=np.int64)
        flags = np.zeros(0, dtype=bool)
        return AssociationPairs(np.zeros((0, n_features)), flags, flags, ints, ints, ints)

    @staticmethod
    def concatenate(parts: Sequence[AssociationPairs], n_features: int) -> AssociationPairs:
        """One set from several (of ``n_features`` features), their groups kept apart."""
        fields = {f.name: [] for f in dataclasses.fields(AssociationPairs)}
        offset = 0
        for part in parts:
            for name in fields:
                value = getattr(part, name)
                fields[name].append(value + offset if name == "group" else value)
            offset += int(part.group.max()) + 1 if len(part) else 0
        if not parts:
            return AssociationPairs.empty(n_features)
        return AssociationPairs(**{k: np.concatenate(v) for k, v in fields.items()})


def all_features(kind: str) -> tuple[str, ...]:
    """Every feature of ``kind``'s catalogue, the bias last (the default fitted set)."""
    return tuple(n for n in KINDS[kind] if n != "bias") + ("bias",)


def match_people(boxes_xywh: np.ndarray, gt_xywh: np.ndarray, gt_ids: np.ndarray) -> np.ndarray:
    """Ground-truth id (N,) of each box (one to one, IoU ≥ :data:`MATCH_IOU`), -1 for none."""
    out = np.full(len(boxes_xywh), -1, dtype=np.int64)
    if len(boxes_xywh) == 0 or len(gt_xywh) == 0:
        return out

    def cxcywh(b: np.ndarray) -> np.ndarray:
        b = np.reshape(b, (-1, 4)).astype(np.float64)
        return np.c_[b[:, :2] + 0.5 * b[:, 2:], b[:, 2:]]

    overlap = numpy_iou_cxcywh(cxcywh(boxes_xywh), cxcywh(gt_xywh))
    rows, cols = linear_sum_assignment(-overlap)
    for r, c in zip(rows, cols, strict=True):
        if overlap[r, c] >= MATCH_IOU:
            out[r] = gt_ids[c]
    return out


def _xywh(cxcywh_norm: np.ndarray, scale: np.ndarray) -> np.ndarray:
    b = np.reshape(cxcywh_norm, (-1, 4)).astype(np.float64) * scale
    return np.c_[b[:, :2] - 0.5 * b[:, 2:], b[:, 2:]]


def collect_pairs(
    tracker: JitTrackTracker, seq_dir: Path, kinds: Iterable[str] = tuple(KINDS)
) -> dict[str, AssociationPairs]:
    """Run ``tracker`` (its own run time) over one sequence and label the pairs of the
    decisions of each of ``kinds``: ``{"match": ..., "revival": ...}``."""
    kinds = list(kinds)
    seq = read_motchallenge_sequence(seq_dir)
    scale = np.array([seq.width, seq.height, seq.width, seq.height], dtype=np.float64)
    tracker.reset()
    tracker.match_log = [] if "match" in kinds else None
    tracker.revival_log = [] if "revival" in kinds else None
    person_of: dict[tuple[int, int], int] = {}  # (track id, frame) -> ground-truth id
    last_seen: dict[int, list[int]] = {}  # track id -> frames it was reported in
    try:
        for t, rgb in enumerate(frames_from_sequence(seq_dir), start=1):
            tracks = tracker.update(rgb)
            boxes = np.array([tr.box_xywh_px for tr in tracks]).reshape(-1, 4)
            people = match_people(boxes, seq.boxes[t], seq.ids[t])
            for tr, g in zip(tracks, people, strict=True):
                person_of[(tr.id, t)] = int(g)
                last_seen.setdefault(tr.id, []).append(t)
        logs = {"match": tracker.match_log, "revival": tracker.revival_log}
    finally:
        tracker.match_log = tracker.revival_log = None

    def person_before(tid: int, t: int) -> int:
        before = [f for f in last_seen.get(tid, []) if f < t]
        return person_of[(tid, before[-1])] if before else -1

    out = {}
    for kind in kinds:
        parts = []
        for g, entry in enumerate(logs[kind]):
            t = entry["frame"]
            if kind == "match":  # features (tracks, detections)
                side_a = [person_before(tid, t) for tid in entry["track_ids"]]
                side_b = match_people(_xywh(entry["boxes"], scale), seq.boxes[t], seq.ids[t])
            else:  # features (births, lost tracks)
                side_a = match_people(_xywh(entry["born"], scale), seq.boxes[t], seq.ids[t])
                side_b = [person_before(tid, t) for tid in entry["lost_ids"]]
            feats = entry["features"]
            pa, pb = np.meshgrid(np.asarray(side_a), np.asarray(side_b), indexing="ij")
            a, b = np.indices(feats.shape[:2])
            parts.append(
                AssociationPairs(
                    features=feats.reshape(-1, feats.shape[-1]).astype(np.float64),
                    same=((pa >= 0) & (pa == pb)).ravel(),
                    known=((pa >= 0) & (pb >= 0)).ravel(),
                    group=np.full(pa.size, g, dtype=np.int64),
                    a=a.ravel().astype(np.int64),
                    b=b.ravel().astype(np.int64),
                )
            )
        # Groups are already numbered across the log: concatenate without renumbering.
        out[kind] = (
            AssociationPairs(
                **{
                    f.name: np.concatenate([getattr(p, f.name) for p in parts])
                    for f in dataclasses.fields(AssociationPairs)
                }
            )
            if parts
            else AssociationPairs.empty(len(KINDS[kind]))
        )
    return out


def _known_examples(pairs: AssociationPairs):
    """Features (K, F) and labels (K,) of the ``known`` pairs as float64 tensors; raises
    unless both same-person and different-person pairs are among them."""
    import torch

    x = torch.as_tensor(pairs.features[pairs.known], dtype=torch.float64)
    y = torch.as_tensor(pairs.same[pairs.known], dtype=torch.float64)
    if len(y) == 0 or y.min() == y.max():
        raise ValueError(
            f"fitting an association score needs both same-person and different-person pairs "
            f"with known people; got {int(y.sum())} same and {int(len(y) - y.sum())} different"
        )
    return x, y


def fit_weights(pairs: AssociationPairs, l2: float = 1e-3) -> np.ndarray:
    """Logistic-regression weights (F,) of ``same`` on the features of the ``known`` pairs
    (L-BFGS on the mean log-loss + ``l2`` ‖w‖²; the last feature is the bias, not penalised)."""
    import torch

    x, y = _known_examples(pairs)
    w = torch.zeros(x.shape[1], dtype=torch.float64, requires_grad=True)
    penalised = torch.ones(x.shape[1], dtype=torch.float64)
    penalised[-1] = 0.0
    opt = torch.optim.LBFGS([w], max_iter=500, line_search_fn="strong_wolfe")

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss = torch.nn.functional.binary_cross_entropy_with_logits(x @ w, y)
        loss = loss + l2 * (penalised * w * w).sum()
        loss.backward()
        return loss

    opt.step(closure)
    return w.detach().numpy()


def fit_network(
    pairs: AssociationPairs,
    hidden: int = 16,
    members: int = 4,
    steps: int = 3000,
    seed: int = 0,
    weight_decay: float = 1e-3,
) -> np.ndarray:
    """Weights of a one-hidden-layer tanh score of ``same`` on the features of the ``known``
    pairs (run time v1.9, :attr:`~.config.RuntimeConfig.revive_hidden`), flat as
    :func:`~.association.association_scores` reads them.

    ``members`` networks of ``hidden`` units each (seeds ``seed``, ``seed + 1``, ...) are
    trained on the standardised features (full batch, Adam 3e-3 with ``weight_decay``,
    ``steps`` steps, mean log-loss) and returned as one network of ``members × hidden``
    units whose output is their mean log-odds: an ensemble, which evens out what one
    random start learns (on validation pairs single networks of 16 and 32 units differed
    by up to 0.9 IDF1)."""
    import torch

    for name, value in (("hidden", hidden), ("members", members), ("steps", steps)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an int >= 1, got {value!r}")
    x, y = _known_examples(pairs)
    mean = x.mean(0)
    scale = x.std(0)
    constant = scale < 1e-6  # e.g. the bias column: fed as 0
    scale = torch.where(constant, torch.ones_like(scale), scale)
    mean = torch.where(constant, x[0], mean)
    z = (x - mean) / scale
    w1s, b1s, w2s, b2s = [], [], [], []
    for member in range(members):
        gen = torch.Generator().manual_seed(seed + member)
        w1 = (torch.randn(hidden, x.shape[1], generator=gen, dtype=torch.float64)
              / np.sqrt(x.shape[1])).requires_grad_()  # fmt: skip
        b1 = torch.zeros(hidden, dtype=torch.float64, requires_grad=True)
        w2 = (torch.randn(hidden, generator=gen, dtype=torch.float64)
              / np.sqrt(hidden)).requires_grad_()  # fmt: skip
        b2 = torch.zeros((), dtype=torch.float64, requires_grad=True)
        opt = torch.optim.Adam([w1, b1, w2, b2], lr=3e-3, weight_decay=weight_decay)
        for _ in range(steps):
            opt.zero_grad()
            logit = torch.tanh(z @ w1.T + b1) @ w2 + b2
            torch.nn.functional.binary_cross_entropy_with_logits(logit, y).backward()
            opt.step()
        w1s.append(w1.detach())
        b1s.append(b1.detach())
        w2s.append(w2.detach() / members)
        b2s.append(b2.detach() / members)
    flat = torch.cat(
        (mean, scale, torch.cat(w1s).flatten(), torch.cat(b1s), torch.cat(w2s),
         torch.stack(b2s).sum()[None])
    )  # fmt: skip
    return flat.numpy()


def pairing_counts(pairs: AssociationPairs, scores: np.ndarray, threshold: float) -> dict[str, int]:
    """Pairings the run time would make with ``scores`` (K,) and ``threshold`` (one to one per
    group, maximising the score): correct (same person), wrong (different people) and unknown
    (a side matched no person)."""
    counts = {"correct": 0, "wrong": 0, "unknown": 0}
    order = np.argsort(pairs.group, kind="stable")
    bounds = np.flatnonzero(np.diff(pairs.group[order])) + 1
    for idx in np.split(order, bounds):
        if idx.size == 0:
            continue
        a, b = pairs.a[idx], pairs.b[idx]
        score = np.full((a.max() + 1, b.max() + 1), -np.inf)
        score[a, b] = scores[idx]
        ok = score > threshold
        rows, cols = linear_sum_assignment(np.where(ok, -score, 1e6))
        where = {(i, j): k for k, i, j in zip(idx, a, b, strict=True)}
        for r, c in zip(rows, cols, strict=True):
            if not ok[r, c]:
                continue
            k = where[(r, c)]
            key = "unknown" if not pairs.known[k] else "correct" if pairs.same[k] else "wrong"
            counts[key] += 1
    return counts


def choose_threshold(
    pairs: AssociationPairs, scores: np.ndarray, candidates: Iterable[float]
) -> tuple[float, list[dict]]:
    """The candidate threshold with most correct minus wrong pairings, and every row."""
    rows = [{"threshold": float(c), **pairing_counts(pairs, scores, c)} for c in candidates]
    if not rows:
        raise ValueError("choose_threshold needs at least one candidate threshold")
    best = max(rows, key=lambda r: (r["correct"] - r["wrong"], -r["wrong"]))
    return best["threshold"], rows


THRESHOLDS = (-3.0, -2.5, -2.0, -1.5, -1.0, -0.5, 0.0, 0.5, 1.0)
"""Thresholds (log-odds) :func:`fit_association` chooses from."""


def hand_rule_scores(kind: str, pairs: AssociationPairs, runtime: RuntimeConfig) -> np.ndarray:
    """Scores (K,) with which :func:`pairing_counts` at threshold 0 makes the hand rule's
    pairings of ``runtime`` for ``kind``: the matching's IoU blend gated at ``confirm_iou``
    (the run time drops below-gate pairs after its Hungarian, this before it: they differ
    where a gated pair displaces another), or the revival's gates on IoU, distance and colour
    with cost distance − IoU + colour (the same decisions)."""
    names = KINDS[kind]
    f = {name: pairs.features[:, k] for k, name in enumerate(names)}
    if kind == "match":
        w = runtime.seen_weight
        blend = (1 - w) * f["iou_predicted"] + w * f["iou_seen"]
        return np.where(blend >= runtime.confirm_iou, 1.0 + blend, -np.inf)
    ok = f["iou"] >= runtime.revive_iou
    cost = -f["iou"]
    if runtime.revive_distance > 0:
        ok |= f["distance"] < runtime.revive_distance
        cost = f["distance"] - f["iou"]
    if runtime.revive_colour > 0:
        ok &= f["colour"] < runtime.revive_colour
        cost = cost + f["colour"]
    return np.where(ok, 1e3 - cost, -np.inf)


def as_run_scores(
    kind: str, pairs: AssociationPairs, runtime: RuntimeConfig
) -> tuple[np.ndarray, float]:
    """Scores (K,) and threshold with which :func:`pairing_counts` makes ``runtime``'s own
    pairings for ``kind``: its learned score where it has weights, else its hand rule
    (:func:`hand_rule_scores`)."""
    prefix = FIELD_PREFIX[kind]
    weights = getattr(runtime, f"{prefix}_weights")
    if not weights:
        return hand_rule_scores(kind, pairs, runtime), 0.0
    names = getattr(runtime, f"{prefix}_feature_names")
    chosen = select_features(pairs.features, names, KINDS[kind])
    hidden = runtime.revive_hidden if kind == "revival" else 0
    scores = association_scores(chosen, weights, hidden)
    return scores, getattr(runtime, f"{prefix}_threshold")


def fit_association(
    checkpoints: Sequence[str | Path],
    val_root: str | Path,
    out_dir: str | Path,
    max_sequences: int | None = 10,
    threads: int = 1,
    kinds: Sequence[str] = ("match", "revival"),
    runtime_changes: dict | None = None,
    feature_names: dict[str, Sequence[str]] | None = None,
    revive_hidden: int = 0,
    revive_members: int = 4,
) -> dict:
    """Collect the pairs of every checkpoint (under its own run time, with ``runtime_changes``
    applied, e.g. ``{"velocity_gain": 0.3}``) on ``val_root``, fit one score per kind on all of
    them over ``feature_names[kind]`` (default: :func:`all_features`; the revival score a
    logistic one, or with ``revive_hidden`` > 0 the :func:`fit_network` ensemble of
    ``revive_members`` networks of that many units), and save
    ``<out_dir>/<stem>.assoc.pt`` per checkpoint with the changes and the scores in its run
    time. Returns the summary written to ``<out_dir>/association.json``."""
    import torch

    from jitgym.tracking.model.checkpoint import load_checkpoint, save_checkpoint

    if not checkpoints:
        raise ValueError("fit_association needs at least one checkpoint")
    for name, value, low in (
        ("revive_hidden", revive_hidden, 0),
        ("revive_members", revive_members, 1),
    ):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(
                f"{name} must be an int >= {low} (revive_hidden 0: logistic), got {value!r}"
            )
    bad = sorted(set(kinds) - set(KINDS)) or ([] if kinds else ["(none)"])
    if bad:
        raise ValueError(f"unknown association kinds {bad}; accepted: {sorted(KINDS)}")
    torch.set_num_threads(threads)
    val_root = Path(val_root)
    dirs = find_motchallenge_sequences(val_root)[:max_sequences]
    loaded = [load_checkpoint(Path(c)) for c in checkpoints]
    names = {
        k: check_feature_names(
            f"{k} features ", list((feature_names or {}).get(k, all_features(k))), KINDS[k]
        )
        for k in kinds
    }
    for ckpt, item in zip(checkpoints, loaded, strict=True):
        model = item.model
        model.config = model.config.replace(
            runtime=dataclasses.replace(model.config.runtime, **(runtime_changes or {}))
        )
        rt = model.config.runtime
        if not rt.report_detections or rt.revive_frames == 0:
            raise ValueError(
                f"{ckpt}: its run time must report detections and keep lost tracks "
                f"(report_detections=True, revive_frames > 0), got report_detections="
                f"{rt.report_detections}, revive_frames={rt.revive_frames}"
            )
    mine: list[dict[str, AssociationPairs]] = []
    for item in loaded:
        tracker = JitTrackTracker(item.model)
        per_seq = [collect_pairs(tracker, d, kinds) for d in dirs]
        mine.append(
            {k: AssociationPairs.concatenate([p[k] for p in per_seq], len(KINDS[k])) for k in kinds}
        )
    summary: dict = {
        "val": str(val_root),
        "sequences": [d.name for d in dirs],
        "runtime_changes": dict(runtime_changes or {}),
        "kinds": {},
    }
    fitted: dict[str, tuple[np.ndarray, float]] = {}
    for kind in kinds:
        pairs = AssociationPairs.concatenate([m[kind] for m in mine], len(KINDS[kind]))
        pairs = dataclasses.replace(
            pairs, features=select_features(pairs.features, names[kind], KINDS[kind])
        )
        hidden = revive_hidden * revive_members if kind == "revival" else 0
        if hidden:
            weights = fit_network(pairs, revive_hidden, revive_members)
        else:
            weights = fit_weights(pairs)
        threshold, rows = choose_threshold(
            pairs, association_scores(pairs.features, weights, hidden), THRESHOLDS
        )
        fitted[kind] = (weights, threshold, hidden)
        summary["kinds"][kind] = {
            "features": list(names[kind]),
            "model": f"network {revive_members} x {revive_hidden} tanh" if hidden else "logistic",
            "hidden": hidden,
            "weights": [float(w) for w in weights],
            "threshold": threshold,
            "pairs": len(pairs),
            "known_pairs": int(pairs.known.sum()),
            "same_pairs": int(pairs.same.sum()),
            "thresholds": rows,
            "per_checkpoint": [
                {
                    "checkpoint": str(c),
                    "as_run": pairing_counts(
                        m[kind], *as_run_scores(kind, m[kind], item.model.config.runtime)
                    ),
                    "fitted": pairing_counts(
                        m[kind],
                        association_scores(
                            select_features(m[kind].features, names[kind], KINDS[kind]),
                            weights,
                            hidden,
                        ),
                        threshold,
                    ),
                }
                for c, item, m in zip(checkpoints, loaded, mine, strict=True)
            ],
        }
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summary["out"] = []
    for ckpt, item in zip(checkpoints, loaded, strict=True):
        model = item.model
        change = {}
        for kind, (weights, threshold, hidden) in fitted.items():
            change[f"{FIELD_PREFIX[kind]}_weights"] = tuple(weights)
            change[f"{FIELD_PREFIX[kind]}_threshold"] = threshold
            change[f"{FIELD_PREFIX[kind]}_feature_names"] = names[kind]
            if kind == "revival":
                change["revive_hidden"] = hidden
        model.config = model.config.replace(
            runtime=dataclasses.replace(model.config.runtime, **change)
        )
        target = out_dir / f"{Path(ckpt).stem}.assoc.pt"
        fit_meta = {
            "val": str(val_root),
            "sequences": len(dirs),
            "kinds": sorted(fitted),
            "checkpoints": [str(c) for c in checkpoints],
            "runtime_changes": dict(runtime_changes or {}),
            "revive_hidden": revive_hidden,
            "revive_members": revive_members,
        }
        save_checkpoint(target, model, meta={**item.meta, "association_fit": fit_meta})
        summary["out"].append(str(target))
    (out_dir / "association.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    return summary
