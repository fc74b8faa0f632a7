"""The `jitgym` command line: demo, benchmarks, data sets and the tracker.

Every command prints a human-readable summary; with ``--json`` it prints one JSON object on the
last line instead.

Errors: a user error (a bad value, a missing or unreadable input, a refused output folder) is
printed as one line ``jitgym <command>: error: <message>`` on stderr with exit status 2 and no
traceback; ``--debug`` (anywhere on the command line) prints the traceback too. A user error is
any ``ValueError`` (:class:`jitgym.errors.JitGymUserError` among them), ``FileNotFoundError``,
``NotADirectoryError``, ``IsADirectoryError``, ``PermissionError`` or ``ImportError`` a command
raises; a failed write (:class:`jitgym.outputs.OutputWriteError`) is one line with status 1;
Ctrl-C is one line with status 130.
"""

from __future__ import annotations

import argparse
import json
import sys
import traceback

from jitgym.scaling import add_backend_options

USER_ERRORS = (
    ValueError,
    FileNotFoundError,
    NotADirectoryError,
    IsADirectoryError,
    PermissionError,
    ImportError,
)
"""What :func:`main` reports as a user error (one line, exit status 2)."""


def _count(minimum: int):
    """An argparse type: an int ≥ ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be ≥ {minimum}, got {value}")
        return value

    parse.__name__ = f"int ≥ {minimum}"
    return parse


def _print_result(result: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(result))
        return
    width = max(len(k) for k in result)
    for k, v in result.items():
        print(f"{k:<{width}}  {v}")


def _report_follow(result, paths: dict[str, str], args: argparse.Namespace) -> int:
    """Print a follow benchmark's table, what it wrote and (``--json``) its summary."""
    from jitgym.bench.follow import format_table, summary_json

    print(format_table(result.summary))
    print(f"wrote {', '.join(paths.values())} ({result.wall_s:.0f} s)")
    if args.json:
        extra = {"outputs": paths, "seed_start": args.seed_start}
        if hasattr(args, "env_version"):
            extra["env_id"] = f"jitgym/Follow-v{args.env_version}"
        print(json.dumps(summary_json(result, **extra)))
    return 0


def _add_episode_options(
    parser: argparse.ArgumentParser, seed_help: str, seed_default: int | None = 0
) -> None:
    """Options shared by the demo and the follow benchmark: seeds, workers, time limit."""
    parser.add_argument("--seed-start", type=int, default=seed_default, help=seed_help)
    parser.add_argument("--workers", type=int, default=2, help="worker processes")
    parser.add_argument(
        "--max-episode-steps",
        type=int,
        default=None,
        help="step limit, shorter than the env's episode_s only (default: episode_s, 50 s = 500 "
        "steps at 10 Hz)",
    )


def _cmd_demo(args: argparse.Namespace) -> int:
    from jitgym.demo import run_demo

    result, paths = run_demo(
        args.out,
        policies=_split(args.policies) if args.policies else None,
        scenario=args.scenario,
        perception=args.perception,
        episodes=args.episodes,
        seed_start=args.seed_start,
        workers=args.workers,
        videos=not args.no_videos,
        max_episode_steps=args.max_episode_steps,
        progress=not args.no_progress,
    )
    return _report_follow(result, paths, args)


def _cmd_bench_sim(args: argparse.Namespace) -> int:
    from jitgym.bench.sim_bench import bench_sim

    _print_result(bench_sim(scenario=args.scenario, runs=args.runs, ground=args.ground), args.json)
    return 0


