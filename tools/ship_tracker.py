"""Ship a trained tracker: weights only (no optimiser state) to jitgym/assets/trackers/<name>.pt
and a model card <name>.md with its config, data, both training stages (time, hardware), the
runtime thresholds chosen on the validation split, single-frame detection quality and the test
metrics of `jitgym track eval --json` (a file holding that JSON on its last line).

    .venv/bin/python tools/ship_tracker.py runs/track/jittrack-v1/last.tuned.pt jittrack \
        --eval runs/eval/jittrack-v1.json --detection runs/eval/jittrack-v1_det.json \
        --status "..."
"""

import argparse
import json
from pathlib import Path

import torch

from jitgym.tracking.model.checkpoint import load_checkpoint, save_checkpoint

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
parser.add_argument("--status", default="", help="one paragraph: how good it is")
parser.add_argument("--test-desc", required=True, help="what the test set was, with commands")
parser.add_argument(
    "--runtime-note", default="", help="how the runtime was chosen, if not by tune alone"
)
parser.add_argument(
    "--stage1-text",
    help="the stage-1 line of the card, where the detector checkpoint is not on this machine",
)
parser.add_argument(
    "--stage2-context",
    default="",
    help="how stage 2 shared the machine, e.g. 'alone on the machine'",
)
args = parser.parse_args()

