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

Writing (:func:`make_dataset`): the split folder ``OUT/SPLIT`` has one writer at a time (its
lock, :class:`jitgym.outputs.OutputLock`) and a manifest ``dataset.json`` (the spec and the
sequence names). Each sequence is rendered into ``.<name>.partial`` and renamed to ``<name>``
once all its files are written, so a sequence folder is always complete. A split folder with
content is refused unless ``overwrite`` (it is cleared first) or ``resume`` (the sequences
already there are kept and the rest rendered; the manifest must match the spec). A resumed run
gives the same bytes as an uninterrupted one.

Ground truth: every person whose silhouette overlaps the image and who has at least one
visible pixel is written with its full (amodal) silhouette box and its visibility
(visible / silhouette pixels), as MOTChallenge marks occlusion; people with no visible pixel
are left out.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import math
import os
import signal
import threading
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from jitgym.errors import JitGymUserError
from jitgym.outputs import OutputFolder, atomic_dir, imwrite, write_text_atomic
from jitgym.scaling import check_backend, run_folder_tasks
from jitgym.sensors.camera import Camera, CameraConfig
from jitgym.sim.disturbance import JITTER_LEVELS
from jitgym.sim.ground import check_ground_mode
from jitgym.sim.scenarios import make_scenario, scenario_config
from jitgym.sim.simulator import SimConfig, Simulator
from jitgym.tracking.data.motchallenge import (
    MANIFEST_NAME,
    mot_image_path,
    read_mot_file,
    read_shake_file,
    write_motchallenge_sequence,
)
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


def _draws(spec: DatasetSpec, index: int):
    """The sequence's generator and its first draws:
    ``(rng, level, n_people, n_cross, distance, altitude)``."""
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
    return rng, level, n_people, n_cross, distance, altitude


def flight(spec: DatasetSpec, index: int):
    """Fly sequence ``index`` of ``spec``; yields per frame
    ``(t, rgb, seg, ground_truth, shake, sim)`` and closes the simulator at the end."""
    rng, level, n_people, n_cross, distance, altitude = _draws(spec, index)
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
    """Render sequence ``index`` of ``spec`` into ``spec.out / split / name`` (built in
    ``.<name>.partial`` and renamed when complete); returns its stats
    (:func:`sequence_stats`).

    Raises:
        OutputWriteError: a frame could not be written (the partial folder is removed).
        OutputFolderError: the sequence folder exists already.
    """
    name = sequence_name(spec.split, index)
    final = spec.out / spec.split / name
    rows = {"frame": [], "id": [], "box": [], "vis": []}
    shake_deg, shake_px = [], []
    with atomic_dir(final) as seq_dir:
        for t, rgb, _, gts, sh, _ in flight(spec, index):
            shake_deg.append(0.0 if t == 1 else sh.rotation_deg)
            shake_px.append(0.0 if t == 1 else sh.displacement_px)
            path = mot_image_path(seq_dir, t)
            path.parent.mkdir(parents=True, exist_ok=True)
            imwrite(path, rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, spec.jpeg_quality])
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
    return sequence_stats(spec, index)


def sequence_stats(spec: DatasetSpec, index: int) -> dict:
    """Stats of the written sequence ``index``: name, jitter level and people (from its
    seed), boxes and mean shake (from its files), the same for a fresh and a resumed run."""
    name = sequence_name(spec.split, index)
    seq_dir = spec.out / spec.split / name
    _, level, n_people, *_ = _draws(spec, index)
    rotation, _ = read_shake_file(seq_dir / "shake.txt", spec.frames)
    return {
        "name": name,
        "jitter": level,
        "people": n_people,
        "boxes": len(read_mot_file(seq_dir / "gt" / "gt.txt", "gt")),
        "mean_shake_deg": float(np.mean(rotation[1:])),
    }


def dataset_manifest(spec: DatasetSpec) -> dict:
    """What ``dataset.json`` holds: every spec field but the output folder, and the names."""
    return {
        "split": spec.split,
        "sequences": spec.sequences,
        "frames": spec.frames,
        "seed": spec.seed,
        "jitter": spec.jitter,
        "scenario": spec.scenario,
        "width": spec.width,
        "height": spec.height,
        "jpeg_quality": spec.jpeg_quality,
        "ground": spec.ground,
        "sequence_names": [sequence_name(spec.split, i) for i in range(spec.sequences)],
    }