def _cmd_dataset_make(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    from jitgym.tracking.data.synthetic import DEFAULT_SEQUENCES, DatasetSpec, make_dataset

    spec = DatasetSpec(
        out=Path(args.out),
        split=args.split,
        sequences=args.sequences or DEFAULT_SEQUENCES[args.split],
        frames=args.frames,
        seed=args.seed,
        jitter=args.jitter,
        scenario=args.scenario,
        ground=args.ground,
    )
    t0 = time.perf_counter()
    stats = make_dataset(
        spec,
        workers=args.workers,
        overwrite=args.overwrite,
        resume=args.resume,
        backend=args.backend,
        address=args.address,
    )
    result = {
        "out": str(spec.out / spec.split),
        "sequences": len(stats),
        "frames": spec.frames,
        "boxes": sum(s["boxes"] for s in stats),
        "jitter_levels": {
            lv: sum(s["jitter"] == lv for s in stats) for lv in ("low", "medium", "high")
        },
        "seconds": round(time.perf_counter() - t0, 1),
    }
    _print_result(result, args.json)
    return 0


def _cmd_bench_env(args: argparse.Namespace) -> int:
    from jitgym.bench.env_bench import bench_env

    if args.num_envs:
        from jitgym.bench.vector_bench import bench_vector

        sizes = [int(v) for v in args.num_envs.split(",") if v.strip()]
        result = bench_vector(
            sizes, perception=args.perception, scenario=args.scenario, runs=args.runs,
            steps=args.steps,
        )  # fmt: skip
        _print_result(result, args.json)
        return 0
    _print_result(
        bench_env(
            perception=args.perception,
            scenario=args.scenario,
            runs=args.runs,
            steps=args.steps,
            ground=args.ground,
        ),
        args.json,
    )
    return 0


def _cmd_bench_tracker(args: argparse.Namespace) -> int:
    from jitgym.tracking.model.bench import bench_tracker
    from jitgym.tracking.shipped import SHIPPED_TRACKERS, tracker_path

    try:
        checkpoint = tracker_path(args.tracker)  # a shipped name's file is checked there
        if args.tracker not in SHIPPED_TRACKERS and not checkpoint.is_file():
            raise FileNotFoundError(
                f"{args.tracker!r} is neither a shipped tracker {list(SHIPPED_TRACKERS)} nor "
                "a checkpoint file"
            )
        timing = bench_tracker(
            n_frames=args.frames,
            threads=args.threads,
            warmup=args.warmup,
            checkpoint=checkpoint,
            runs=args.runs,
            backend=args.backend,
        )
    except (FileNotFoundError, ValueError, ImportError) as error:  # CheckpointError: ValueError
        print(f"jitgym bench tracker: error: {error}", file=sys.stderr)
        return 2
    result = {
        "benchmark": "tracker",
        "tracker": args.tracker,
        "checkpoint": str(checkpoint),
        **timing,
    }
    if args.json:
        print(json.dumps(result))
        return 0
    w, h = result["image_wh"]
    print(
        f"{args.tracker}: median {result['median_ms']:.2f} ms/frame at {w}x{h} "
        f"(min {result['min_ms']:.2f}, p90 {result['p90_ms']:.2f}; {result['runs']} runs of "
        f"{result['frames']} frames, "
        f"{result['threads']} threads, {result['parameters'] / 1e6:.2f} M parameters, "
        f"{result['backend']} backend)"
    )
    return 0


def _cmd_bench_soak(args: argparse.Namespace) -> int:
    from jitgym.bench.env_bench import soak

    result = soak(resets=args.resets, steps=args.steps, scenario=args.scenario)
    _print_result(result, args.json)
    return 0 if result["exceptions"] == 0 else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jitgym", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser(
        "demo",
        help="the full loop: planner vs the learned policy with JitTrack in occlusion",
        description="Fly the planner baseline and the shipped learned policies through a "
        "scenario with a frozen tracker in the loop; print the comparison table and write the "
        "CSVs, the success chart and one video per policy.",
    )
    demo.add_argument("--out", default="runs/demo", help="output folder")
    demo.add_argument(
        "--policies", default=None, help="comma list (default: planner + the shipped policies)"
    )
    demo.add_argument("--scenario", default="occlusion")
    demo.add_argument("--perception", default="jittrack", help="perception backend")
    demo.add_argument("--episodes", type=int, default=3, help="episodes per policy")
    _add_episode_options(demo, "first env seed")
    demo.add_argument("--no-videos", action="store_true", help="skip the videos")
    demo.add_argument("--no-progress", action="store_true", help="no progress bars")
    demo.add_argument("--json", action="store_true")
    demo.set_defaults(func=_cmd_demo)

    bench = sub.add_parser("bench", help="speed benchmarks (JSON with --json)")
    bsub = bench.add_subparsers(dest="bench", required=True)
    bs = bsub.add_parser("sim", help="physics real-time factor, render and LiDAR cost")
    bs.add_argument("--scenario", default="occlusion")
    bs.add_argument("--runs", type=int, default=5)
    bs.add_argument(
        "--ground",
        default="mesh",
        choices=["mesh", "analytic"],
        help="the ground rasterised by TinyRenderer or ray-cast by the camera (jitgym.sim.ground)",
    )
    bs.add_argument("--json", action="store_true")
    bs.set_defaults(func=_cmd_bench_sim)
    be = bsub.add_parser("env", help="env steps/s with a per-stage breakdown")
    be.add_argument("--perception", default="oracle")
    be.add_argument("--scenario", default="occlusion")
    be.add_argument("--runs", type=int, default=5)
    be.add_argument("--steps", type=int, default=300)
    be.add_argument(
        "--ground",
        default="analytic",
        choices=["mesh", "analytic"],
        help="the env's ground_render (analytic: ray-cast, the env's default)",
    )
    be.add_argument(
        "--num-envs",
        default="",
        help="comma-separated N: the batched vector env at each N, side by side with the "
        "single env and SubprocVecEnv(2)",
    )
    be.add_argument("--json", action="store_true")
    be.set_defaults(func=_cmd_bench_env)
    bt = bsub.add_parser("tracker", help="tracker inference: median ms per frame (update)")
    bt.add_argument("--tracker", default="jittrack", help="shipped name or checkpoint path")
    bt.add_argument("--threads", type=int, default=2, help="torch (and ONNX Runtime) threads")
    bt.add_argument(
        "--backend",
        default="auto",
        choices=["auto", "onnx", "torch"],
        help="the network's runner (auto: onnx when installed, as load_tracker does)",
    )
    bt.add_argument("--frames", type=int, default=30, help="timed frames")
    bt.add_argument("--warmup", type=int, default=5, help="untimed frames first")
    bt.add_argument(
        "--runs", type=int, default=5, help="timed runs in one process; median of their medians"
    )
    bt.add_argument("--json", action="store_true")
    bt.set_defaults(func=_cmd_bench_tracker)
    bk = bsub.add_parser("soak", help="many resets and steps: RSS growth and exceptions")
    bk.add_argument("--resets", type=_count(1), default=1000, help="resets (≥ 1)")
    bk.add_argument("--steps", type=_count(0), default=20_000, help="env steps in all (≥ 0)")
    bk.add_argument("--scenario", default="occlusion")
    bk.add_argument("--json", action="store_true")
    bk.set_defaults(func=_cmd_bench_soak)

    ds = sub.add_parser("dataset", help="synthetic jittered MOT data sets")
    dsub = ds.add_subparsers(dest="dataset", required=True)
    dm = dsub.add_parser("make", help="render sequences in MOTChallenge layout")
    dm.add_argument("--out", required=True, help="root folder; sequences go to OUT/SPLIT/")
    dm.add_argument("--split", required=True, choices=["train", "val", "test"])
    dm.add_argument(
        "--sequences",
        type=_count(1),
        default=None,
        help="number of sequences (default: train 60, val 10, test 20)",
    )
    dm.add_argument("--frames", type=int, default=200, help="frames per sequence (10 fps)")
    dm.add_argument("--seed", type=int, default=0)
    dm.add_argument(
        "--ground",
        default="mesh",
        choices=["mesh", "analytic"],
        help="the ground rasterised by TinyRenderer (as the shipped data) or ray-cast (as the env)",
    )
    dm.add_argument("--jitter", default="mixed", choices=["none", "low", "medium", "high", "mixed"])
    dm.add_argument("--scenario", default="crowd")
    dm.add_argument("--workers", type=_count(1), default=None, help="processes (default: up to 2)")
    add_backend_options(dm, "sequences", "--workers processes")
    dm_mode = dm.add_mutually_exclusive_group()
    dm_mode.add_argument(
        "--overwrite", action="store_true", help="clear OUT/SPLIT first if it holds anything"
    )
    dm_mode.add_argument(
        "--resume",
        action="store_true",
        help="keep the complete sequences in OUT/SPLIT (same settings) and render the rest",
    )
    dm.add_argument("--json", action="store_true")
    dm.set_defaults(func=_cmd_dataset_make)

    from jitgym.tracking.ablation import add_ablation_command
    from jitgym.tracking.commands import add_commands as add_track_commands
    from jitgym.tracking.train_commands import TRAIN_SUBCOMMANDS

    add_track_commands(sub, extra=(*TRAIN_SUBCOMMANDS, add_ablation_command))
    _add_follow_commands(sub, bsub)
    from jitgym.bench.pem_commands import add_commands as add_perception_commands

    add_perception_commands(sub)
    return parser


