"""``jitgym track train`` and ``jitgym track run`` (registered into the ``track`` group)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path


def _add_backbone_precision(p: argparse.ArgumentParser, default: str | None) -> None:
    from jitgym.tracking.model.config import BACKBONE_PRECISIONS

    p.add_argument(
        "--backbone-precision",
        choices=BACKBONE_PRECISIONS,
        default=default,
        help="bfloat16: run the CNN backbone in bfloat16 mixed precision (1.26x per stage-1 "
        "step on an AVX-512 BF16 CPU; default float32)",
    )


def add_train_command(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("train", help="train JitTrack or the MOTR baseline")
    p.add_argument("--config", help="YAML file of TrainConfig fields (flags below override)")
    p.add_argument("--preset", help="jittrack | motr-baseline | an ablation or drift row name")
    p.add_argument("--data-root", help="folder holding the split folders (default data/jit)")
    p.add_argument("--out-dir", help="run folder (checkpoints, TensorBoard, config)")
    p.add_argument("--total-steps", type=int)
    p.add_argument("--max-minutes", type=float)
    p.add_argument("--threads", type=int)
    p.add_argument("--device", choices=["auto", "cpu", "cuda"])
    p.add_argument("--seed", type=int)
    p.add_argument("--init-detector", help="stage-1 detector.pt (jitgym track pretrain)")
    _add_backbone_precision(p, default=None)
    p.add_argument(
        "--model",
        help="JSON of ModelConfig fields replacing the defaults, e.g. '{\"dec_layers\": 2}'",
    )
    p.add_argument("--resume", action="store_true", help="continue from OUT_DIR/last.pt")
    p.set_defaults(func=_train)


def add_pretrain_command(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "pretrain", help="stage 1: pretrain the backbone, encoder and heatmap on single frames"
    )
    p.add_argument("--data-root", default="data/jit", help="folder holding the split folders")
    p.add_argument("--out", default="runs/track/detector", help="run folder (detector.pt)")
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--max-minutes", type=float)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    _add_backbone_precision(p, default="float32")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in OUT/resume.pt (written every 500 steps and when it stops)",
    )
    p.set_defaults(func=_pretrain)


def _pretrain(args: argparse.Namespace) -> int:
    from jitgym.tracking.pretrain import PretrainConfig, pretrain_detector

    cfg = PretrainConfig(
        data_root=args.data_root,
        out_dir=args.out,
        steps=args.steps,
        batch_size=args.batch_size,
        max_minutes=args.max_minutes,
        threads=args.threads,
        seed=args.seed,
        backbone_precision=args.backbone_precision,
    )
    try:
        path = pretrain_detector(cfg, resume=args.resume)
    except ValueError as error:
        print(f"jitgym track pretrain: error: {error}", file=sys.stderr)
        return 2
    print(json.dumps({"detector": str(path)}))
    return 0


def _train(args: argparse.Namespace) -> int:
    from jitgym.tracking.train import TrainConfig, train

    overrides = {
        "preset": args.preset,
        "data_root": args.data_root,
        "out_dir": args.out_dir,
        "total_steps": args.total_steps,
        "max_minutes": args.max_minutes,
        "threads": args.threads,
        "device": args.device,
        "seed": args.seed,
        "init_detector": args.init_detector,
        "backbone_precision": args.backbone_precision,
        "model": None,
    }
    try:
        if args.model is not None:
            overrides["model"] = _json_object(
                "--model", args.model, "a JSON object of ModelConfig field -> value"
            )
        if args.config:
            cfg = TrainConfig.from_file(args.config, **overrides)
        else:
            cfg = TrainConfig(**{k: v for k, v in overrides.items() if v is not None})
    except ValueError as error:
        print(f"jitgym track train: error: {error}", file=sys.stderr)
        return 2
    path = train(cfg, resume=args.resume)
    print(json.dumps({"checkpoint": str(path)}))
    return 0


def add_tune_command(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "tune", help="choose a checkpoint's birth / death / output scores on a validation split"
    )
    p.add_argument("--checkpoint", required=True, help="a trained checkpoint (last.pt)")
    p.add_argument("--val", default="data/jit_high/val", help="validation split folder")
    p.add_argument("--out", help="tuned copy (default <checkpoint>.tuned.pt)")
    p.add_argument("--sequences", type=int, default=3, help="validation sequences to use")
    p.add_argument(
        "--first",
        type=int,
        default=0,
        help="index of the first of them (0-based, sequences in name order), e.g. to tune on "
        "sequences a fit-association run did not read",
    )
    p.add_argument("--threads", type=int, default=2)
    p.add_argument(
        "--grid",
        default=None,
        metavar="JSON",
        help="JSON object of run-time field -> list of values to try, the other fields "
        "as in the checkpoint (default: the rule's DEFAULT_GRIDS entry)",
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_tune)


def _json_object(flag: str, text: str, expected: str = "a JSON object of field -> value") -> dict:
    """The JSON object ``text`` given to ``flag`` (ValueError naming the flag and ``expected``
    otherwise)."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"{flag} must be a JSON object, got {text!r}: {error}") from error
    if not isinstance(value, dict):
        raise ValueError(f"{flag} must be {expected}, got {text!r}")
    return value


