"""Where identities are lost, from a tracker's result files.

    .venv/bin/python tools/result_diagnostics.py oracle    --gt data/jit_high/test \
        --pred runs/eval/jittrack --out runs/eval/jittrack-oracle
    .venv/bin/python tools/result_diagnostics.py idchanges --gt data/jit_high/test \
        --pred runs/eval/jittrack

``oracle``: every reported box relabelled with the ground-truth id it matches in its frame (one
to one, Hungarian, IoU ≥ 0.5; unmatched boxes get ids of their own), written as result files:
``jitgym track eval`` on them scores the same boxes under a perfect association. ``idchanges``:
each ground-truth person's matched ids followed frame by frame; every change of id is counted
as a *handover* (the new id was another person's in the previous frame), a *wrong revival*
(the new id was another person's earlier and idle since), a *fresh* id (first seen in this
frame), *back to own* (an id this person had before) or *other* (an id that matched nobody
before), and as after a gap (the person had frames without a match) or not.
"""

import argparse
from collections import Counter
from pathlib import Path

import numpy as np

from jitgym.tracking.association_fit import match_people
from jitgym.tracking.data.motchallenge import read_mot_file, write_mot_results


def per_frame(gt, pred):
    """(frame, prediction rows, {prediction row: ground-truth id}) for every frame."""
    for t in range(1, int(max(gt.frame.max(initial=0), pred.frame.max(initial=0))) + 1):
        pi, gi = np.flatnonzero(pred.frame == t), np.flatnonzero(gt.frame == t)
        people = match_people(pred.box_xywh[pi], gt.box_xywh[gi], gt.track_id[gi])
        yield t, pi, {int(r): int(g) for r, g in zip(pi, people, strict=True) if g >= 0}


def oracle(gt, pred, out: Path) -> None:
    ids = pred.track_id.copy()
    fresh = int(max(gt.track_id.max(initial=0), pred.track_id.max(initial=0))) + 1
    for _, rows, hit in per_frame(gt, pred):
        for r in rows:
            if r in hit:
                ids[r] = hit[r]
            else:
                ids[r], fresh = fresh, fresh + 1
    write_mot_results(out, pred.frame, ids, pred.box_xywh, pred.confidence)


def id_changes(gt, pred, counts: Counter) -> None:
    first_frame: dict[int, int] = {}
    for t, i in zip(pred.frame, pred.track_id, strict=True):
        first_frame.setdefault(int(i), int(t))
    last_of_person: dict[int, tuple[int, int]] = {}  # person → (frame, id) of their last match
    last_of_id: dict[int, tuple[int, int]] = {}  # id → (frame, person) of its last match
    ids_of_person: dict[int, set[int]] = {}
    for t, _, hit in per_frame(gt, pred):
        for row, person in hit.items():
            tid = int(pred.track_id[row])
            before = last_of_person.get(person)
            if before is not None and before[1] != tid:
                gap = "after a gap" if before[0] < t - 1 else "no gap"
                prev = last_of_id.get(tid)
                if first_frame[tid] == t:
                    kind = "fresh"
                elif prev is not None and prev[1] != person:
                    kind = "handover" if prev[0] == t - 1 else "wrong revival"
                elif tid in ids_of_person.get(person, set()):
                    kind = "back to own"
                else:
                    kind = "other"
                counts[(kind, gap)] += 1
            last_of_person[person] = (t, tid)
            last_of_id[tid] = (t, person)
            ids_of_person.setdefault(person, set()).add(tid)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("what", choices=("oracle", "idchanges"))
    parser.add_argument("--gt", type=Path, required=True, help="MOTChallenge split folder")
    parser.add_argument("--pred", type=Path, required=True, help="folder of <seq>.txt results")
    parser.add_argument("--out", type=Path, help="oracle: folder for the relabelled results")
    args = parser.parse_args()
    if args.what == "oracle" and args.out is None:
        parser.error("oracle needs --out")
    files = sorted(args.pred.glob("*.txt"))
    if not files:
        parser.error(f"no result files (*.txt) in {args.pred}")
    counts: Counter = Counter()
    for f in files:
        gt = read_mot_file(args.gt / f.stem / "gt" / "gt.txt", "gt")
        pred = read_mot_file(f, "result")
        if args.what == "oracle":
            oracle(gt, pred, args.out / f.name)
        else:
            id_changes(gt, pred, counts)
    if args.what == "oracle":
        print(f"wrote {len(files)} relabelled result files to {args.out}")
        return
    print(f"id changes along ground-truth people: {sum(counts.values())}")
    for kind in ("wrong revival", "handover", "fresh", "back to own", "other"):
        n_gap, n_no = counts[(kind, "after a gap")], counts[(kind, "no gap")]
        print(f"  {kind:>13s}: {n_gap + n_no:5d} ({n_gap} after a gap, {n_no} without)")


if __name__ == "__main__":
    main()