def _check_manifest(folder: Path, spec: DatasetSpec, resumed: bool) -> None:
    """Write the manifest of a new split; on resume, refuse a split made by another spec."""
    path = folder / MANIFEST_NAME
    wanted = dataset_manifest(spec)
    if not path.is_file():
        if resumed:
            raise JitGymUserError(
                f"cannot resume into {folder}: it has no {MANIFEST_NAME}, so what made it is "
                "unknown; pass --overwrite to clear it"
            )
        write_text_atomic(path, json.dumps(wanted, indent=1) + "\n")
        return
    try:
        found = json.loads(path.read_text(encoding="utf-8"))
    except ValueError as error:
        raise JitGymUserError(f"{path}: not a data-set manifest ({error})") from None
    if not isinstance(found, dict):
        raise JitGymUserError(f"{path}: not a data-set manifest (not a JSON object)")
    differ = [
        f"{key} {found.get(key)!r} there, {value!r} asked"
        for key, value in wanted.items()
        if key != "sequence_names" and found.get(key) != value
    ]
    if differ:
        raise JitGymUserError(
            f"cannot resume into {folder}: it was made with other settings ({'; '.join(differ)});"
            " give the same settings, or --overwrite to clear it"
        )


def _worker_init(parent: int) -> None:
    """In each pool worker: leave Ctrl-C to the parent (which stops the pool), the default
    SIGTERM, and (Linux) die with the parent, however it ends."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    with contextlib.suppress(OSError, AttributeError):
        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)
    if os.getppid() != parent:  # the parent ended before prctl took effect
        os._exit(1)


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """Cancel what is queued and end the workers now (not after their current sequence)."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        with contextlib.suppress(Exception):
            process.terminate()
    for process in processes:
        with contextlib.suppress(Exception):
            process.join(timeout=10)


@contextlib.contextmanager
def _sigterm_as_exit():
    """SIGTERM raises SystemExit(143) in the main thread, so the pool is stopped and the lock
    released on the way out instead of the process vanishing with its workers."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, _frame):
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def make_dataset(
    spec: DatasetSpec,
    workers: int | None = None,
    progress: bool = True,
    *,
    overwrite: bool = False,
    resume: bool = False,
    backend: str = "local",
    address: str | None = None,
) -> list[dict]:
    """Generate every sequence of ``spec`` into ``spec.out / spec.split`` in ``workers``
    processes (``backend="ray"``: one Ray task per sequence on a local Ray instance or the
    cluster at ``address``, each sequence's folder sent back and written here,
    :func:`jitgym.scaling.run_folder_tasks`); returns per-sequence stats in sequence order.

    The split folder must be empty or absent, unless ``overwrite`` (it is cleared first) or
    ``resume`` (its complete sequences are kept, the others rendered; it must have been made
    with the same spec). One writer at a time: a folder another run is writing is refused.

    Raises:
        OutputFolderError: the folder is not empty (without a flag) or is being written.
        JitGymUserError: ``resume`` into a folder made by another spec, or without manifest.
        OutputWriteError: a file could not be written.
    """
    if workers is not None and workers < 1:
        raise JitGymUserError(f"workers must be ≥ 1, got {workers}")
    check_backend(backend, address)
    workers = workers or min(2, os.cpu_count() or 1)
    output = OutputFolder(spec.out / spec.split, overwrite=overwrite, resume=resume)
    with _sigterm_as_exit(), output as folder:
        _check_manifest(folder, spec, resumed=output.resumed)
        todo = [
            i for i in range(spec.sequences) if not (folder / sequence_name(spec.split, i)).is_dir()
        ]
        bar = tqdm(
            total=spec.sequences,
            initial=spec.sequences - len(todo),
            desc=f"dataset {spec.split}",
            unit="seq",
            disable=not progress,
        )
        if backend == "ray":
            jobs = [(i, f"{spec.split}/{sequence_name(spec.split, i)}") for i in todo]
            for _ in run_folder_tasks(make_sequence, spec, jobs, address=address):
                bar.update()
        elif workers == 1 or len(todo) <= 1:
            for i in todo:
                make_sequence(spec, i)
                bar.update()
        else:
            pool = ProcessPoolExecutor(
                max_workers=min(workers, len(todo)),
                initializer=_worker_init,
                initargs=(os.getpid(),),
            )
            try:
                for _ in pool.map(make_sequence, [spec] * len(todo), todo):
                    bar.update()
            except BaseException:
                _stop_pool(pool)
                raise
            pool.shutdown()
        bar.close()
        return [sequence_stats(spec, i) for i in range(spec.sequences)]
