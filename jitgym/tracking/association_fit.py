"""Fit the revival network on a validation split.

:class:`~jitgym.tracking.model.runtime.DetectionRuleTracker` gives a birth the id of a
remembered lost track where a small network scores the pair above its threshold
(:attr:`~jitgym.tracking.model.config.DetectionRuleConfig.revive_weights`). This module runs a
checkpoint over validation sequences under its own run time, records every (birth, lost track)
pair it decided between through the tracker's observer (:class:`~.model.runtime.FrameEvent`),
labels each pair from the ground truth (boxes matched to ground-truth people one to one at
IoU ≥ 0.5 per frame; a lost track is the person its last reported box matched), and fits an
ensemble of one-hidden-layer tanh networks of "same person" on the pairs' features (by default
every feature of :data:`~jitgym.tracking.model.config.REVIVAL_FEATURE_CATALOGUE`; the velocity
features need the run time's ``velocity_gain``, which ``runtime_changes`` can set, the
embedding distance a checkpoint with an appearance head). The stored threshold is the one
with most correct minus wrong pairings when the pairs of a frame are matched one to one
(Hungarian) as the run time does. The test split is never read.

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
from jitgym.tracking.model.config import (
    REVIVAL_FEATURE_CATALOGUE,
    DetectionRuleConfig,
    check_feature_names,
    replace_runtime,
)
from jitgym.tracking.model.runtime import DetectionRuleTracker, FrameEvent
from jitgym.tracking.shipped import frames_from_sequence
from jitgym.types import iou_cxcywh

MATCH_IOU = 0.5
"""IoU at which a box is a ground-truth person (the evaluation's threshold)."""


@dataclass(frozen=True)
class AssociationPairs:
    """Every pair of some pairing decisions, one row each (K rows).

    features: (K, F); same: (K,) bool, both sides are one ground-truth person; known: (K,)
    bool, both sides matched a ground-truth person (the rest are not fitted on); group: (K,)
    int, the decision the pair belongs to (pairs of one group are matched one to one); a / b:
    (K,) int, the pair's two sides within the group (birth and lost track).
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


def all_features() -> tuple[str, ...]:
    """Every revival feature, the bias last (the default fitted set)."""
    return tuple(n for n in REVIVAL_FEATURE_CATALOGUE if n != "bias") + ("bias",)


def match_people(boxes_xywh: np.ndarray, gt_xywh: np.ndarray, gt_ids: np.ndarray) -> np.ndarray:
    """Ground-truth id (N,) of each box (one to one, IoU ≥ :data:`MATCH_IOU`), -1 for none."""
    out = np.full(len(boxes_xywh), -1, dtype=np.int64)
    if len(boxes_xywh) == 0 or len(gt_xywh) == 0:
        return out

    def cxcywh(b: np.ndarray) -> np.ndarray:
        b = np.reshape(b, (-1, 4)).astype(np.float64)
        return np.c_[b[:, :2] + 0.5 * b[:, 2:], b[:, 2:]]

    overlap = iou_cxcywh(cxcywh(boxes_xywh), cxcywh(gt_xywh))
    rows, cols = linear_sum_assignment(-overlap)
    for r, c in zip(rows, cols, strict=True):
        if overlap[r, c] >= MATCH_IOU:
            out[r] = gt_ids[c]
    return out


def _xywh(cxcywh_norm: np.ndarray, scale: np.ndarray) -> np.ndarray:
    b = np.reshape(cxcywh_norm, (-1, 4)).astype(np.float64) * scale
    return np.c_[b[:, :2] - 0.5 * b[:, 2:], b[:, 2:]]


def collect_pairs(tracker: DetectionRuleTracker, seq_dir: Path) -> AssociationPairs:
    """Run ``tracker`` (its own run time) over one sequence and label the (birth, lost track)
    pairs of its revival decisions."""
    seq = read_motchallenge_sequence(seq_dir)
    scale = np.array([seq.width, seq.height, seq.width, seq.height], dtype=np.float64)
    tracker.reset()
    events: list[FrameEvent] = []
    tracker.observer = lambda event: events.append(event) if event.revival is not None else None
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
    finally:
        tracker.observer = None

    def person_before(tid: int, t: int) -> int:
        before = [f for f in last_seen.get(tid, []) if f < t]
        return person_of[(tid, before[-1])] if before else -1

    parts = []
    for g, event in enumerate(events):
        t, pairs = event.frame, event.revival
        side_a = match_people(_xywh(pairs.born, scale), seq.boxes[t], seq.ids[t])
        side_b = [person_before(tid, t) for tid in pairs.lost_ids]
        feats = pairs.features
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
    if not parts:
        return AssociationPairs.empty(len(REVIVAL_FEATURE_CATALOGUE))
    # Groups are already numbered across the events: concatenate without renumbering.
    return AssociationPairs(
        **{
            f.name: np.concatenate([getattr(p, f.name) for p in parts])
            for f in dataclasses.fields(AssociationPairs)
        }
    )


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


def fit_network(
    pairs: AssociationPairs,
    hidden: int = 16,
    members: int = 4,
    steps: int = 3000,
    seed: int = 0,
    weight_decay: float = 1e-3,
) -> np.ndarray:
    """Weights of a one-hidden-layer tanh score of ``same`` on the features of the ``known``
    pairs, flat as :func:`~.association.association_scores` reads them.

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


def as_run_scores(
    pairs: AssociationPairs, runtime: DetectionRuleConfig
) -> tuple[np.ndarray, float] | None:
    """Scores (K,) and threshold with which :func:`pairing_counts` makes ``runtime``'s own
    revivals (None: it has no revival network)."""
    if not runtime.revive_weights:
        return None
    names = runtime.revive_feature_names
    chosen = select_features(pairs.features, names, REVIVAL_FEATURE_CATALOGUE)
    scores = association_scores(chosen, runtime.revive_weights, runtime.revive_hidden)
    return scores, runtime.revive_threshold


def fit_association(
    checkpoints: Sequence[str | Path],
    val_root: str | Path,
    out_dir: str | Path,
    max_sequences: int | None = 10,
    threads: int = 1,
    runtime_changes: dict | None = None,
    feature_names: Sequence[str] | None = None,
    revive_hidden: int = 16,
    revive_members: int = 4,
) -> dict:
    """Collect the revival pairs of every checkpoint (under its own run time, with
    ``runtime_changes`` applied, e.g. ``{"velocity_gain": 0.3}``) on ``val_root``, fit one
    :func:`fit_network` ensemble of ``revive_members`` networks of ``revive_hidden`` units on
    all of them over ``feature_names`` (default: :func:`all_features`), and save
    ``<out_dir>/<stem>.assoc.pt`` per checkpoint with the changes and the network in its run
    time. Returns the summary written to ``<out_dir>/association.json``."""
    import torch

    from jitgym.tracking.model.checkpoint import load_checkpoint, save_checkpoint

    if not checkpoints:
        raise ValueError("fit_association needs at least one checkpoint")
    for name, value in (("revive_hidden", revive_hidden), ("revive_members", revive_members)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an int >= 1, got {value!r}")
    torch.set_num_threads(threads)
    val_root = Path(val_root)
    dirs = find_motchallenge_sequences(val_root)[:max_sequences]
    loaded = [load_checkpoint(Path(c)) for c in checkpoints]
    names = check_feature_names(
        "revival features ", list(feature_names or all_features()), REVIVAL_FEATURE_CATALOGUE
    )
    for ckpt, item in zip(checkpoints, loaded, strict=True):
        model = item.model
        rt = model.config.runtime
        if not isinstance(rt, DetectionRuleConfig):
            raise ValueError(
                f"{ckpt}: its run time must be the detection-reporting rule with a lost-track "
                f"memory (DetectionRuleConfig, revive_frames > 0), got {type(rt).__name__}"
            )
        rt = replace_runtime(rt, **(runtime_changes or {}))
        if rt.revive_frames == 0:
            raise ValueError(f"{ckpt}: its run time keeps no lost tracks (revive_frames=0)")
        model.config = model.config.replace(runtime=rt)
    mine: list[AssociationPairs] = []
    for item in loaded:
        tracker = DetectionRuleTracker(item.model)
        per_seq = [collect_pairs(tracker, d) for d in dirs]
        mine.append(AssociationPairs.concatenate(per_seq, len(REVIVAL_FEATURE_CATALOGUE)))
    pairs = AssociationPairs.concatenate(mine, len(REVIVAL_FEATURE_CATALOGUE))
    pairs = dataclasses.replace(
        pairs, features=select_features(pairs.features, names, REVIVAL_FEATURE_CATALOGUE)
    )
    hidden = revive_hidden * revive_members
    weights = fit_network(pairs, revive_hidden, revive_members)
    threshold, rows = choose_threshold(
        pairs, association_scores(pairs.features, weights, hidden), THRESHOLDS
    )

    def fitted_counts(m: AssociationPairs) -> dict[str, int]:
        chosen = select_features(m.features, names, REVIVAL_FEATURE_CATALOGUE)
        return pairing_counts(m, association_scores(chosen, weights, hidden), threshold)

    per_checkpoint = []
    for c, item, m in zip(checkpoints, loaded, mine, strict=True):
        run = as_run_scores(m, item.model.config.runtime)
        per_checkpoint.append({
            "checkpoint": str(c),
            "as_run": pairing_counts(m, *run) if run is not None else None,
            "fitted": fitted_counts(m),
        })  # fmt: skip
    summary: dict = {
        "val": str(val_root),
        "sequences": [d.name for d in dirs],
        "runtime_changes": dict(runtime_changes or {}),
        "revival": {
            "features": list(names),
            "model": f"network {revive_members} x {revive_hidden} tanh",
            "hidden": hidden,
            "weights": [float(w) for w in weights],
            "threshold": threshold,
            "pairs": len(pairs),
            "known_pairs": int(pairs.known.sum()),
            "same_pairs": int(pairs.same.sum()),
            "thresholds": rows,
            "per_checkpoint": per_checkpoint,
        },
    }
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summary["out"] = []
    change = {
        "revive_weights": tuple(weights),
        "revive_threshold": threshold,
        "revive_feature_names": names,
        "revive_hidden": hidden,
    }
    for ckpt, item in zip(checkpoints, loaded, strict=True):
        model = item.model
        model.config = model.config.replace(runtime=replace_runtime(model.config.runtime, **change))
        target = out_dir / f"{Path(ckpt).stem}.assoc.pt"
        fit_meta = {
            "val": str(val_root),
            "sequences": len(dirs),
            "checkpoints": [str(c) for c in checkpoints],
            "runtime_changes": dict(runtime_changes or {}),
            "revive_hidden": revive_hidden,
            "revive_members": revive_members,
        }
        save_checkpoint(target, model, meta={**item.meta, "association_fit": fit_meta})
        summary["out"].append(str(target))
    (out_dir / "association.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    return summary