def _parse_grid(text: str | None) -> dict[str, list] | None:
    """``--grid``: a JSON object of field → non-empty list of values (ValueError otherwise)."""
    if text is None:
        return None
    expected = "a non-empty JSON object of field -> list"
    grid = _json_object("--grid", text, expected)
    if not grid:
        raise ValueError(f"--grid must be {expected}, got {text!r}")
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ValueError(
                f"--grid field {key!r} needs a non-empty list of values, got {values!r}"
            )
    return grid


def _tune(args: argparse.Namespace) -> int:
    from jitgym.tracking.runtime_tuning import tune_checkpoint

    try:
        grid = _parse_grid(args.grid)
        path, best, rows = tune_checkpoint(
            args.checkpoint, args.val, args.out, args.sequences, args.threads, grid, args.first
        )
    except (ValueError, FileNotFoundError) as error:
        print(f"jitgym track tune: error: {error}", file=sys.stderr)
        return 2
    for row in rows:
        print(
            "  ".join(
                f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()
            )
        )
    result = {"checkpoint": str(path), "runtime": dataclasses.asdict(best)}
    print(json.dumps(result) if args.json else f"best: {result['runtime']} -> {path}")
    return 0


def add_fit_association_command(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "fit-association",
        help="fit the revival network (which birth is which lost track's person) on a "
        "validation split",
    )
    p.add_argument(
        "--checkpoint",
        action="append",
        required=True,
        help="a checkpoint whose run time reports detections and keeps lost tracks; repeat to "
        "fit one network on the pairs of several",
    )
    p.add_argument("--val", default="data/jit_highv/val", help="validation split folder")
    p.add_argument("--sequences", type=int, default=10, help="validation sequences to use")
    p.add_argument("--out-dir", required=True, help="writes <stem>.assoc.pt, association.json")
    p.add_argument(
        "--runtime",
        metavar="JSON",
        help="JSON object of run-time fields to change before the pairs are collected "
        "(kept in the written checkpoints), e.g. '{\"velocity_gain\": 0.3}' for the velocity "
        "features",
    )
    p.add_argument(
        "--revive-features",
        metavar="NAMES",
        help="comma-separated revival features to fit, the last one bias (default: all)",
    )
    p.add_argument(
        "--revive-hidden", type=int, default=16, metavar="H", help="tanh units of each network"
    )
    p.add_argument(
        "--revive-members",
        type=int,
        default=4,
        metavar="K",
        help="average K such networks of different random starts",
    )
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_fit_association)


