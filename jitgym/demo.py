"""The main demo: the planner baseline and the shipped learned policy following a person through
the ``occlusion`` scenario with the frozen JitTrack tracker in the loop (:func:`run_demo`), with
the comparison table, the success chart and one onboard video per policy.

For each video episode it writes ``<policy>_<scenario>_seed<k>.mp4`` (the env's ``rgb_array``
render: all tracks in white, the locked one in blue, distance / bearing / lock status on top) and
a PNG with the top view (drone, target, distractor, obstacles) and, over time, the distance to the
target, the bearing, whether the lock is on the target and the camera shake.
"""

from __future__ import annotations

import math
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from jitgym.viz import VideoWriter, plot_flight


def run_episode_with_video(
    env_id: str,
    policy_name: str,
    seed: int,
    out_dir: Path,
    env_kwargs: dict | None = None,
    progress: bool = True,
) -> dict:
    from policies import load_policy

    env = gym.make(env_id, render_mode="rgb_array", **(env_kwargs or {}))
    u = env.unwrapped
    policy = load_policy(policy_name, env)
    obs, info = env.reset(seed=seed)
    policy.reset()
    label = Path(policy_name).name  # a trained policy may be given as a folder path
    name = f"{label}_{u.scenario.name}_seed{seed}"
    log = {"t": [], "drone": [], "people": [], "dist": [], "bearing": [], "locked": [], "shake": []}
    total = 0.0
    prev_rot = None
    steps = env.spec.max_episode_steps
    with VideoWriter(out_dir / f"{name}.mp4", fps=u.config.control_hz) as video:
        for _ in tqdm(range(steps), desc=name, disable=not progress):
            obs, r, term, trunc, info = env.step(policy.predict(obs))
            total += r
            video.write(env.render())
            rot = u.sim.drone.rotation
            shake = (
                0.0
                if prev_rot is None
                else math.degrees(math.acos(np.clip((np.trace(prev_rot.T @ rot) - 1) / 2, -1, 1)))
            )
            prev_rot = rot
            log["t"].append(info["time_s"])
            log["drone"].append(u.sim.drone.position)
            log["people"].append([p.position[:2] for p in u.sim.people])
            log["dist"].append(info["distance_m"])
            log["bearing"].append(math.degrees(info["bearing_rad"]))
            log["locked"].append(1.0 if info["locked_is_target"] else 0.0)
            log["shake"].append(shake)
            if term or trunc:
                break
    people = np.array(log["people"])
    labels = {p.role: people[:, k] for k, p in enumerate(u.sim.people) if p.role != "bystander"}
    plot_flight(
        out_dir / f"{name}.png",
        np.array(log["t"]),
        np.array(log["drone"]),
        labels,
        u.scenario.obstacles,
        {
            "distance to target (m)": np.array(log["dist"]),
            "bearing (deg)": np.array(log["bearing"]),
            "lock on target": np.array(log["locked"]),
            "body rotation per step (deg)": np.array(log["shake"]),
        },
        title=f"{policy_name} in {u.scenario.name}, seed {seed}",
    )
    result = {
        "policy": policy_name,
        "scenario": u.scenario.name,
        "seed": seed,
        "success": bool(info["success"]),
        "steps": len(log["t"]),
        "end": info.get("termination_reason") or "time limit",
        "return": round(total, 1),
        "target_id_switches": info["target_id_switches"],
        "video": str(out_dir / f"{name}.mp4"),
        "plot": str(out_dir / f"{name}.png"),
    }
    env.close()
    return result


def default_demo_policies() -> list[str]:
    """The planner baseline and every learned policy shipped under ``policies/`` (the scripted
    pursuit instead when none is shipped)."""
    from policies import policy_names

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
    from jitgym.bench.follow import run_benchmark, write_outputs, write_videos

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
