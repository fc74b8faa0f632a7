"""Write docs/img/scenario_<name>.png: onboard view (with ground-truth boxes) + top view.

Run: .venv/bin/python tools/make_sim_figures.py
"""

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from jitgym.sensors.camera import Camera
from jitgym.sim.scenarios import make_scenario, scenario_names
from jitgym.sim.simulator import Simulator
from jitgym.viz import ROLE_COLORS, draw_box, draw_obstacles, upscale

sim = Simulator()
cam = Camera()
for name in scenario_names():
    sc = make_scenario(name, 0)
    sim.reset(sc, np.random.default_rng(0))
    cfg = sc.config
    track = []
    for _ in range(120):  # 12 s behind the target on a scripted path
        tgt = sim.target
        h = tgt.heading
        goal = tgt.position + [
            -cfg.follow_distance_m * math.cos(h),
            -cfg.follow_distance_m * math.sin(h),
            cfg.follow_height_m,
        ]
        d = tgt.position - sim.drone.position
        sim.command_position(goal, math.atan2(d[1], d[0]))
        sim.step()
        track.append(sim.drone.position)
    pose = cam.pose(sim.drone.position, sim.drone.rotation)
    rgb, seg = cam.render(sim.client, pose, sc.light_direction, sc.light_ambient)
    img = upscale(rgb, 3)
    for g in cam.ground_truth(sim.people, pose, seg):
        if g.visible_box is not None:
            draw_box(img, g.visible_box, ROLE_COLORS[g.role], scale=3, thickness=2)
    fig, (a, b) = plt.subplots(1, 2, figsize=(13, 4.2), gridspec_kw={"width_ratios": [16, 9]})
    a.imshow(img)
    a.set_axis_off()
    a.set_title(f"{name}: onboard camera at t = 12 s (green target, red distractor, yellow others)")
    draw_obstacles(b, sc.obstacles)
    ts = np.arange(0, cfg.duration_s, 0.5)
    for p in sim.people:
        xy = np.array([p.path.position(t)[:2] for t in ts])
        col = {"target": "tab:green", "distractor": "tab:red"}.get(p.role, "tab:orange")
        b.plot(xy[:, 0], xy[:, 1], color=col, lw=1.5 if p.role != "bystander" else 0.6)
    tr = np.array(track)
    b.plot(tr[:, 0], tr[:, 1], color="tab:blue", lw=2, label="drone (12 s)")
    route = np.array([sc.target_path.position(t)[:2] for t in ts])
    lo, hi = route.min(axis=0) - 8, route.max(axis=0) + 8
    b.set_xlim(lo[0], hi[0])
    b.set_ylim(lo[1], hi[1])
    b.set_aspect("equal")
    b.set_title(f"top view, {cfg.duration_s:.0f} s of paths (seed 0)")
    b.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(f"docs/img/scenario_{name}.png", dpi=80)
    plt.close(fig)
    print("wrote", name)
