"""``jitgym perception record | fit | validate``: the perception-error model's commands."""

from __future__ import annotations

import argparse
import json


def _split(text: str) -> tuple[str, ...]:
    return tuple(part.strip() for part in text.split(",") if part.strip())


def _cmd_record(args: argparse.Namespace) -> int:
    from jitgym.bench.pem_record import record
    from jitgym.perception.pem.record import RecordSpec

    spec = RecordSpec(
        tracker=args.tracker,
        scenarios=_split(args.scenarios),
        episodes=args.episodes,
        max_steps=args.max_steps,
        seed_offset=args.seed_offset,
    )
    paths = record(
        spec,
        args.out,
        {"threads": args.threads},
        progress=not args.no_progress,
        backend=args.backend,
        address=args.address,
    )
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
    manifest = _json.loads((records / "manifest.json").read_text())
    card = Path(args.out).with_suffix(".md")
    card.write_text(model_card(model, manifest, args))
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


def model_card(model, manifest: dict, args: argparse.Namespace) -> str:
    """A short card for a fitted model: one fact per line."""
    from jitgym.perception.pem.record import FLIGHT_MIX, RECORD_SEED_BASE

    q = model.quality
    offset = manifest["seed_offset"]
    first = RECORD_SEED_BASE + offset
    factors = {
        k: ", ".join(q[k]["factors"]) or "none" for k in ("detection", "box", "switch", "fp_birth")
    }
    mix = ", ".join(f"{p} σ={n:g}" for p, n in FLIGHT_MIX)
    lines = [
        f"# Perception-error model of `{model.tracker}`",
        "",
        f'- Replays as: `perception="{model.tracker}-pem"` (or `"pem"` with this file\'s path).',
        f"- Recorded by: `jitgym perception record --tracker {manifest['tracker']} "
        f"--episodes {manifest['episodes']} --max-steps {manifest['max_steps']} "
        f"--seed-offset {offset} --out RECORDS`.",
        f"- Fitted by: `jitgym perception fit --records RECORDS --out {args.out}`.",
        f"- Scenarios: {', '.join(manifest['scenarios'])}.",
        f"- Flights: episode k flies the k-th of ({mix}), cycling.",
        f"- Env seeds: {first} to {first + manifest['episodes'] - 1}.",
        f"- Data: {q['episodes']} episodes, {q['frames']} frames, {q['detection']['samples']} "
        "person-frames with a visible person.",
        f"- Image size: {model.image_size[0]}×{model.image_size[1]} px.",
        f"- Detection rate: {q['detection']['rate']:.3f}; factors kept: {factors['detection']}.",
        f"- Box error: {q['box']['family']}; factors kept: {factors['box']}; "
        f"AR(1) dx, dy, dlogw, dlogh: {', '.join(f'{a:.2f}' for a in q['box']['ar1'])}.",
        f"- Identity switch rate per frame: {q['switch']['rate']:.4f}; factors kept: "
        f"{factors['switch']}; swap share {q['switch']['swap_share']:.2f}.",
        f"- Id kept on return after a gap: {q['returns']['keep_rate']:.2f} "
        f"({q['returns']['samples']} returns); by role, other people "
        f"{q['returns']['keep_rate_by_role'][0]:.2f}, the followed person "
        f"{q['returns']['keep_rate_by_role'][1]:.2f} ({q['returns']['target_samples']} returns).",
        "- Id exchanges: at the smaller of the two people's switch hazards (model.py, step 3).",
        f"- False positives per frame: {q['fp_birth']['fp_per_frame']:.3f}; survival per frame "
        f"{q['fp_birth']['survival']:.2f}; birth factors kept: "
        f"{factors['fp_birth']}.",
        "- Factors chosen by two-fold held-out log-likelihood (episodes split by parity):",
    ]
    for part in ("detection", "box", "switch", "fp_birth"):
        trail = "; ".join(f"{k} {v}" for k, v in q[part]["held_out_log_likelihood"].items())
        lines.append(f"  - {part}: {trail}.")
    lines.append("- Fidelity on held-out seeds: `jitgym perception validate` (docs/perception.md).")
    return "\n".join(lines) + "\n"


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
    from jitgym.scaling import add_backend_options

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
    add_backend_options(rec, "episodes", "one after another in this process")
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
