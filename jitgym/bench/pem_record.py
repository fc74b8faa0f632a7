"""Flying the episodes of a perception-error recording (:mod:`jitgym.perception.pem.record`
holds what is flown and the file layout): the env with the tracker in the loop, the planner and
the scripted pursuit as the flight mix says, and per frame the image-free ground truth beside
the tracks."""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np

from jitgym.perception.pem.record import (
    FLIGHT_MIX,
    PEOPLE_COLUMNS,
    ROLE_CODES,
    TRACK_COLUMNS,
    RecordSpec,
)

__all__ = ["FLIGHT_MIX", "record", "record_episode"]


class _RecordingBackend:
    """Wraps the env's perception backend: passes every frame through and keeps, beside the
    tracks, the image-free ground truth of the same instant and the camera's rotation."""

    def __init__(self, inner, env) -> None:
        self.inner = inner
        self.env = env
        self.needs_image = inner.needs_image
        self.people: list[list[float]] = []
        self.tracks: list[list[float]] = []
        self.frames: list[list[float]] = []
        self._prev_rotation = None

    def reset(self, seed: int) -> None:
        self.inner.reset(seed)
        self.people.clear()
        self.tracks.clear()
        self.frames.clear()
        self._prev_rotation = None

    def update(self, frame):
        from jitgym.sim.frames import rotation_angle_between

        tracks = self.inner.update(frame)
        env = self.env
        t = len(self.frames) + 1
        pose = frame.camera_pose
        rotation = pose.rotation
        shake = (
            0.0
            if self._prev_rotation is None
            else float(np.degrees(rotation_angle_between(self._prev_rotation, rotation)))
        )
        self._prev_rotation = rotation
        self.frames.append([t, shake])
        sim = env.sim
        truth = env.camera.geometric_ground_truth(sim.client, sim.people, pose)
        for g in truth:
            full = g.full_box if g.full_box is not None else np.full(4, np.nan)
            vis = g.visible_box if g.visible_box is not None else np.full(4, np.nan)
            self.people.append(
                [t, g.body_id, ROLE_CODES[g.role], g.visibility, *full, *vis, g.depth_m]
            )
        for tr in tracks:
            self.tracks.append([t, tr.id, *(float(v) for v in tr.box_xywh_px), float(tr.score)])
        return tracks

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "people": np.array(self.people, dtype=np.float64).reshape(-1, len(PEOPLE_COLUMNS)),
            "tracks": np.array(self.tracks, dtype=np.float64).reshape(-1, len(TRACK_COLUMNS)),
            "frames": np.array(self.frames, dtype=np.float64).reshape(-1, 2),
        }


def record_episode(spec: RecordSpec, k: int, backend) -> dict:
    """Fly episode ``k`` of ``spec`` with the perception ``backend`` (one
    :func:`~jitgym.perception.backends.make_backend` of ``spec.tracker``, reused across
    episodes: it is reset with the episode's seed); returns the arrays of
    :meth:`_RecordingBackend.arrays` and the episode's settings under ``meta``."""
    import gymnasium as gym

    import jitgym  # noqa: F401  (registers the ids)
    from jitgym.policies import load_policy

    scenario, seed, policy_name, noise = spec.episode(k)
    # Made with the oracle (nothing to load) and given the tracker backend: the network is
    # loaded once per recording, not once per episode.
    env = gym.make(
        "jitgym/Follow-v0",
        scenario=scenario,
        perception="oracle",
        max_episode_steps=spec.max_steps,
    )
    try:
        u = env.unwrapped
        recorder = _RecordingBackend(backend, u)
        u.backend = recorder
        policy = load_policy(policy_name, env)
        rng = np.random.default_rng([seed, 7])
        obs, _ = env.reset(seed=seed)
        policy.reset()
        held, hold = np.zeros(4), 0
        done = False
        while not done:
            action = np.asarray(policy.predict(obs), dtype=np.float64)
            if noise > 0:
                if hold == 0:
                    held, hold = rng.normal(0.0, noise, 4), int(rng.integers(1, 6))
                action = np.clip(action + held, -1.0, 1.0)
                hold -= 1
            obs, _, terminated, truncated, _ = env.step(action.astype(np.float32))
            done = terminated or truncated
        out = recorder.arrays()
    finally:
        env.close()
    out["meta"] = np.array(
        json.dumps(
            {"scenario": scenario, "seed": seed, "policy": policy_name, "noise": noise, "k": k}
        )
    )
    return out


