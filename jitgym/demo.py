"""The main demo: the planner baseline and the shipped learned policy following a person through
the ``occlusion`` scenario with the frozen JitTrack tracker in the loop (:func:`run_demo`), with
the comparison table, the success chart and one onboard video per policy.

The videos and flight plots are :func:`jitgym.bench.follow.run_episode_with_video`'s.
"""

from __future__ import annotations

from pathlib import Path

from jitgym.bench.follow import run_benchmark, write_outputs, write_videos


def default_demo_policies() -> list[str]:
    """The planner baseline and every learned policy shipped under ``policies/`` (the scripted
    pursuit instead when none is shipped)."""
    from jitgym.policies import policy_names

    learned = [n for n in policy_names() if n not in ("planner", "pursuit")]
    return ["planner", *(learned or ["pursuit"])]


def run_demo(
    out_dir: str | Path,
    policies: list[str] | None = None,
    scenario: str = "occlusion",
    perception: str = "jittrack",
    episodes: int = 3,
    seed_start: int = 0,
    workers: int = 2,
    videos: bool = True,
    max_episode_steps: int | None = None,
    progress: bool = True,
):
    """The full loop: every policy (default :func:`default_demo_policies`) flies ``episodes``
    seeds of ``scenario`` with the frozen tracker ``perception`` in the env; writes the
    benchmark's CSVs and success chart and one onboard video (+ flight plot) per policy to
    ``out_dir``. Returns ``(BenchmarkResult, {output name: path})``."""
    policies = default_demo_policies() if policies is None else list(policies)
    result = run_benchmark(
        policies=policies,
        scenarios=[scenario],
        perceptions=[perception],
        episodes=episodes,
        seed_start=seed_start,
        workers=workers,
        max_episode_steps=max_episode_steps,
        progress=progress,
    )
    paths = write_outputs(result, out_dir)
    if videos:
        made = write_videos(result, out_dir, max_episode_steps, progress=progress)
        paths.update({f"video_{name}": path for name, path in made.items()})
    return result, paths
