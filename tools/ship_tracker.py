"""Ship a trained tracker: weights only (no optimiser state) to jitgym/assets/trackers/<name>.pt
and a model card <name>.md, one fact per line: the model, the data, each training stage's
command, time and hardware, the run-time thresholds chosen on the validation split, single-frame
detection quality and the test metrics of `jitgym track eval --json` (a file holding that JSON
on its last line).

    .venv/bin/python tools/ship_tracker.py runs/tune/jittrack.pt jittrack \
        --eval runs/test/eval-jittrack.json --detection runs/ship/jittrack-det.json \
        --stage1 jitgym/assets/detectors/detector-v5.pt \
        --test-split "..." --test-command "jitgym track run ..." --test-command "jitgym track eval ..."
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from jitgym.tracking.model.checkpoint import load_checkpoint, save_checkpoint

METRIC_KEYS = (
    "hota",
    "mota",
    "motp",
    "idf1",
    "id_switches",
    "recall",
    "precision",
    "false_positives",
    "false_negatives",
    "mostly_tracked",
    "mostly_lost",
    "gt_boxes",
)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("name", choices=["jittrack", "motr-baseline"])
    parser.add_argument("--eval", type=Path, required=True, help="jitgym track eval --json output")
    parser.add_argument("--detection", type=Path, help="detection_quality JSON")
    parser.add_argument(
        "--detection-split",
        default="the validation split",
        help="the frames --detection was measured on, as the card should name them",
    )
    parser.add_argument(
        "--stage1",
        type=Path,
        help="the stage-1 detector file to describe (its shipped copy) where the checkpoint's "
        "own init_detector path is not on this machine",
    )
    parser.add_argument(
        "--stage2-context", default="", help="how stage 2 shared the machine, e.g. 'alone'"
    )
    parser.add_argument(
        "--training-note",
        action="append",
        default=[],
        help="one more line under Training (repeatable), e.g. the total time",
    )
    parser.add_argument(
        "--runtime-note",
        action="append",
        default=[],
        help="one more line under Run time (repeatable), e.g. how the thresholds were chosen",
    )
    parser.add_argument("--test-split", required=True, help="what the test split is")
    parser.add_argument(
        "--test-command",
        action="append",
        default=[],
        help="a command that produced the test metrics (repeatable, in order)",
    )
    parser.add_argument(
        "--note", action="append", default=[], help="one line under Notes (repeatable)"
    )
    parser.add_argument("--out-dir", type=Path, default=Path("jitgym/assets/trackers"))
    return parser.parse_args(argv)


def runtime_lines(rt, fit: dict, app_fit: dict | None, tuning: dict | None) -> list[str]:
    """One line per run-time fact of ``rt`` (a MotrRuleConfig or a DetectionRuleConfig)."""
    if rt.rule == "motr":
        return [
            "- Rule: `motr` (`MotrRuleTracker`): tracks reported with their own boxes and scores.",
            f"- Birth score: {rt.birth_score:g}.",
            f"- Death: after {rt.miss_tolerance} frame(s) below {rt.death_score:g}.",
            f"- Output score: {rt.output_score:g}.",
            f"- Duplicate IoU: {rt.duplicate_iou:g}; birth IoU: {rt.birth_iou:g}.",
        ]
    lines = [
        "- Rule: `detections` (`DetectionRuleTracker`).",
        "- Reported boxes: the track-free pass's detections with score ≥ "
        f"{rt.birth_score:g} (NMS IoU {rt.duplicate_iou:g}).",
        "- Ids: each reported box takes the id of the track it matches (Hungarian).",
        f"- Matching score: {1 - rt.seen_weight:g} × IoU with the track's predicted box + "
        f"{rt.seen_weight:g} × IoU with its last matched box moved by the camera motion.",
        f"- Matching threshold: {rt.confirm_iou:g}.",
    ]
    if rt.match_appearance:
        lines.append(
            f"- Appearance in the matching: minus {rt.match_appearance:g} × the cosine distance "
            "of the track's and the detection's embeddings."
        )
    if rt.match_appearance_gate < 2:
        lines.append(f"- Appearance gate: pairs farther apart than {rt.match_appearance_gate:g}.")
    lines.append(f"- Second matching round: detections with score ≥ {rt.confirm_score:g}.")
    if rt.report_score:
        lines.append(
            f"- A matched track is reported while its detection's score ≥ {rt.report_score:g}."
        )
    lines += [
        f"- Death: after {rt.miss_tolerance} frame(s) without a match.",
        f"- Births: unmatched reported detections not over a matched one (IoU > {rt.birth_iou:g}).",
        f"- Camera-motion compensation: {'on' if rt.camera_motion else 'off'}.",
        f"- Lost-track memory: {rt.revive_frames} frames.",
    ]
    if rt.revive_weights:
        lines += [
            f"- Revival: a network of {rt.revive_hidden} tanh units (the mean of "
            f"{fit.get('revive_members', '?')} networks of {fit.get('revive_hidden', '?')}), "
            f"revive above log-odds {rt.revive_threshold:g}.",
            f"- Revival fit: `jitgym track fit-association` on {fit.get('sequences', '?')} "
            f"sequences of `{fit.get('val', '?')}`.",
            f"- Revival features: {', '.join(n for n in rt.revive_feature_names if n != 'bias')}.",
        ]
    else:
        lines.append("- Revival: none (no revival network).")
    if rt.velocity_gain:
        lines.append(f"- Track image velocity gain: {rt.velocity_gain:g}.")
    if app_fit:
        lines.append(f"- Embedding momentum per track: {rt.embedding_momentum:g}.")
    if rt.crop_batch_stats:
        lines.append("- Crop CNN batch norms: each frame's candidate crops' statistics.")
    if rt.shared_detections:
        lines.append("- Detection set: one per frame (track queries decoded beside it).")
    if rt.report_size_momentum:
        lines.append(
            f"- Reported box size: each id's running mean in log space (momentum "
            f"{rt.report_size_momentum:g}); centres the frame's own."
        )
    if tuning:
        first = f" from index {tuning['first']}" if tuning.get("first") else ""
        lines.append(
            f"- Thresholds chosen by: `jitgym track tune` on {tuning['sequences']} sequences of "
            f"`{tuning['val']}`{first} (MOTA + IDF1; the test split never used)."
        )
    return lines


def stage1_lines(stage1: str | None, detector: Path | None) -> list[str]:
    path = detector if detector is not None else (Path(stage1) if stage1 else None)
    if path is None or not path.is_file():
        return [f"- Stage 1 (detector): `{stage1}`."]
    d_meta = torch.load(path, map_location="cpu", weights_only=True).get("meta", {})
    pc = d_meta.get("pretrain_config", {})
    flags = (
        f" --backbone-precision {pc['backbone_precision']}"
        if pc.get("backbone_precision", "float32") != "float32"
        else ""
    )
    lines = [
        f"- Stage 1 (detector, shared by both shipped trackers): `jitgym track pretrain --out "
        f"{pc.get('out_dir')} --steps {pc.get('steps')} --batch-size {pc.get('batch_size')} "
        f"--threads {pc.get('threads')}{flags}`."
    ]
    if detector is not None:
        lines.append(f"- Stage 1 output, shipped: `{detector}` (card `{detector.stem}.md`).")
    lines.append(
        f"- Stage 1 time: {d_meta.get('elapsed_s', 0) / 60:.1f} min for "
        f"{d_meta.get('steps')} steps on {d_meta.get('hardware')}."
    )
    return lines


def card_text(args: argparse.Namespace, ck, metrics: dict, detection: dict | None) -> str:
    meta = dict(ck.meta)
    tc = meta["train_config"]
    rt = ck.config.runtime
    params = sum(p.numel() for p in ck.model.parameters())
    comb = metrics.get("combined", metrics)
    what = (
        "JitTrack (SQR, MAR, motion-inspired denoising, drift loss)"
        if args.name == "jittrack"
        else "MOTR baseline (JitTrack with every paper component off)"
    )
    stage2_flags = (
        f" --seed {tc['seed']}"
        + (
            f" --backbone-precision {tc['backbone_precision']}"
            if tc.get("backbone_precision", "float32") != "float32"
            else ""
        )
        + (f" --max-minutes {tc['max_minutes']}" if tc.get("max_minutes") is not None else "")
    )
    context = f", {args.stage2_context}" if args.stage2_context else ""
    out = [
        f"# Model card: `{args.name}`",
        "",
        "## Model",
        "",
        f"- What: {what}.",
        f"- Parameters: {params / 1e6:.2f} M.",
        "- Input: 256×144 RGB.",
        f'- Config: `jitgym.tracking.model.config.preset("{tc["preset"]}")`, stored in the '
        "checkpoint with the run time below.",
        "",
        "## Data",
        "",
        "- Training split: `jitgym dataset make --out data/jit --split train` "
        "(60 sequences × 200 frames, seed 0, mixed jitter).",
        f"- Sequences read: {meta['data']['sequences']}.",
        "",
        "## Training",
        "",
        *stage1_lines(tc.get("init_detector"), args.stage1),
        f"- Stage 2 (tracker): `jitgym track train --preset {tc['preset']} --out-dir "
        f"{tc['out_dir']} --total-steps {tc['total_steps']} --threads {tc['threads']} "
        f"--init-detector {tc.get('init_detector')}{stage2_flags}`.",
        f"- Stage 2 time: {meta['elapsed_s'] / 60:.1f} min for {meta['step']} steps on "
        f"{meta['hardware']} ({meta['device']}){context}.",
    ]
    app_fit = meta.get("appearance_fit")
    if app_fit:
        schedule = app_fit.get("schedule", "constant")
        ver = app_fit["verification"]
        out += [
            "- Stage 3 (appearance head, every other weight frozen): `jitgym track "
            f"fit-appearance --data {app_fit['data']} --frame-step {app_fit['frame_step']} "
            f"--dim {app_fit['dim']} --steps {app_fit['steps']} --seed {app_fit['seed']}"
            + (" --crop" if app_fit.get("crop") else "")
            + (f" --schedule {schedule}" if schedule != "constant" else "")
            + "`.",
            f"- Stage 3 data: {app_fit['samples']} detections of {app_fit['sequences']} "
            "training sequences.",
            f"- Stage 3 time: {app_fit['minutes']:.1f} min on {app_fit['threads']} thread(s).",
            f"- Stage 3 check: same-person ROC AUC {ver['auc_embedding']:.3f} for the embedding, "
            f"{ver['auc_colour']:.3f} for the mean-colour distance ({ver['pairs']} pairs of "
            f"detections ≤ 30 frames apart on {ver['sequences']} sequences of `{ver['val']}`).",
        ]
    out += [f"- {n}" for n in args.training_note]
    fit = meta.get("association_fit") or {}
    out += ["", "## Run time", ""]
    out += runtime_lines(rt, fit, app_fit, meta.get("runtime_tuning"))
    out += [f"- {n}" for n in args.runtime_note]
    if detection:
        out += [
            "",
            "## Single-frame detection",
            "",
            f"- Frames: every 20th frame of {args.detection_split}, no track queries.",
            "- Match: IoU ≥ 0.5, one to one (`jitgym.tracking.detection_eval`).",
            "",
            "| output | score ≥ | precision | recall |",
            "| --- | --- | --- | --- |",
            *(
                f"| {kind} | {thr} | {v['precision']:.3f} | {v['recall']:.3f} |"
                for kind, per in detection.items()
                for thr, v in per.items()
            ),
        ]
    out += ["", "## Test", "", f"- Split: {args.test_split}"]
    out += [f"- Command: `{c}`" for c in args.test_command]
    out += ["", "| metric | value |", "| --- | --- |"]
    out += [
        f"| {k} | {comb[k]:.2f} |" if isinstance(comb[k], float) else f"| {k} | {comb[k]} |"
        for k in METRIC_KEYS
        if k in comb
    ]
    bins = (metrics.get("jitter") or {}).get("bins", [])
    if bins:
        out += [
            "",
            "ID switches by camera shake (terciles of the per-frame rotation):",
            "",
            "| bin | rotation (°) | GT boxes | IDs | IDs / 1,000 boxes |",
            "| --- | --- | --- | --- | --- |",
        ]
        for b in bins:
            lower = "" if b["lower"] is None else f"{b['lower']:.2f}"
            upper = "" if b["upper"] is None else f"{b['upper']:.2f}"
            per = b["id_switches_per_1000_gt"]
            out.append(
                f"| {b['name']} | {lower}–{upper} | {b['gt_boxes']} | {b['id_switches']} |"
                f" {'' if per is None else f'{per:.2f}'} |"
            )
    out += ["", "## Notes", ""]
    out += [f"- {n}" for n in args.note]
    out.append("- Limits: trained on synthetic PyBullet people only; see docs/tracker.md.")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    ck = load_checkpoint(args.checkpoint)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    save_checkpoint(args.out_dir / f"{args.name}.pt", ck.model, meta=dict(ck.meta))
    metrics = json.loads(args.eval.read_text().strip().splitlines()[-1])
    detection = json.loads(args.detection.read_text()) if args.detection else None
    (args.out_dir / f"{args.name}.md").write_text(card_text(args, ck, metrics, detection))
    size = (args.out_dir / f"{args.name}.pt").stat().st_size / 1e6
    print(f"shipped {args.out_dir / (args.name + '.pt')} ({size:.1f} MB) and its card")


if __name__ == "__main__":
    main()