_WORKER_BACKENDS: dict[str, object] = {}
"""The perception backend a Ray worker process made, by tracker and options: a worker loads
the tracker once and reuses it for every episode it records, as :func:`record` does here."""


def _record_episode_in_worker(spec: RecordSpec, k: int, perception_kwargs: dict | None) -> dict:
    """:func:`record_episode` as a Ray task (``record(..., backend="ray")``)."""
    from jitgym.perception.backends import make_backend

    key = json.dumps([spec.tracker, perception_kwargs or {}], sort_keys=True)
    if key not in _WORKER_BACKENDS:
        _WORKER_BACKENDS.clear()
        _WORKER_BACKENDS[key] = make_backend(spec.tracker, **(perception_kwargs or {}))
    return record_episode(spec, k, _WORKER_BACKENDS[key])


def episode_path(out: Path, k: int) -> Path:
    return out / f"episode_{k:04d}.npz"


def _write_episode(path: Path, arrays: dict) -> None:
    """One episode's arrays as ``path``, written under a temporary name and renamed."""
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


def record(
    spec: RecordSpec,
    out: str | Path,
    perception_kwargs: dict | None = None,
    progress: bool = True,
    backend: str = "local",
    address: str | None = None,
) -> list[Path]:
    """Record every episode of ``spec`` into ``out`` that is not there yet (resumes a killed
    run); refuses a folder recorded with other settings. Returns the episode files.

    ``backend="local"`` flies the episodes in this process; ``"ray"`` flies each as a Ray
    task (:func:`jitgym.scaling.run_tasks`, on a local Ray instance or the cluster at
    ``address``; the tracker loaded once per worker) and writes the files here."""
    from tqdm import tqdm

    from jitgym.perception.backends import make_backend
    from jitgym.scaling import check_backend, run_tasks

    check_backend(backend, address)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    manifest = out / "manifest.json"
    settings = {"format": "jitgym-pem-records/1", **asdict(spec), "scenarios": list(spec.scenarios)}
    if manifest.exists():
        old = json.loads(manifest.read_text())
        if old != settings:
            changed = sorted(k for k in set(old) | set(settings) if old.get(k) != settings.get(k))
            raise ValueError(
                f"{out} holds a recording with other settings ({', '.join(changed)}); "
                "use another --out or the same settings"
            )
    else:
        manifest.write_text(json.dumps(settings, indent=1) + "\n")
    paths = [episode_path(out, k) for k in range(spec.episodes)]
    todo = [k for k, p in enumerate(paths) if not p.exists()]
    bar = tqdm(
        total=spec.episodes,
        initial=spec.episodes - len(todo),
        desc="record",
        unit="ep",
        disable=not progress,
    )
    if backend == "ray":
        threads = int((perception_kwargs or {}).get("threads", 1))
        for position, arrays in run_tasks(
            _record_episode_in_worker,
            [(spec, k, perception_kwargs) for k in todo],
            address=address,
            num_cpus=max(1, threads),
        ):
            _write_episode(paths[todo[position]], arrays)
            bar.update(1)
    else:
        tracker = make_backend(spec.tracker, **(perception_kwargs or {})) if todo else None
        for k in todo:
            _write_episode(paths[k], record_episode(spec, k, tracker))
            bar.update(1)
    bar.close()
    return paths