def _split(text: str) -> list[str]:
    return [part.strip() for part in text.split(",") if part.strip()]


def _cmd_bench_planner(args: argparse.Namespace) -> int:
    from jitgym.bench.follow import bench_planner

    result = bench_planner(
        episodes=args.episodes,
        scenario=args.scenario,
        perception=args.perception,
        seed_start=args.seed_start,
        max_episode_steps=args.max_episode_steps,
        synthetic_scenes=args.synthetic_scenes,
        progress=not args.no_progress,
    )
    if args.json:
        print(json.dumps(result))
        return 0
    for section in ("env", "synthetic"):
        print(f"[{section}]")
        _print_result(result[section], False)
    print(f"meets_targets  {result['meets_targets']}  {result['targets']}")
    return 0


RL_EVAL_SEED_START = 100_000
"""First seed of ``--preset rl``: ``train_rl.py`` resets its envs with ``seed + i`` (i < n_envs)
and its evaluation env with 10,000 + seed once, then draws every later scene from the envs'
generators, so no training run resets to seeds 100,000 and up."""

FAULT_SETTINGS = [
    {},
    {"camera_drop_prob": 0.2},
    {"lidar_drop_prob": 0.3},
    {"perception_latency_steps": 3},
]
"""The env settings of ``--preset faults``: none, then one sensor fault each (FollowConfig's
``camera_drop_prob``, ``lidar_drop_prob``, ``perception_latency_steps``)."""

