"""The simulator demo: a scripted flight through the occlusion scenario.

The drone is flown on a scripted path (position setpoints behind the target from ground truth;
no perception involved) while the onboard camera records. Writes an MP4 of the onboard view with
ground-truth boxes (green target, red distractor, yellow bystanders; the number is visibility)
and a PNG plot of the flight.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from tqdm import tqdm

from jitgym.sensors.camera import Camera
from jitgym.sim.scenarios import make_scenario
from jitgym.sim.simulator import Simulator
from jitgym.viz import ROLE_COLORS, VideoWriter, draw_box, plot_flight, put_text, upscale


def run_scripted_flight(
    out_dir: str | Path,
    seconds: float = 30.0,
    seed: int = 0,
    scenario: str = "occlusion",
    progress: bool = True,
) -> dict:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sc = make_scenario(scenario, seed)
    sim = Simulator()
    sim.reset(sc, np.random.default_rng(seed))
    cam = Camera()
    cfg = sc.config
    steps = int(round(seconds * sim.config.control_hz))
    log = {"t": [], "drone": [], "people": [], "dist": [], "shake": [], "vis": []}
    video_path = out / f"scripted_{scenario}.mp4"
    with VideoWriter(video_path, fps=sim.config.control_hz) as video:
        for _ in tqdm(range(steps), desc=f"scripted flight ({scenario})", disable=not progress):
            tgt = sim.target
            h = tgt.heading
            goal = tgt.position + np.array(
                [
                    -cfg.follow_distance_m * math.cos(h),
                    -cfg.follow_distance_m * math.sin(h),
                    cfg.follow_height_m,
                ]
            )
            d = tgt.position - sim.drone.position
            sim.command_position(goal, math.atan2(d[1], d[0]))
            sim.step()
            pose = cam.pose(sim.drone.position, sim.drone.rotation)
            rgb, seg = cam.render(sim.client, pose, sc.light_direction, sc.light_ambient)
            gts = cam.ground_truth(sim.people, pose, seg)
            shake = cam.shake(pose)
            frame = upscale(rgb, 2)
            for g in gts:
                if g.visible_box is not None:
                    draw_box(
                        frame, g.visible_box, ROLE_COLORS[g.role], f"{g.visibility:.2f}", scale=2
                    )
            put_text(
                frame,
                f"t={sim.time:5.1f}s shake={shake.rotation_deg:4.1f}deg "
                f"{shake.displacement_px:4.1f}px",
            )
            video.write(frame)
            log["t"].append(sim.time)
            log["drone"].append(sim.drone.position)
            log["people"].append([p.position[:2] for p in sim.people])
            log["dist"].append(float(np.linalg.norm(d[:2])))
            log["shake"].append(shake.rotation_deg)
            log["vis"].append(next(g.visibility for g in gts if g.role == "target"))
    people = np.array(log["people"])
    labels = {}
    for k, p in enumerate(sim.people):
        if p.role != "bystander":
            labels[p.role] = people[:, k]
    plot_path = out / f"scripted_{scenario}.png"
    plot_flight(
        plot_path,
        np.array(log["t"]),
        np.array(log["drone"]),
        labels,
        sc.obstacles,
        {
            "horizontal distance to target (m)": np.array(log["dist"]),
            "altitude (m)": np.array(log["drone"])[:, 2],
            "camera shake (deg/frame)": np.array(log["shake"]),
            "target visibility": np.array(log["vis"]),
        },
        title=f"scripted flight, {scenario} seed {seed}",
    )
    sim.close()
    return {
        "video": str(video_path),
        "plot": str(plot_path),
        "frames": steps,
        "collision": None if sim.collision is None else sim.collision.kind,
    }