ck = load_checkpoint(args.checkpoint)
out = Path("jitgym/assets/trackers")
out.mkdir(parents=True, exist_ok=True)
meta = dict(ck.meta)
save_checkpoint(out / f"{args.name}.pt", ck.model, meta=meta)
metrics = json.loads(args.eval.read_text().strip().splitlines()[-1])
comb = metrics.get("combined", metrics)
keys = (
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
rows = "\n".join(
    f"| {k} | {comb[k]:.2f} |" if isinstance(comb[k], float) else f"| {k} | {comb[k]} |"
    for k in keys
    if k in comb
)
jitter = metrics.get("jitter") or {}
jitter_rows = ""
for b in jitter.get("bins", []):
    lower = "" if b["lower"] is None else f"{b['lower']:.2f}"
    upper = "" if b["upper"] is None else f"{b['upper']:.2f}"
    per = b["id_switches_per_1000_gt"]
    jitter_rows += (
        f"| {b['name']} | {lower}–{upper} | {b['gt_boxes']} | {b['id_switches']} |"
        f" {'' if per is None else f'{per:.2f}'} |\n"
    )
tc = meta["train_config"]
params = sum(p.numel() for p in ck.model.parameters())
rt = ck.config.runtime
det_text = ""
if args.detection is not None:
    dq = json.loads(args.detection.read_text())
    det_text = "\n".join(
        f"| {kind} | {thr} | {v['precision']:.3f} | {v['recall']:.3f} |"
        for kind, per in dq.items()
        for thr, v in per.items()
    )
    det_text = (
        "\n- **Single-frame detection** (`jitgym.tracking.detection_eval.detection_quality`, "
        f"every 20th frame of {args.detection_split}, no track queries, IoU 0.5):\n\n"
        "| output | score ≥ | precision | recall |\n| --- | --- | --- | --- |\n" + det_text + "\n"
    )
what = (
    "JitTrack (SQR, MAR, motion-inspired denoising, drift loss)"
    if args.name == "jittrack"
    else "MOTR baseline (JitTrack with every paper component off)"
)
stage1 = tc.get("init_detector")
stage1_text = args.stage1_text or f"→ `{stage1}`"
if stage1 and Path(stage1).is_file() and not args.stage1_text:
    d_meta = torch.load(stage1, map_location="cpu", weights_only=True).get("meta", {})
    pc = d_meta.get("pretrain_config", {})
    stage1_text = (
        f"`jitgym track pretrain --out {pc.get('out_dir', Path(stage1).parent)} "
        f"--steps {pc.get('steps')} "
        f"--batch-size {pc.get('batch_size')} --threads {pc.get('threads')}` → `{stage1}` "
        f"(backbone, encoder, heatmap head; step {d_meta.get('steps')} after "
        f"{d_meta.get('elapsed_s', 0) / 60:.0f} min on {d_meta.get('hardware')})"
    )
tuning = meta.get("runtime_tuning")
tuned_from = f" from index {tuning['first']}" if tuning and tuning.get("first") else ""
fit = meta.get("association_fit") or {"sequences": "?", "val": "?"}
app_fit = meta.get("appearance_fit")
reads_new = set(rt.revive_feature_names) | set(rt.match_feature_names)
v15 = bool(app_fit) or rt.velocity_gain > 0 or "embedding_distance" in reads_new
v16 = rt.match_appearance > 0 or rt.match_appearance_gate < 2 or rt.report_score > 0
v17 = bool(app_fit and app_fit.get("crop"))
v18 = (
    rt.report_size_momentum > 0
    or rt.report_track_blend > 0
    or rt.report_centre_blend > 0
    or rt.coast_score < 1
    or rt.revive_low_score < 1
)
version = (
    "v1.11"
    if getattr(rt, "shared_detections", False)
    else "v1.10"
    if getattr(rt, "crop_batch_stats", False)
    else "v1.9"
    if rt.revive_hidden
    else "v1.8"
    if v18
    else "v1.7"
    if v17
    else "v1.6"
    if v16
    else "v1.5"
    if v15
    else "v1.4"
    if rt.revive_weights
    else "v1.3"
    if rt.seen_weight
    else "v1.2"
)


def weight_list(names, weights) -> str:
    return ", ".join(f"{n} {w:+.3f}" for n, w in zip(names, weights, strict=True))


match_text = (
    f"the learned matching score (log-odds > {rt.match_threshold:g}; weights "
    f"{weight_list(rt.match_feature_names, rt.match_weights)})"
    if rt.match_weights
    else None
)
if getattr(rt, "report_detections", False):
    runtime_text = (
        f"{version}: the track-free pass's detections with "
        f"score ≥ {rt.birth_score} (NMS IoU {rt.duplicate_iou}) are reported under the id of "
        + (
            f"the track they match (Hungarian on {match_text}"
            if match_text
            else f"the track whose predicted box they match (Hungarian, IoU ≥ {rt.confirm_iou}"
            + (
                f" on {1 - rt.seen_weight:g} × the IoU with the predicted box + "
                f"{rt.seen_weight:g} × the IoU with the track's last matched box moved by the "
                "camera motion"
                if rt.seen_weight
                else ""
            )
            + (
                f", lowered by {rt.match_appearance:g} × the cosine distance of the track's and "
                "the detection's appearance embeddings"
                if rt.match_appearance
                else ""
            )
            + (
                f", pairs whose embeddings are farther apart than {rt.match_appearance_gate:g} "
                "never matched"
                if rt.match_appearance_gate < 2
                else ""
            )
        )
        + f"; a second round with detections ≥ {rt.confirm_score}"
        + (
            f", a track reported only while its detection's score ≥ {rt.report_score:g}"
            if rt.report_score
            else ""
        )
        + "), a track without a match "
        f"for {rt.miss_tolerance} frame(s) dies, "
        f"unmatched detections are births (not over a matched one, IoU > {rt.birth_iou}); "
        f"camera-motion compensation {'on' if rt.camera_motion else 'off'}; lost-track memory "
        f"{rt.revive_frames} frames ("
        + (
            "revive where the learned revival score, fitted by `jitgym track fit-association` on "
            f"{fit['sequences']} validation sequences of `{fit['val']}`, exceeds log-odds "
            f"{rt.revive_threshold:g}; "
            + (
                f"a network of {rt.revive_hidden} tanh units (the mean of "
                f"{fit.get('revive_members', '?')} networks of {fit.get('revive_hidden', '?')}) "
                f"over the features {', '.join(rt.revive_feature_names[:-1])}"
                if rt.revive_hidden
                else "weights " + weight_list(rt.revive_feature_names, rt.revive_weights)
            )
            if rt.revive_weights
            else f"revive by IoU ≥ {rt.revive_iou}"
            + (f" or a centre within {rt.revive_distance} box sizes" if rt.revive_distance else "")
            + (f", colour distance < {rt.revive_colour}" if rt.revive_colour else "")
        )
        + ")"
        + (
            f"; track image velocities (gain {rt.velocity_gain:g}) move the last matched boxes"
            if rt.velocity_gain
            else ""
        )
        + (
            f"; appearance embeddings kept per track (momentum {rt.embedding_momentum:g})"
            if app_fit
            else ""
        )
        + (
            "; the crop CNN's batch norms normalise by each frame's candidate crops' "
            "statistics, not the fit's running ones"
            if getattr(rt, "crop_batch_stats", False)
            else ""
        )
        + (
            "; the track queries are decoded beside the track-free pass's detection queries "
            "(one detection set per frame)"
            if getattr(rt, "shared_detections", False)
            else ""
        )
        + (
            "; reported box sizes are each id's running mean in log space (momentum "
            f"{rt.report_size_momentum:g}), centres the frame's own"
            if rt.report_size_momentum
            else ""
        )
        + (
            f"; reported boxes moved {rt.report_track_blend:g} of the way to the track query's"
            if rt.report_track_blend
            else ""
        )
        + (
            f"; reported centres moved {rt.report_centre_blend:g} of the way to the last "
            "matched box moved on"
            if rt.report_centre_blend
            else ""
        )
        + (
            f"; unmatched tracks scoring ≥ {rt.coast_score:g} coast up to {rt.coast_frames} frames"
            if rt.coast_score < 1
            else ""
        )
        + (
            f"; detections ≥ {rt.revive_low_score:g} below the birth score may revive lost ids "
            f"(log-odds > {rt.revive_low_threshold:g})"
            if rt.revive_low_score < 1
            else ""
        )
    )
else:
    runtime_text = (
        f"birth ≥ {rt.birth_score}, death after {rt.miss_tolerance} frames below "
        f"{rt.death_score}"
        + (
            f" or without a confirming detection (detection check on: confirm score "
            f"{rt.confirm_score}, IoU {rt.confirm_iou}, snap IoU {rt.snap_iou})"
            if rt.detection_check
            else ""
        )
        + f", output ≥ {rt.output_score}, duplicate IoU {rt.duplicate_iou}, birth IoU "
        f"{rt.birth_iou}, camera-motion compensation {'on' if rt.camera_motion else 'off'}, "
        f"lost-track memory {rt.revive_frames} frames (revive IoU {rt.revive_iou})"
    )
app_text = ""
if app_fit:
    ver = app_fit["verification"]
    schedule = app_fit.get("schedule", "constant")
    schedule_flag = f" --schedule {schedule}" if schedule != "constant" else ""
    app_text = (
        f"\n- **Stage 3** (appearance head, every other weight frozen): `jitgym track "
        f"fit-appearance --data {app_fit['data']} --frame-step {app_fit['frame_step']} --dim "
        f"{app_fit['dim']} --steps {app_fit['steps']} --seed {app_fit['seed']}"
        f"{' --crop' if app_fit.get('crop') else ''}"
        f"{schedule_flag}`"
        + (
            " (the head also reads each box's 32×16 RGB crop through a small CNN)"
            if app_fit.get("crop")
            else ""
        )
        + "; "
        f"{app_fit['samples']} detections of {app_fit['sequences']} training sequences, "
        f"{app_fit['minutes']:.1f} min on {app_fit['threads']} threads. On "
        f"{ver['sequences']} sequences of `{ver['val']}` ({ver['pairs']} pairs of detections "
        f"≤ 30 frames apart and ≤ 3 box sizes), same-person ROC AUC "
        f"{ver['auc_embedding']:.3f} for the embedding against {ver['auc_colour']:.3f} for the "
        "v1.4 colour distance."
    )
stage2_flags = f" --seed {tc['seed']}" + (
    f" --backbone-precision {tc['backbone_precision']}"
    if tc.get("backbone_precision", "float32") != "float32"
    else ""
) + (f" --max-minutes {tc['max_minutes']}" if tc.get("max_minutes") is not None else "")
stage2_context = f", {args.stage2_context}" if args.stage2_context else ""
card = f"""# Model card: `{args.name}`

- **What**: {what}, {params / 1e6:.2f} M parameters, input 256×144.
- **Config**: `jitgym.tracking.model.config.preset("{tc["preset"]}")` (stored in the checkpoint,
  with the runtime below).
- **Data**: `jitgym dataset make --out data/jit --split train` (60 sequences × 200 frames, seed 0,
  jitter mixed); {meta["data"]["sequences"]} sequences read.
- **Stage 1** (shared by both shipped trackers): {stage1_text}.
- **Stage 2**: `jitgym track train --preset {tc["preset"]} --out-dir {tc["out_dir"]}
  --total-steps {tc["total_steps"]} --threads {tc["threads"]} --init-detector {stage1}{stage2_flags}`;
  step {meta["step"]} after {meta["elapsed_s"] / 60:.1f} min
  on {meta["hardware"]} ({meta["device"]}){stage2_context}.{app_text}
- **Runtime**: {runtime_text}{"" if not tuning else f" — chosen by `jitgym track tune` on {tuning['sequences']} sequences of `{tuning['val']}`{tuned_from} (MOTA + IDF1; the test split is never used)"}.{(" " + args.runtime_note) if args.runtime_note else ""}
{det_text}
- **Test**: {args.test_desc}

| metric | value |
| --- | --- |
{rows}

ID switches by camera shake (terciles of the per-frame rotation):

| bin | rotation (°) | GT boxes | IDs | IDs / 1,000 boxes |
| --- | --- | --- | --- | --- |
{jitter_rows}
- **Status**: {args.status}
- **Limits**: trained on synthetic PyBullet people only; see docs/tracker.md.
"""
(out / f"{args.name}.md").write_text(card)
size = (out / f"{args.name}.pt").stat().st_size / 1e6
print(f"shipped {out / (args.name + '.pt')} ({size:.1f} MB) and its card")
