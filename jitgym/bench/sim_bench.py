"""`jitgym bench sim`: real-time factor without camera, render and LiDAR cost, peak RSS."""

from __future__ import annotations

import time

import numpy as np

from jitgym.bench.common import machine, median, peak_rss_mb
from jitgym.sensors.camera import Camera, CameraConfig
from jitgym.sensors.lidar import Lidar, LidarConfig
from jitgym.sim.scenarios import make_scenario
from jitgym.sim.simulator import SimConfig, Simulator


def bench_sim(
    scenario: str = "occlusion",
    runs: int = 5,
    sim_seconds: float = 20.0,
    frames: int = 50,
    width: int = 256,
    height: int = 144,
    rays: int = 2000,
    ground: str = "mesh",
) -> dict:
    """Medians over ``runs`` of: physics+control real-time factor (no sensors), render ms per
    frame, LiDAR ms per scan; plus peak RSS. The drone flies a velocity pattern while people walk.
    ``ground``: :attr:`~jitgym.sim.simulator.SimConfig.ground` (how the camera gets the ground).
    """
    sim = Simulator(SimConfig(ground=ground))
    rtf, render_ms, lidar_ms = [], [], []
    cam = Camera(CameraConfig(width=width, height=height))
    lidar = Lidar(LidarConfig(rays_per_scan=rays))
    steps = int(round(sim_seconds * sim.config.control_hz))
    for run in range(runs):
        sc = make_scenario(scenario, run)
        sim.reset(sc, np.random.default_rng(run))
        t0 = time.perf_counter()
        for k in range(steps):
            sim.command_velocity_body(1.2, 0.5 * np.sin(k / 20), 0.0, 0.1 * np.sin(k / 13))
            sim.step()
        rtf.append(sim_seconds / (time.perf_counter() - t0))
        rng = np.random.default_rng(run)
        r_ms, l_ms = [], []
        for _ in range(frames):
            sim.step()
            pos, rot = sim.drone.position, sim.drone.rotation
            t0 = time.perf_counter()
            cam.render(
                sim.client,
                cam.pose(pos, rot),
                sc.light_direction,
                sc.light_ambient,
                ground=sim.world.analytic_ground,
            )
            r_ms.append(1e3 * (time.perf_counter() - t0))
            t0 = time.perf_counter()
            lidar.scan(sim.client, pos, rot, rng)
            l_ms.append(1e3 * (time.perf_counter() - t0))
        render_ms.append(median(r_ms))
        lidar_ms.append(median(l_ms))
    sim.close()
    return {
        "benchmark": "sim",
        "scenario": scenario,
        "ground": ground,
        "runs": runs,
        "physics_hz": sim.config.physics_hz,
        "control_hz": sim.config.control_hz,
        "realtime_factor_no_camera": round(median(rtf), 1),
        "render_ms_per_frame": round(median(render_ms), 2),
        "render_resolution": [width, height],
        "lidar_ms_per_scan": round(median(lidar_ms), 2),
        "lidar_rays_per_scan": rays,
        "peak_rss_mb": round(peak_rss_mb(), 1),
        "targets": {
            "realtime_factor_no_camera": ">= 100",
            "render_ms_per_frame": "<= 15",
            "lidar_ms_per_scan": "<= 5",
        },
        "machine": machine(),
    }