FOLLOW_PRESETS = {
    "paper": {
        "policies": "planner",
        "scenarios": "occlusion",
        "perception": "jittrack,motr-baseline",
        "episodes": 50,
    },
    "rl": {
        "policies": "planner,ppo-follow",
        "scenarios": "straight,turning,occlusion,aggressive,cluttered",
        "perception": "jittrack,oracle,jittrack-pem",
        "episodes": 50,
        "seed_start": RL_EVAL_SEED_START,
    },
    "faults": {
        "policies": "planner,ppo-follow",
        "scenarios": "occlusion,aggressive",
        "perception": "jittrack-pem",
        "episodes": 50,
        "seed_start": RL_EVAL_SEED_START,
        "env_kwargs": FAULT_SETTINGS,
    },
}
"""Named settings of ``jitgym benchmark follow --preset``. ``paper``: the JitTrack paper's
closed-loop experiment (the planner following a person through occlusions with JitTrack vs
the MOTR baseline; the paper flew 10 flights each, 90 % vs 0 % success). ``rl``: the planner
against the shipped learned policy in five scenarios with the tracker, the oracle and the
tracker's perception-error model, on seeds no training run resets to. ``faults``: the planner
and the shipped learned policy in ``occlusion`` and ``aggressive`` with the tracker's
perception-error model, a row per sensor fault of :data:`FAULT_SETTINGS`, on the same
seeds."""


def _env_settings(value: object) -> list[dict] | None:
    """``--env-kwargs``: a JSON object of FollowConfig fields (one setting) or a list of them
    (a row each); a preset gives the list itself. None when not given."""
    if value is None:
        return None
    if isinstance(value, str):
        try:
            value = json.loads(value)
        except json.JSONDecodeError as error:
            raise ValueError(
                f"--env-kwargs must be a JSON object of FollowConfig fields or a list of them, "
                f"got {value!r} ({error.msg})"
            ) from None
    if isinstance(value, dict):
        return [value]
    if isinstance(value, list) and all(isinstance(v, dict) for v in value):
        return value
    raise ValueError(
        "--env-kwargs must be a JSON object of FollowConfig fields (e.g. "
        f"'{{\"camera_drop_prob\": 0.2}}') or a list of them, got {value!r}"
    )