def _fit_association(args: argparse.Namespace) -> int:
    from jitgym.tracking.association_fit import fit_association

    try:
        if args.sequences < 1:
            raise ValueError(f"--sequences must be >= 1, got {args.sequences}")
        names = None
        if args.revive_features is not None:
            names = [n for n in args.revive_features.split(",") if n]
        summary = fit_association(
            args.checkpoint,
            args.val,
            args.out_dir,
            args.sequences,
            args.threads,
            runtime_changes=_runtime_changes(args.runtime),
            feature_names=names,
            revive_hidden=args.revive_hidden,
            revive_members=args.revive_members,
        )
    except (ValueError, FileNotFoundError) as error:
        print(f"jitgym track fit-association: error: {error}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(summary))
        return 0
    info = summary["revival"]
    print(f"revival: {info['pairs']} pairs, threshold {info['threshold']}")
    print(f"  {info['model']} over {', '.join(info['features'])}")
    for row in info["thresholds"]:
        print("  " + "  ".join(f"{k}={v}" for k, v in row.items()))
    for c in info["per_checkpoint"]:
        print(f"  {c['checkpoint']}: as run {c['as_run']}, fitted {c['fitted']}")
    print("wrote " + ", ".join(summary["out"]))
    return 0


def add_fit_appearance_command(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "fit-appearance",
        help="fit the appearance (re-ID) head of trained trackers on their frozen decoder states",
    )
    p.add_argument(
        "--checkpoint", action="append", required=True, help="a trained checkpoint; repeatable"
    )
    p.add_argument("--data", default="data/jit/train", help="split the head is fitted on")
    p.add_argument("--val", default="data/jit_highv/val", help="split the head is measured on")
    p.add_argument("--out-dir", required=True, help="writes <stem>.app.pt, appearance.json")
    p.add_argument("--sequences", type=int, default=None, help="training sequences (all)")
    p.add_argument("--val-sequences", type=int, default=10)
    p.add_argument("--frame-step", type=int, default=2, help="use every n-th frame")
    p.add_argument("--dim", type=int, default=32, help="embedding size")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument(
        "--crop",
        action="store_true",
        help="the head also reads each box's 32x16 RGB crop through a small CNN",
    )
    p.add_argument(
        "--schedule",
        choices=("constant", "cosine"),
        default="constant",
        help="learning rate: constant or a half cosine to 0 over the steps",
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_fit_appearance)


def _fit_appearance(args: argparse.Namespace) -> int:
    from jitgym.tracking.appearance_fit import fit_appearance

    try:
        for name in ("sequences", "val_sequences"):
            value = getattr(args, name)
            if value is not None and value < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {value}")
        summary = fit_appearance(
            args.checkpoint,
            args.data,
            args.val,
            args.out_dir,
            max_sequences=args.sequences,
            val_sequences=args.val_sequences,
            frame_step=args.frame_step,
            dim=args.dim,
            steps=args.steps,
            threads=args.threads,
            seed=args.seed,
            crop=args.crop,
            schedule=args.schedule,
        )
    except (ValueError, FileNotFoundError) as error:
        print(f"jitgym track fit-appearance: error: {error}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(summary))
        return 0
    for c in summary["checkpoints"]:
        v = c["verification"]
        print(
            f"{c['checkpoint']}: {c['samples']} samples, loss {c['loss_first_100']:.3f} -> "
            f"{c['loss_last_100']:.3f}; verification AUC embedding {v['auc_embedding']:.3f}, "
            f"colour {v['auc_colour']:.3f} ({v['pairs']} pairs) -> {c['out']}"
        )
    return 0


def add_run_command(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("run", help="run a tracker on sequences or a video")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--seq", help="a MOTChallenge sequence folder, or a split folder of them")
    src.add_argument("--video", help="a video file")
    p.add_argument("--tracker", default="jittrack", help="shipped name or checkpoint path")
    p.add_argument("--out", required=True, help="output folder: <seq>.txt (+ <seq>.mp4)")
    p.add_argument("--no-video", action="store_true", help="write only the MOT rows")
    p.add_argument(
        "--runtime-from",
        metavar="TRACKER",
        help="use the run time (birth / death / matching settings) stored in this shipped name "
        "or checkpoint instead of the tracker's own, e.g. a new training under the shipped "
        "run time",
    )
    p.add_argument(
        "--runtime",
        metavar="JSON",
        help="JSON object of fields of the run time's config (DetectionRuleConfig or "
        "MotrRuleConfig) to change, e.g. '{\"camera_motion\": false}'",
    )
    p.add_argument(
        "--threads", type=int, default=2, help="CPU threads (1 when other jobs share the CPU)"
    )
    p.add_argument(
        "--backend",
        default="auto",
        choices=["auto", "onnx", "torch"],
        help="the network's runner (auto: onnx when installed; see load_tracker)",
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_run)


def _runtime_changes(text: str | None) -> dict:
    """``--runtime``: a JSON object of known run-time fields (ValueError otherwise)."""
    from jitgym.tracking.model.config import check_runtime_changes

    if text is None:
        return {}
    changes = _json_object("--runtime", text)
    try:
        return check_runtime_changes(changes)
    except ValueError as error:
        raise ValueError(f"--runtime: {error}") from None


def _run(args: argparse.Namespace) -> int:
    from jitgym.tracking.model.config import replace_runtime
    from jitgym.tracking.model.runtime import JitTrackTracker
    from jitgym.tracking.shipped import (
        frames_from_sequence,
        frames_from_video,
        load_tracker,
        run_tracker,
        tracker_path,
    )

    try:
        changes = _runtime_changes(args.runtime)
        tracker = load_tracker(args.tracker, threads=args.threads, backend=args.backend)
        runtime = tracker.runtime
        if args.runtime_from is not None:
            from jitgym.tracking.model.checkpoint import load_checkpoint

            runtime = load_checkpoint(tracker_path(args.runtime_from)).config.runtime
        runtime = replace_runtime(runtime, **changes)  # validated here
        if type(runtime) is not type(tracker.runtime):
            tracker = JitTrackTracker(tracker.network, runtime)  # the other rule's class
        tracker.runtime = runtime
    except (ValueError, FileNotFoundError, ImportError) as error:  # CheckpointError: ValueError
        print(f"jitgym track run: error: {error}", file=sys.stderr)
        return 2
    out = Path(args.out)
    t0 = time.perf_counter()
    frames = 0
    if args.video:
        src = Path(args.video)
        frames += run_tracker(
            tracker,
            frames_from_video(src),
            out / f"{src.stem}.txt",
            None if args.no_video else out / f"{src.stem}.mp4",
        )
        names = [src.stem]
    else:
        root = Path(args.seq)
        if not root.is_dir():
            raise FileNotFoundError(f"--seq {root} is not a folder")
        seqs = (
            [root]
            if (root / "seqinfo.ini").exists()
            else sorted(p for p in root.iterdir() if (p / "seqinfo.ini").exists())
        )
        if not seqs:
            raise FileNotFoundError(f"no MOTChallenge sequence (seqinfo.ini) in {root}")
        for s in seqs:
            frames += run_tracker(
                tracker,
                frames_from_sequence(s),
                out / f"{s.name}.txt",
                None if args.no_video else out / f"{s.name}.mp4",
            )
        names = [s.name for s in seqs]
    dt = time.perf_counter() - t0
    result = {
        "tracker": args.tracker,
        "backend": tracker.backend,
        "runtime": dataclasses.asdict(tracker.runtime),
        "sequences": names,
        "frames": frames,
        "ms_per_frame": round(1e3 * dt / max(frames, 1), 2),
        "out": str(out),
    }
    print(json.dumps(result) if args.json else "\n".join(f"{k}: {v}" for k, v in result.items()))
    return 0


def add_set_runtime_command(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "set-runtime",
        help="write a copy of a checkpoint with another run time (same weights, no optimiser "
        "state), e.g. a new training under a shipped tracker's run time before fit-appearance",
    )
    p.add_argument("--checkpoint", required=True, help="shipped name or checkpoint path")
    p.add_argument(
        "--runtime-from",
        metavar="TRACKER",
        help="take the whole run time stored in this shipped name or checkpoint",
    )
    p.add_argument(
        "--runtime",
        metavar="JSON",
        help="JSON object of fields of the run time's config (DetectionRuleConfig or "
        "MotrRuleConfig) to change (after --runtime-from)",
    )
    p.add_argument("--out", required=True, help="the checkpoint to write (not --checkpoint)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_set_runtime)


def _set_runtime(args: argparse.Namespace) -> int:
    from jitgym.tracking.model.checkpoint import load_checkpoint, save_checkpoint
    from jitgym.tracking.model.config import replace_runtime
    from jitgym.tracking.shipped import tracker_path

    try:
        if args.runtime_from is None and args.runtime is None:
            raise ValueError("give --runtime-from TRACKER and / or --runtime JSON")
        source, out = tracker_path(args.checkpoint), Path(args.out)
        if out.resolve() == source.resolve():
            raise ValueError(f"--out {out} is the --checkpoint itself; write a copy elsewhere")
        changes = _runtime_changes(args.runtime)
        loaded = load_checkpoint(source)
        runtime = loaded.config.runtime
        if args.runtime_from is not None:
            runtime = load_checkpoint(tracker_path(args.runtime_from)).config.runtime
        runtime = replace_runtime(runtime, **changes)  # validated here
    except (ValueError, FileNotFoundError) as error:  # CheckpointError is a ValueError
        print(f"jitgym track set-runtime: error: {error}", file=sys.stderr)
        return 2
    model = loaded.model
    model.config = model.config.replace(runtime=runtime)
    record = {"runtime_from": args.runtime_from, "changes": changes}
    meta = {**loaded.meta, "set_runtime": [*loaded.meta.get("set_runtime", []), record]}
    save_checkpoint(out, model, meta=meta)  # weights and provenance, no training state
    result = {"checkpoint": str(source), "out": str(out), **record}
    print(json.dumps(result) if args.json else f"wrote {out} ({record})")
    return 0


TRAIN_SUBCOMMANDS = (
    add_pretrain_command,
    add_train_command,
    add_tune_command,
    add_fit_association_command,
    add_fit_appearance_command,
    add_run_command,
    add_set_runtime_command,
)
