"""The main demo: a follow policy in the env, with the onboard video and a flight plot.

For each episode it writes ``<policy>_<scenario>_seed<k>.mp4`` (the env's ``rgb_array`` render:
all tracks in white, the locked one in blue, distance / bearing / lock status on top) and a PNG
with the top view (drone, target, distractor, obstacles) and, over time, the distance to the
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


def run_demo(
    out_dir: str | Path,
    scenario: str = "occlusion",
    policy: str = "pursuit",
    episodes: int = 1,
    seed: int = 0,
    progress: bool = True,
) -> list[dict]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [
        run_episode_with_video(
            "jitgym/Follow-v0", policy, seed + k, out, {"scenario": scenario}, progress
        )
        for k in range(episodes)
    ]