def _cmd_benchmark_follow(args: argparse.Namespace) -> int:
    from jitgym.bench.follow import run_benchmark, write_outputs, write_videos

    if args.preset is not None:
        for key, value in FOLLOW_PRESETS[args.preset].items():
            if getattr(args, key) is None:
                setattr(args, key, value)
    for key, default in (
        ("policies", "pursuit,planner"),
        ("scenarios", "straight,turning,cluttered"),
        ("perception", "oracle"),
        ("episodes", 50),
        ("seed_start", 0),
    ):
        if getattr(args, key) is None:
            setattr(args, key, default)
    from jitgym.outputs import OutputFolder

    # One run per folder: refused up front if --out holds another run (or is being written);
    # with --overwrite the old results are removed only once the new ones are ready.
    output = OutputFolder(args.out, overwrite=args.overwrite, resume_flag=None, defer_clear=True)
    with output:
        result = run_benchmark(
            policies=_split(args.policies),
            scenarios=_split(args.scenarios),
            perceptions=_split(args.perception),
            episodes=args.episodes,
            seed_start=args.seed_start,
            workers=args.workers,
            max_episode_steps=args.max_episode_steps,
            progress=not args.no_progress,
            tracker_rule=args.tracker_rule,
            vec_env=args.vec_env,
            ray_caster="analytic" if args.vec_env == "batched" else "bullet",
            num_envs=args.num_envs,
            trust_files=args.trust_files,
            env_version=args.env_version,
            backend=args.backend,
            address=args.address,
            env_settings=_env_settings(args.env_kwargs),
        )
        if args.overwrite:
            output.clear()
        paths = write_outputs(result, args.out)
        if not args.no_videos:
            videos = write_videos(
                result,
                args.out,
                args.max_episode_steps,
                progress=not args.no_progress,
                tracker_rule=args.tracker_rule,
                ray_caster="analytic" if args.vec_env == "batched" else "bullet",
                trust_files=args.trust_files,
                env_version=args.env_version,
            )
            paths.update({f"video_{name}": path for name, path in videos.items()})
    return _report_follow(result, paths, args)


