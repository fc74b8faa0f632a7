"""``jitgym perception record | fit | validate``: the perception-error model's commands."""

from __future__ import annotations

import argparse
import json


def _split(text: str) -> tuple[str, ...]:
    return tuple(part.strip() for part in text.split(",") if part.strip())


def _cmd_record(args: argparse.Namespace) -> int:
    from jitgym.perception.pem.record import RecordSpec, record

    spec = RecordSpec(
        tracker=args.tracker,
        scenarios=_split(args.scenarios),
        episodes=args.episodes,
        max_steps=args.max_steps,
        seed_offset=args.seed_offset,
    )
    paths = record(spec, args.out, {"threads": args.threads}, progress=not args.no_progress)
    result = {"out": str(args.out), "episodes": len(paths)}
    print(json.dumps(result) if args.json else f"recorded {len(paths)} episodes in {args.out}")
    return 0


def _cmd_fit(args: argparse.Namespace) -> int:
    import json as _json
    from pathlib import Path

    from jitgym.perception.pem.fit import fit_pem
    from jitgym.perception.pem.record import load_records

    records = Path(args.records)
    episodes = load_records(records)
    tracker = args.tracker or _json.loads((records / "manifest.json").read_text())["tracker"]
    model = fit_pem(episodes, tracker)
    model.save(args.out)
    q = model.quality
    result = {
        "out": str(args.out),
        "tracker": tracker,
        "episodes": q["episodes"],
        "frames": q["frames"],
        "detection_factors": q["detection"]["factors"],
        "box_factors": q["box"]["factors"],
        "box_family": q["box"]["family"],
        "switch_factors": q["switch"]["factors"],
        "fp_birth_factors": q["fp_birth"]["factors"],
        "detection_rate": q["detection"]["rate"],
        "switch_rate": q["switch"]["rate"],
        "fp_per_frame": q["fp_birth"]["fp_per_frame"],
    }
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:<20} {v}")
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from jitgym.perception.pem.model import PemModel
    from jitgym.perception.pem.record import load_records
    from jitgym.perception.pem.validate import format_fidelity, plot_fidelity, validate

    model = PemModel.load(_pem_path(args.pem))
    result = validate(model, load_records(args.records), replicates=args.replicates)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    table = format_fidelity(result)
    (out / "fidelity.md").write_text(table + "\n")
    (out / "fidelity.json").write_text(json.dumps(result, indent=1) + "\n")
    plot_fidelity(result, out / "fidelity.png")
    if args.json:
        print(json.dumps({"out": str(out), "checks": result["checks"]}))
    else:
        print(table)
        print(f"wrote {out / 'fidelity.md'}, {out / 'fidelity.json'}, {out / 'fidelity.png'}")
    return 0


def _pem_path(text: str):
    """A shipped tracker name (its shipped fit) or a file path."""
    from pathlib import Path

    from jitgym.perception.pem.backend import SHIPPED_PEMS, shipped_pem

    return shipped_pem(text) if text in SHIPPED_PEMS else Path(text)


def add_commands(sub: argparse._SubParsersAction) -> None:
    from jitgym.perception.pem.record import DEFAULT_SCENARIOS, RECORD_SEED_BASE, RecordSpec

    defaults = RecordSpec(tracker="jittrack")
    pp = sub.add_parser("perception", help="perception-error models of the shipped trackers")
    psub = pp.add_subparsers(dest="perception_command", required=True)
    rec = psub.add_parser(
        "record",
        help="fly env episodes with a tracker in the loop; write ground truth beside its tracks",
    )
    rec.add_argument("--tracker", default="jittrack", help="perception backend to record")
    rec.add_argument(
        "--scenarios", default=",".join(DEFAULT_SCENARIOS), help="comma-separated scenarios"
    )
    rec.add_argument("--episodes", type=int, default=defaults.episodes)
    rec.add_argument("--max-steps", type=int, default=defaults.max_steps, help="steps per episode")
    rec.add_argument(
        "--seed-offset",
        type=int,
        default=0,
        help=f"episode k resets with seed {RECORD_SEED_BASE} + offset + k",
    )
    rec.add_argument("--threads", type=int, default=1, help="the tracker's CPU threads")
    rec.add_argument("--out", required=True, help="folder (resumed when it holds the same run)")
    rec.add_argument("--no-progress", action="store_true")
    rec.add_argument("--json", action="store_true")
    rec.set_defaults(func=_cmd_record)

    fit = psub.add_parser("fit", help="fit a perception-error model to recorded episodes")
    fit.add_argument("--records", required=True, help="a `jitgym perception record` folder")
    fit.add_argument("--out", required=True, help="the model file to write (JSON)")
    fit.add_argument("--tracker", help="name stored in the file (default: the recording's)")
    fit.add_argument("--json", action="store_true")
    fit.set_defaults(func=_cmd_fit)

    val = psub.add_parser(
        "validate",
        help="per-frame fidelity by shake tercile: tracker vs PEM vs oracle on held-out records",
    )
    val.add_argument(
        "--pem", required=True, help="a shipped name (jittrack, motr-baseline) or a file"
    )
    val.add_argument("--records", required=True, help="held-out `jitgym perception record` folder")
    val.add_argument("--replicates", type=int, default=3, help="PEM replays per episode")
    val.add_argument("--out", required=True, help="folder for fidelity.md / .json / .png")
    val.add_argument("--json", action="store_true")
    val.set_defaults(func=_cmd_validate)
