"""Where a tracker loses people, on a MOTChallenge split.

    .venv/bin/python tools/tracker_diagnostics.py recall  --tracker jittrack --split data/jit_high/val
    .venv/bin/python tools/tracker_diagnostics.py returns --tracker jittrack --split data/jit_high/val

``recall``: per frame, the ground truth matched one to one (Hungarian, IoU ≥ 0.5) to the
track-free pass's detections above several scores and to the reported tracks; prints recall
and precision of each. ``returns``: for every ground-truth person matched in a frame after
frames without a match (a return), whether the reported id is the one it had before, a
new id, or another person's (a swap), by gap length. ``handovers``: every id matched to one
person in a frame and to another in the next; how far apart the two people were (centre
distance in the first one's heights), whether the new holder had a match the frame before and
whether the old holder has one after.

The frame's detections come from the tracker's observer (:class:`FrameEvent`), which changes
nothing the tracker computes.
"""

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from jitgym.tracking.model.config import replace_runtime
from jitgym.tracking.shipped import TRACKER_RULES, frames_from_sequence, load_tracker
from jitgym.types import iou_cxcywh, xywh_to_cxcywh

SCORES = (0.3, 0.45, 0.5, 0.6, 0.7, 0.8)


def matched(gt_xywh: np.ndarray, pred_xywh: np.ndarray, min_iou: float = 0.5) -> dict[int, int]:
    """Ground-truth row → prediction row of a one-to-one IoU matching (IoU ≥ ``min_iou``)."""
    if len(gt_xywh) == 0 or len(pred_xywh) == 0:
        return {}
    overlap = iou_cxcywh(xywh_to_cxcywh(gt_xywh), xywh_to_cxcywh(pred_xywh))
    rows, cols = linear_sum_assignment(-overlap)
    return {int(r): int(c) for r, c in zip(rows, cols, strict=True) if overlap[r, c] >= min_iou}


def _centre(row: np.ndarray) -> np.ndarray:
    """Box centre (x, y) of a MOTChallenge ground-truth row."""
    return row[2:4] + row[4:6] / 2


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("what", choices=("recall", "returns", "handovers"))
    parser.add_argument("--tracker", default="jittrack", help="shipped name or checkpoint")
    parser.add_argument("--split", type=Path, default=Path("data/jit_high/val"))
    parser.add_argument("--sequences", type=int, default=3)
    parser.add_argument("--rule", choices=TRACKER_RULES, default="shipped", help="run time")
    parser.add_argument("--runtime", default="{}", help="JSON of run-time field changes")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    tracker = load_tracker(args.tracker, threads=args.threads, rule=args.rule)
    tracker.runtime = replace_runtime(tracker.runtime, **json.loads(args.runtime))
    captured = {}
    tracker.observer = lambda event: captured.update(event=event)
    counts = {"gt": 0, "tracks": [0, 0], **{s: [0, 0] for s in SCORES}}
    returns = {k: [0, 0, 0] for k in ("1-3", "4-15", ">15")}  # same id, new id, another's
    handovers: list[tuple[float, bool, bool]] = []  # distance, new holder matched, old matched
    for seq in sorted(p for p in args.split.iterdir() if p.is_dir())[: args.sequences]:
        gt = np.loadtxt(seq / "gt/gt.txt", delimiter=",", ndmin=2)
        tracker.reset()
        last: dict[int, tuple[int, int]] = {}  # person → (frame, id) of their last match
        seen: set[int] = set()
        prev_ids: dict[int, int] = {}  # person → id matched in the previous frame
        for n, rgb in enumerate(frames_from_sequence(seq), start=1):
            tracks = tracker.update(rgb)
            g = gt[gt[:, 0] == n]
            pred = np.array([t.box_xywh_px for t in tracks]).reshape(-1, 4)
            counts["gt"] += len(g)
            hit = matched(g[:, 2:6], pred)
            counts["tracks"][0] += len(hit)
            counts["tracks"][1] += len(pred)
            event = captured["event"]
            s = event.scores
            cx, cy, w, h = (event.boxes * np.tile(rgb.shape[1::-1], 2)).T
            det = np.stack((cx - w / 2, cy - h / 2, w, h), axis=1)
            for score in SCORES:
                counts[score][0] += len(matched(g[:, 2:6], det[s >= score]))
                counts[score][1] += int((s >= score).sum())
            ids = {int(g[r, 1]): tracks[c].id for r, c in hit.items()}
            for person, tid in ids.items():
                if person in last and last[person][0] < n - 1:
                    gap = n - last[person][0] - 1
                    key = "1-3" if gap <= 3 else ("4-15" if gap <= 15 else ">15")
                    kind = 0 if tid == last[person][1] else (1 if tid not in seen else 2)
                    returns[key][kind] += 1
                last[person] = (n, tid)
            seen.update(ids.values())
            holder = {tid: person for person, tid in prev_ids.items()}
            for person, tid in ids.items():
                was = holder.get(tid)
                if was is None or was == person:
                    continue
                before = gt[gt[:, 0] == n - 1]
                a, b = before[before[:, 1] == was], before[before[:, 1] == person]
                dist = np.nan
                if len(a) and len(b):
                    dist = float(np.linalg.norm(_centre(a[0]) - _centre(b[0])) / a[0, 5])
                handovers.append((dist, person in prev_ids, was in ids))
            prev_ids = ids
    total = counts["gt"]
    if args.what == "recall":
        for score in SCORES:
            tp, n_det = counts[score]
            print(
                f"detections ≥ {score}: recall {tp / total:.3f} precision {tp / max(n_det, 1):.3f}"
            )
        tp, n_pred = counts["tracks"]
        print(f"reported tracks: recall {tp / total:.3f} precision {tp / max(n_pred, 1):.3f}")
    elif args.what == "handovers":
        h = np.array(handovers, dtype=np.float64).reshape(-1, 3)
        print(
            f"handovers: {len(h)} of {counts['tracks'][0]} matched boxes; people's centres "
            f"{np.nanmedian(h[:, 0]):.2f} (median) / {np.nanpercentile(h[:, 0], 90):.2f} (90th "
            f"percentile) heights apart; new holder matched the frame before: "
            f"{h[:, 1].mean():.0%}; old holder matched after: {h[:, 2].mean():.0%}"
        )
    else:
        for key, (same, new, other) in returns.items():
            print(f"returns after {key} frames: {same} same id, {new} new id, {other} another's")
        print(
            f"all returns: {sum(map(sum, returns.values()))}, "
            f"changed id: {sum(r[1] + r[2] for r in returns.values())}"
        )


if __name__ == "__main__":
    main()