def _add_follow_commands(sub, bsub) -> None:
    """``jitgym bench planner`` and ``jitgym benchmark follow``."""
    bp = bsub.add_parser("planner", help="replanning time in the env loop and synthetic scenes")
    bp.add_argument("--episodes", type=int, default=5, help="env episodes (planner policy)")
    bp.add_argument("--scenario", default="cluttered")
    bp.add_argument("--perception", default="oracle")
    bp.add_argument("--seed-start", type=int, default=0, help="first env seed")
    bp.add_argument(
        "--max-episode-steps",
        type=int,
        default=None,
        help="step limit, shorter than the env's episode_s only (default: episode_s, 50 s = 500 "
        "steps at 10 Hz)",
    )
    bp.add_argument("--synthetic-scenes", type=int, default=50, help="scenes of the core bench")
    bp.add_argument("--no-progress", action="store_true", help="no progress bar")
    bp.add_argument("--json", action="store_true")
    bp.set_defaults(func=_cmd_bench_planner)

    bm = sub.add_parser("benchmark", help="closed-loop benchmarks (tables, CSV, charts)")
    bmsub = bm.add_subparsers(dest="benchmark", required=True)
    bf = bmsub.add_parser(
        "follow", help="follow policies over seeds: success (Wilson 95 %%), mislead, lost, ..."
    )
    bf.add_argument(
        "--preset",
        choices=sorted(FOLLOW_PRESETS),
        help="named settings (paper: occlusion, planner, jittrack vs motr-baseline, 50 "
        "episodes; rl: planner vs ppo-follow in five scenarios, jittrack / oracle / "
        "jittrack-pem, 50 episodes from seed 100000; faults: planner vs ppo-follow in "
        "occlusion and aggressive with jittrack-pem, a row per sensor fault (none, "
        "camera_drop_prob 0.2, lidar_drop_prob 0.3, perception_latency_steps 3), 50 episodes "
        "from seed 100000); flags given explicitly win",
    )
    bf.add_argument(
        "--policies",
        help="comma-separated (default pursuit,planner): shipped names (planner, pursuit, "
        "ppo-follow, ...), paths to policy folders, train_rl.py run folders or SB3 / "
        "sb3-contrib .zip files (with --trust-files), or module:callable",
    )
    bf.add_argument(
        "--trust-files",
        action="store_true",
        help="allow policy files that unpickle (a raw SB3 .zip, a VecNormalize .pkl: they can "
        "run code): for files you trust only; each is named in a warning",
    )
    bf.add_argument("--scenarios", help="comma-separated (default straight,turning,cluttered)")
    bf.add_argument("--perception", help="comma-separated backend names (default oracle)")
    bf.add_argument("--episodes", type=int, help="episodes (seeds) per combination (default 50)")
    bf.add_argument(
        "--tracker-rule",
        choices=("shipped", "motr"),
        default="shipped",
        help="the trained trackers' run time: shipped (the file's) or motr (MOTR's track-query "
        "rule over the same weights, no run-time add-ons)",
    )
    bf.add_argument(
        "--vec-env",
        choices=("single", "batched"),
        default="single",
        help="batched: the image-free perception combinations (oracle, *-pem) fly in the "
        "batched vector env (--num-envs slots, this process) and every episode casts rays "
        "analytically, as the batched env does",
    )
    bf.add_argument("--num-envs", type=int, default=16, help="slots of the batched env")
    bf.add_argument(
        "--env-kwargs",
        metavar="JSON",
        help="FollowConfig fields for every episode, a JSON object (e.g. "
        "'{\"camera_drop_prob\": 0.2}'), or a JSON list of objects: each list item is an env "
        "setting flown on the same seeds, a row each, named in the env_setting column ({} : "
        "none, the defaults)",
    )
    bf.add_argument(
        "--env-version",
        type=int,
        choices=(0, 1),
        default=1,
        help="the env's version: 1 (jitgym/Follow-v1: success also within follow distance ± 2 m "
        "on 80 %% of the steps) or 0 (without the distance band)",
    )
    _add_episode_options(
        bf, "episode k uses reset(seed=k) (default 0; --preset rl: 100000)", seed_default=None
    )
    add_backend_options(bf, "single-env episodes", "--workers processes")
    bf.add_argument("--out", default="runs/benchmark", help="folder for the CSVs and the chart")
    bf.add_argument(
        "--overwrite",
        action="store_true",
        help="replace what --out holds (cleared once the new results are ready); without it a "
        "non-empty --out is refused",
    )
    bf.add_argument("--no-progress", action="store_true", help="no progress bar")
    bf.add_argument(
        "--no-videos", action="store_true", help="skip the representative-episode videos"
    )
    bf.add_argument("--json", action="store_true", help="one JSON object on the last line")
    bf.set_defaults(func=_cmd_benchmark_follow)


def _label_commands(parser: argparse.ArgumentParser) -> None:
    """Give every subcommand's namespace its program name (``jitgym track run``) for errors."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                sub.set_defaults(_prog=sub.prog)
                _label_commands(sub)


def _one_line(error: BaseException) -> str:
    text = " ".join(part.strip() for part in str(error).splitlines() if part.strip())
    return text or type(error).__name__


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns its exit status. User errors are one line on stderr and
    status 2 (see the module docstring); ``--debug`` anywhere before ``--`` adds the
    traceback."""
    from jitgym.outputs import OutputWriteError

    argv = list(sys.argv[1:] if argv is None else argv)
    end = argv.index("--") if "--" in argv else len(argv)
    debug = "--debug" in argv[:end]
    argv = [a for i, a in enumerate(argv) if not (a == "--debug" and i < end)]
    parser = build_parser()
    parser.add_argument(
        "--debug", action="store_true", help="show the traceback of an error (anywhere)"
    )
    _label_commands(parser)
    args = parser.parse_args(argv)
    prog = getattr(args, "_prog", parser.prog)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        if debug:
            traceback.print_exc()
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except OutputWriteError as error:
        if debug:
            traceback.print_exc()
        print(f"{prog}: error: {_one_line(error)}", file=sys.stderr)
        return 1
    except USER_ERRORS as error:
        if debug:
            traceback.print_exc()
        print(f"{prog}: error: {_one_line(error)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
