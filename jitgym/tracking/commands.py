"""The ``jitgym track ...`` command group.

The main CLI calls :func:`add_commands` with its ``add_subparsers()`` object. Each subcommand
is a registrar ``add_<name>_command(track_subparsers) -> None`` that adds one parser and sets
``func=`` to a handler ``(args) -> int`` (the exit code). To add ``track train`` or
``track run`` later, write such a registrar in the module that owns the command and either
append it to :data:`TRACK_SUBCOMMANDS` or pass it through ``add_commands(..., extra=[...])``.
Handlers import their heavy dependencies (TrackEval, trackers, torch) when they run, so
building the parser stays cheap.

Exit codes: 0 success, 2 bad input (missing file, malformed row, an unfinished or missing
sequence in the ground-truth split; the message goes to stderr).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Iterable
from pathlib import Path

__all__ = [
    "TRACK_SUBCOMMANDS",
    "add_commands",
    "add_compare_command",
    "add_eval_command",
    "add_peers_command",
]

Registrar = Callable[[argparse._SubParsersAction], None]

_BAD_INPUT = 2


def add_commands(subparsers: argparse._SubParsersAction, extra: Iterable[Registrar] = ()) -> None:
    """Add the ``track`` group with its subcommands to the main CLI's subparsers.

    Args:
        subparsers: The object ``ArgumentParser.add_subparsers()`` returned.
        extra: More registrars (e.g. ``track train`` from the tracker module).
    """
    track = subparsers.add_parser(
        "track",
        help="multi-object tracking: scoring, peers",
        description="Multi-object tracking data, scoring and peer trackers.",
    )
    track_subparsers = track.add_subparsers(dest="track_command", metavar="COMMAND", required=True)
    for register in (*TRACK_SUBCOMMANDS, *extra):
        register(track_subparsers)


def _comma_list(text: str) -> list[str]:
    items = [item.strip() for item in text.split(",") if item.strip()]
    if not items:
        raise argparse.ArgumentTypeError(f"expected a comma-separated list, got {text!r}")
    return items


def _threshold_pair(text: str) -> tuple[float, float]:
    try:
        low, high = (float(v) for v in text.split(","))
    except ValueError as error:
        raise argparse.ArgumentTypeError(
            f"expected LOW,HIGH (two numbers, 0 ≤ LOW ≤ HIGH), got {text!r}"
        ) from error
    return low, high


def _add_split_arguments(parser: argparse.ArgumentParser) -> None:
    """``--gt`` (the ground-truth split) and ``--sequences`` (which of its sequences)."""
    parser.add_argument("--gt", type=Path, required=True, help="MOTChallenge split folder")
    parser.add_argument(
        "--sequences",
        type=_comma_list,
        default=None,
        help="comma-separated sequences to score (default: all in --gt)",
    )


def add_eval_command(track_subparsers: argparse._SubParsersAction) -> None:
    """Register ``track eval``."""
    parser = track_subparsers.add_parser(
        "eval",
        help="score MOT result files with TrackEval",
        description=(
            "Score tracker result files (<pred>/<seq>.txt) against MOTChallenge ground truth "
            "(<gt>/<seq>/gt/gt.txt) with TrackEval: HOTA, MOTA, MOTP, IDF1, MT, ML, FP, FN, "
            "IDs, recall, precision per sequence and combined, plus ID switches per 1,000 GT "
            "boxes by camera shake when the sequences have shake.txt."
        ),
    )
    _add_split_arguments(parser)
    parser.add_argument("--pred", type=Path, required=True, help="folder of <seq>.txt results")
    parser.add_argument(
        "--json", action="store_true", help="print the results as one JSON object on the last line"
    )
    parser.add_argument(
        "--jitter-png",
        type=Path,
        default=None,
        help="write the shake / ID-switch figure of the sequence with most IDs",
    )
    parser.add_argument(
        "--iou",
        type=float,
        default=0.5,
        help="IoU threshold of CLEAR and IDF1 matches (default 0.5)",
    )
    parser.add_argument(
        "--no-preprocess",
        action="store_true",
        help="skip MOTChallenge preprocessing (score every GT row with flag 1)",
    )
    parser.add_argument(
        "--shake-measure",
        choices=("rotation_deg", "displacement_px"),
        default="rotation_deg",
        help="shake column that bins the jitter analysis",
    )
    parser.add_argument(
        "--shake-bins",
        choices=("terciles", "fixed"),
        default="terciles",
        help="bin edges: terciles of the shake, or fixed thresholds",
    )
    parser.add_argument(
        "--shake-thresholds",
        type=_threshold_pair,
        default=None,
        metavar="LOW,HIGH",
        help="fixed bin edges, implies --shake-bins fixed (default edges per measure)",
    )
    parser.add_argument(
        "--min-height",
        type=float,
        default=0.0,
        metavar="PX",
        help="analysis: ignore GT people shorter than PX pixels, as MOTChallenge distractors "
        "(default 0: score every box)",
    )
    parser.set_defaults(func=_run_eval)


def _run_eval(args: argparse.Namespace) -> int:
    from jitgym.tracking.data.motchallenge import check_split_complete
    from jitgym.tracking.evaluation import (
        EvaluationConfig,
        evaluate,
        format_results_table,
        plot_jitter_figure,
    )

    try:
        config = EvaluationConfig(
            iou_threshold=args.iou,
            preprocess=not args.no_preprocess,
            shake_measure=args.shake_measure,
            # Giving thresholds implies fixed bins.
            shake_bins="fixed" if args.shake_thresholds is not None else args.shake_bins,
            shake_thresholds=args.shake_thresholds,
            min_height_px=args.min_height,
        )
        # An unfinished or missing sequence is refused, not skipped (a killed writer's).
        check_split_complete(args.gt, args.sequences)
        results = evaluate(args.gt, args.pred, args.sequences, config)
        figure = None
        if args.jitter_png is not None:
            figure = plot_jitter_figure(results, args.jitter_png)
    except (FileNotFoundError, ValueError) as error:
        print(f"jitgym track eval: error: {error}", file=sys.stderr)
        return _BAD_INPUT
    print(format_results_table(results))
    if figure is not None:
        print(f"jitter figure: {figure}")
    if args.json:
        summary = results.to_dict()
        summary["jitter_png"] = None if figure is None else str(figure)
        print(json.dumps(summary))
    return 0


def add_peers_command(track_subparsers: argparse._SubParsersAction) -> None:
    """Register ``track peers``."""
    from jitgym.tracking.data.motchallenge import GT_FORMAT

    parser = track_subparsers.add_parser(
        "peers",
        help="run SORT / ByteTrack / OC-SORT / BoT-SORT on detections",
        description=(
            "Run tracking-by-detection peers from the `trackers` package on every sequence of "
            f"a MOTChallenge split (<seq>/gt/gt.txt rows {GT_FORMAT}) and write "
            "<out>/<tracker>/<seq>.txt result files plus <out>/detections/<seq>.txt."
        ),
    )
    parser.add_argument(
        "--seq-root",
        type=Path,
        required=True,
        help="MOTChallenge split folder (sequences with images)",
    )
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument(
        "--trackers",
        type=_comma_list,
        default="sort,bytetrack,ocsort,botsort",
        help="comma-separated peers (default: sort,bytetrack,ocsort,botsort)",
    )
    parser.add_argument(
        "--detector",
        choices=("noisy-gt", "model"),
        default="noisy-gt",
        help=(
            "detection source: noisy-gt (ground truth with seeded noise, the default) or model "
            "(a JitTrack / MOTR checkpoint decoding every frame alone, score threshold + NMS)"
        ),
    )
    parser.add_argument(
        "--checkpoint",
        default=None,
        metavar="NAME_OR_PT",
        help="model: shipped tracker (jittrack, motr-baseline) or a .pt checkpoint path "
        "(required with --detector model)",
    )
    parser.add_argument(
        "--min-score",
        type=float,
        default=0.1,
        help="model: lowest kept detection score, in [0, 1] (default 0.1, low so that "
        "ByteTrack gets its low-score second stage)",
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=2,
        help="model: torch CPU threads (default 2)",
    )
    parser.add_argument("--seed", type=int, default=0, help="detector seed (default 0)")
    parser.add_argument(
        "--miss-rate",
        type=float,
        default=0.1,
        help="noisy-gt: probability of missing a box (default 0.1)",
    )
    parser.add_argument(
        "--false-positives",
        type=float,
        default=0.5,
        help="noisy-gt: mean false positives per frame (default 0.5)",
    )
    parser.add_argument(
        "--box-noise",
        type=float,
        default=0.05,
        help="noisy-gt: box noise std as a fraction of box size (default 0.05)",
    )
    parser.add_argument(
        "--tune-val",
        type=Path,
        default=None,
        help="validation split: choose each peer's thresholds there (MOTA + IDF1 over "
        "jitgym.tracking.peers.PEER_TUNE_GRID) before running on --seq-root",
    )
    parser.add_argument(
        "--tune-sequences",
        type=int,
        default=3,
        help="with --tune-val: validation sequences used (default 3, as `track tune`)",
    )
    parser.add_argument(
        "--eval",
        action="store_true",
        help="score every tracker against --seq-root and print a table",
    )
    parser.add_argument(
        "--json",
        action="store_true",
        help="with --eval: print the scores as one JSON object on the last line",
    )
    parser.set_defaults(func=_run_peers)


def _run_peers(args: argparse.Namespace) -> int:
    from jitgym.tracking.data.motchallenge import check_split_complete, read_motchallenge_split
    from jitgym.tracking.peers import (
        PEER_TRACKERS,
        Detector,
        ModelDetector,
        NoisyDetectorConfig,
        NoisyGroundTruthDetector,
        run_peers,
        tune_peers,
    )

    names: list[str] = args.trackers
    try:
        unknown = [n for n in names if n not in PEER_TRACKERS]
        if unknown:
            raise ValueError(f"unknown trackers {unknown}; choose from {', '.join(PEER_TRACKERS)}")
        detector: Detector
        if args.detector == "model":
            if args.checkpoint is None:
                raise ValueError(
                    "--detector model needs --checkpoint (a shipped tracker such as jittrack "
                    "or motr-baseline, or a .pt checkpoint path)"
                )
            detector = ModelDetector(
                args.checkpoint, min_score=args.min_score, threads=args.threads
            )
        else:
            if args.checkpoint is not None:
                raise ValueError(
                    f"--checkpoint {args.checkpoint} is only used with --detector model "
                    f"(got --detector {args.detector})"
                )
            detector = NoisyGroundTruthDetector(
                NoisyDetectorConfig(
                    miss_rate=args.miss_rate,
                    false_positives_per_frame=args.false_positives,
                    box_noise_std=args.box_noise,
                ),
                seed=args.seed,
            )
        # The model detector reads every frame; BoT-SORT reads them for its motion compensation.
        check_split_complete(args.seq_root)
        sequences = read_motchallenge_split(
            args.seq_root, require_images=args.detector == "model" or "botsort" in names
        )
        tuned: dict = {}
        if args.tune_val is not None:
            if args.tune_sequences < 1:
                raise ValueError(f"--tune-sequences must be >= 1, got {args.tune_sequences}")
            val = read_motchallenge_split(args.tune_val, require_images=True)
            tuned = tune_peers(val[: args.tune_sequences], args.tune_val, names, detector)
            for name, (best, _) in tuned.items():
                print(f"{name}: tuned on {args.tune_val}: {best}")
        overrides = {name: best for name, (best, _) in tuned.items()}
        result_dirs = run_peers(sequences, args.out, names, detector, overrides)
    except (FileNotFoundError, ValueError) as error:
        print(f"jitgym track peers: error: {error}", file=sys.stderr)
        return _BAD_INPUT
    for name, folder in result_dirs.items():
        print(f"{name}: {len(sequences)} result files in {folder}")
    if not args.eval:
        return 0

    from jitgym.tracking.evaluation import evaluate

    scores = {}
    try:
        for name, folder in result_dirs.items():
            scores[name] = evaluate(args.seq_root, folder).combined
    except (FileNotFoundError, ValueError) as error:
        print(f"jitgym track peers: error: {error}", file=sys.stderr)
        return _BAD_INPUT
    width = max(len("tracker"), *(len(n) for n in scores))
    print(
        f"{'tracker':<{width}} {'HOTA':>7} {'MOTA':>7} {'MOTP':>7} {'IDF1':>7} {'IDs':>6} "
        f"{'FP':>7} {'FN':>7}"
    )
    for name, s in scores.items():
        print(
            f"{name:<{width}} {s.hota:7.2f} {s.mota:7.2f} {s.motp:7.2f} {s.idf1:7.2f} "
            f"{s.id_switches:6d} {s.false_positives:7d} {s.false_negatives:7d}"
        )
    if args.json:
        from dataclasses import asdict

        out = {name: asdict(s) for name, s in scores.items()}
        for name, (best, rows) in tuned.items():
            out[name]["tuned"] = {"overrides": best, "grid": rows}
        print(json.dumps(out))
    return 0


def add_compare_command(track_subparsers: argparse._SubParsersAction) -> None:
    """Register ``track compare``."""
    parser = track_subparsers.add_parser(
        "compare",
        help="two trackers' scores with paired bootstrap intervals",
        description=(
            "Score two result folders against the same MOTChallenge ground truth with TrackEval "
            "and compare them: per metric (HOTA, MOTA, IDF1, IDs, FP, FN, ID switches per "
            "1,000 GT boxes under high camera shake) the difference a - b, its percentile "
            "interval over draws of the sequences with replacement (the same draw for both), "
            "and the fraction of draws in which a is better. The intervals cover which "
            "sequences the split holds, not training noise."
        ),
    )
    _add_split_arguments(parser)
    parser.add_argument(
        "--pred",
        type=Path,
        action="append",
        required=True,
        help="folder of <seq>.txt results; give it twice (a, then b)",
    )
    parser.add_argument(
        "--name", action="append", default=None, help="names of a and b (default: folder names)"
    )
    parser.add_argument("--iou", type=float, default=0.5, help="IoU threshold (default 0.5)")
    parser.add_argument("--resamples", type=int, default=2000, help="bootstrap draws (>= 100)")
    parser.add_argument(
        "--confidence", type=float, default=0.95, help="interval coverage in (0, 1)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the draws")
    parser.add_argument(
        "--json", action="store_true", help="print the comparison as one JSON object last"
    )
    parser.set_defaults(func=_run_compare)


def _run_compare(args: argparse.Namespace) -> int:
    from jitgym.tracking.comparison import format_comparison_table, paired_bootstrap
    from jitgym.tracking.data.motchallenge import check_split_complete
    from jitgym.tracking.evaluation import EvaluationConfig, evaluate

    prefix = "jitgym track compare: error:"
    if len(args.pred) != 2:
        print(f"{prefix} give --pred exactly twice (a, b), got {len(args.pred)}", file=sys.stderr)
        return _BAD_INPUT
    names = args.name if args.name is not None else [p.name for p in args.pred]
    if len(names) != 2:
        print(f"{prefix} give --name twice (a, b) or not at all, got {names}", file=sys.stderr)
        return _BAD_INPUT
    try:
        config = EvaluationConfig(iou_threshold=args.iou)
        check_split_complete(args.gt, args.sequences)
        a, b = (evaluate(args.gt, pred, args.sequences, config) for pred in args.pred)
        comparison = paired_bootstrap(
            a,
            b,
            resamples=args.resamples,
            confidence=args.confidence,
            seed=args.seed,
            names=(names[0], names[1]),
        )
    except (FileNotFoundError, ValueError) as error:
        print(f"{prefix} {error}", file=sys.stderr)
        return _BAD_INPUT
    print(format_comparison_table(comparison))
    if args.json:
        print(json.dumps(comparison.to_dict()))
    return 0


TRACK_SUBCOMMANDS: tuple[Registrar, ...] = (
    add_eval_command,
    add_compare_command,
    add_peers_command,
)
"""Registrars of the built-in ``track`` subcommands, in ``--help`` order."""
