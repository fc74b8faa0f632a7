"""The `jitgym` command line: demo, benchmarks, data sets and the tracker.

Every command prints a human-readable summary; with ``--json`` it prints one JSON object on the
last line instead.
"""

from __future__ import annotations

import argparse
import json
import sys


def _print_result(result: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(result))
        return
    width = max(len(k) for k in result)
    for k, v in result.items():
        print(f"{k:<{width}}  {v}")


def _cmd_demo(args: argparse.Namespace) -> int:
    from jitgym.scripted_demo import run_scripted_flight

    result = run_scripted_flight(args.out, seconds=args.seconds, seed=args.seed)
    _print_result(result, args.json)
    return 0


def _cmd_bench_sim(args: argparse.Namespace) -> int:
    from jitgym.bench.sim_bench import bench_sim

    _print_result(bench_sim(scenario=args.scenario, runs=args.runs), args.json)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jitgym", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="run the main demo and write videos and plots")
    demo.add_argument("--out", default="runs/demo", help="output folder")
    demo.add_argument("--seconds", type=float, default=30.0)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--json", action="store_true")
    demo.set_defaults(func=_cmd_demo)

    bench = sub.add_parser("bench", help="speed benchmarks (JSON with --json)")
    bsub = bench.add_subparsers(dest="bench", required=True)
    bs = bsub.add_parser("sim", help="physics real-time factor, render and LiDAR cost")
    bs.add_argument("--scenario", default="occlusion")
    bs.add_argument("--runs", type=int, default=5)
    bs.add_argument("--json", action="store_true")
    bs.set_defaults(func=_cmd_bench_sim)

    from jitgym.tracking.commands import add_commands as add_track_commands

    add_track_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
