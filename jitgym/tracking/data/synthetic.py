"""Synthetic jittered MOT sequences rendered by the simulator (MOTChallenge layout).

Each sequence is one flight of the drone over a seeded scene while its body-fixed camera
records at the control rate (10 fps). The drone follows one person of the crowd on a scripted
path (position setpoints from ground truth: this is data generation, not a policy) whose
offset, height and distance drift slowly, while the jitter level shakes the attitude (the
excitation and gusts of :mod:`jitgym.sim.disturbance`).

What varies per sequence (all from the sequence seed): number of people (3–30, 30 % dressed
like the followed person, plus 0–2 look-alike crossers), obstacles, ground texture, lighting,
drone distance (3–10 m) and altitude (2.5–8 m, from a depression angle of 8°–35° to the
followed person), and, with ``jitter="mixed"``, the jitter level.

Seeds: sequence ``i`` of split ``s`` uses ``SeedSequence([seed, SPLIT_KEYS[s], i])``, so splits
never share a scene and the same arguments always give byte-identical files.

Ground truth: every person whose silhouette overlaps the image and who has at least one
visible pixel is written with its full (amodal) silhouette box and its visibility
(visible / silhouette pixels), as MOTChallenge marks occlusion; people with no visible pixel
are left out.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from jitgym.sensors.camera import Camera, CameraConfig
from jitgym.sim.disturbance import JITTER_LEVELS
from jitgym.sim.ground import check_ground_mode
from jitgym.sim.scenarios import make_scenario, scenario_config
from jitgym.sim.simulator import SimConfig, Simulator
from jitgym.tracking.data.motchallenge import mot_image_path, write_motchallenge_sequence
from jitgym.tracking.data.sequence import MotSequence

SPLIT_KEYS = {"train": 0, "val": 1, "test": 2}
DEFAULT_SEQUENCES = {"train": 60, "val": 10, "test": 20}
JITTER_CHOICES = ("none", "low", "medium", "high", "mixed")


@dataclass(frozen=True)
class DatasetSpec:
    out: Path
    split: str
    sequences: int
    frames: int
    seed: int
    jitter: str = "mixed"
    scenario: str = "crowd"
    width: int = 256
    height: int = 144
    jpeg_quality: int = 90
    # How frames get the ground (SimConfig.ground): "mesh", as every shipped tracker's data
    # was made, or "analytic", as the env renders it (jitgym.sim.ground).
    ground: str = "mesh"

    def __post_init__(self) -> None:
        if self.split not in SPLIT_KEYS:
            raise ValueError(f"split must be one of {sorted(SPLIT_KEYS)}, got {self.split!r}")
        if self.jitter not in JITTER_CHOICES:
            raise ValueError(f"jitter must be one of {JITTER_CHOICES}, got {self.jitter!r}")
        if not (isinstance(self.sequences, int) and self.sequences >= 1):
            raise ValueError(f"sequences must be an int >= 1, got {self.sequences!r}")
        if not (isinstance(self.frames, int) and 2 <= self.frames <= 100_000):
            raise ValueError(f"frames must be an int in [2, 100000], got {self.frames!r}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed!r}")
        scenario_config(self.scenario)  # raises for unknown names
        check_ground_mode(self.ground)


def sequence_name(split: str, index: int) -> str:
    return f"jit-{split}-{index:03d}"


def flight(spec: DatasetSpec, index: int):
    """Fly sequence ``index`` of ``spec``; yields per frame
    ``(t, rgb, seg, ground_truth, shake, sim)`` and closes the simulator at the end."""
    ss = np.random.SeedSequence([spec.seed, SPLIT_KEYS[spec.split], index])
    rng = np.random.default_rng(ss)
    level = spec.jitter
    if level == "mixed":
        level = ("low", "medium", "high")[int(rng.integers(3))]
    n_people = int(rng.integers(3, 31))
    n_cross = int(rng.integers(0, 3))
    distance = float(rng.uniform(3.0, 10.0))
    # Height from the depression angle to the person's centre (8°–35°), so the 20°-pitched
    # camera sees the followed person: z = 0.9 + d · tan(angle), within 2.5–8 m.
    altitude = float(np.clip(0.9 + distance * math.tan(math.radians(rng.uniform(8, 35))), 2.5, 8.0))
    cfg = scenario_config(
        spec.scenario,
        n_distractors=n_cross,
        n_bystanders=(max(0, n_people - 1 - n_cross),) * 2,
        jitter=JITTER_LEVELS[level],
        follow_height_m=altitude,
        follow_distance_m=distance,
        n_scenery_obstacles=(int(rng.integers(2, 8)),) * 2,
        target_speed_mps=(0.8, 1.8),
        # A route only as long as the flight walks, so the crowd gathers where the camera is.
        path_length_m=max(20.0, 1.8 * spec.frames / 10.0 + 10.0),
    )
    scenario = make_scenario(cfg, int(rng.integers(2**31 - 1)))
    sim = Simulator(SimConfig(ground=spec.ground))
    cam = Camera(CameraConfig(width=spec.width, height=spec.height))
    try:
        sim.reset(scenario, rng)
        sim.meta = {"jitter": level, "people": n_people}
        # Slowly drifting follow geometry: lateral offset angle, distance and height.
        phase = rng.uniform(0, 2 * np.pi, 3)
        rate = rng.uniform(0.03, 0.12, 3)  # Hz
        for t in range(1, spec.frames + 1):
            tgt = sim.target
            s = sim.time
            ang = tgt.heading + math.pi + 0.6 * math.sin(2 * np.pi * rate[0] * s + phase[0])
            d = distance * (1 + 0.25 * math.sin(2 * np.pi * rate[1] * s + phase[1]))
            z = altitude * (1 + 0.2 * math.sin(2 * np.pi * rate[2] * s + phase[2]))
            goal = tgt.position + np.array([d * math.cos(ang), d * math.sin(ang), z])
            to_t = tgt.position - sim.drone.position
            sim.command_position(goal, math.atan2(to_t[1], to_t[0]))
            sim.step()
            pose = cam.pose(sim.drone.position, sim.drone.rotation)
            rgb, seg = cam.render(
                sim.client,
                pose,
                scenario.light_direction,
                scenario.light_ambient,
                ground=sim.world.analytic_ground,
            )
            shake = cam.shake(pose)
            yield t, rgb, seg, cam.ground_truth(sim.people, pose, seg), shake, sim
    finally:
        sim.close()


def make_sequence(spec: DatasetSpec, index: int) -> dict:
    """Render sequence ``index`` of ``spec`` into ``spec.out / split / name``; returns stats."""
    name = sequence_name(spec.split, index)
    seq_dir = spec.out / spec.split / name
    rows = {"frame": [], "id": [], "box": [], "vis": []}
    shake_deg, shake_px = [], []
    meta = {}
    for t, rgb, _, gts, sh, sim in flight(spec, index):
        meta = sim.meta
        shake_deg.append(0.0 if t == 1 else sh.rotation_deg)
        shake_px.append(0.0 if t == 1 else sh.displacement_px)
        path = mot_image_path(seq_dir, t)
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, spec.jpeg_quality])
        for k, g in enumerate(gts):
            if g.full_box is None or g.visible_box is None:
                continue
            rows["frame"].append(t)
            rows["id"].append(k + 1)
            rows["box"].append(g.full_box)
            rows["vis"].append(g.visibility)
    n = len(rows["frame"])
    seq = MotSequence.from_flat(
        name=name,
        frame_rate=SimConfig().control_hz,
        length=spec.frames,
        width=spec.width,
        height=spec.height,
        image_paths=(),
        frame=np.array(rows["frame"], dtype=np.int64),
        track_id=np.array(rows["id"], dtype=np.int64),
        box_xywh=np.array(rows["box"], dtype=np.float32).reshape(n, 4),
        visibility=np.array(rows["vis"], dtype=np.float32),
        category=np.ones(n, dtype=np.int64),
        shake_deg=np.array(shake_deg),
        shake_px=np.array(shake_px),
    )
    write_motchallenge_sequence(seq, seq_dir)
    return {
        "name": name,
        "jitter": meta["jitter"],
        "people": meta["people"],
        "boxes": n,
        "mean_shake_deg": float(np.mean(shake_deg[1:])),
    }


def make_dataset(
    spec: DatasetSpec, workers: int | None = None, progress: bool = True
) -> list[dict]:
    """Generate every sequence of ``spec`` in ``workers`` processes; returns per-sequence stats."""
    workers = workers or min(2, os.cpu_count() or 1)
    spec.out.mkdir(parents=True, exist_ok=True)
    indices = range(spec.sequences)
    bar = tqdm(total=spec.sequences, desc=f"dataset {spec.split}", unit="seq", disable=not progress)
    stats = []
    if workers == 1:
        for i in indices:
            stats.append(make_sequence(spec, i))
            bar.update()
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            for s in pool.map(make_sequence, [spec] * spec.sequences, indices):
                stats.append(s)
                bar.update()
    bar.close()
    return stats
