"""Recording a tracker's errors: fly env episodes with the tracker in the loop and write, per
frame, the ground truth of every person beside what the tracker reported.

``jitgym perception record --tracker jittrack --out DIR`` writes one ``episode_XXXX.npz`` per
episode (written under a temporary name and renamed when complete, so a killed run resumes at
the first missing episode) and ``manifest.json`` (the settings; a resume with other settings is
refused). Each episode file holds:

* ``people`` (P, 13) float64: frame, body id, role (0 target, 1 distractor, 2 bystander),
  visibility (the image-free ray-tested one the replay sees), full box x, y, w, h (the projected
  part corners, px; NaN when behind the camera), visible box x, y, w, h (NaN when not visible),
  depth (m);
* ``tracks`` (T, 7) float64: frame, id, box x, y, w, h (px), score: what the tracker reported;
* ``frames`` (F, 2) float64: frame, camera rotation since the previous frame (deg).

Pairing tracks with people is left to the fit (:mod:`jitgym.perception.pem.fit`), so a change of
the pairing rule needs no new flights.

The flights mix what a learning policy visits with the planner's smooth flight: episode ``k``
flies policy ``FLIGHT_MIX[k % 4]``: the planner and the scripted pursuit, each clean and with
per-step action noise (Gaussian, σ = 0.3 of the action range, held for 1–5 steps: jerky flight
and larger camera shake than either policy makes alone).
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

ROLE_CODES = {"target": 0, "distractor": 1, "bystander": 2}
PEOPLE_COLUMNS = (
    "frame",
    "body",
    "role",
    "visibility",
    "full_x",
    "full_y",
    "full_w",
    "full_h",
    "vis_x",
    "vis_y",
    "vis_w",
    "vis_h",
    "depth",
)
TRACK_COLUMNS = ("frame", "id", "x", "y", "w", "h", "score")
FLIGHT_MIX = (("planner", 0.0), ("pursuit", 0.0), ("planner", 0.3), ("pursuit", 0.3))
"""(policy, action-noise σ) of episode k: ``FLIGHT_MIX[k % len(FLIGHT_MIX)]``."""
DEFAULT_SCENARIOS = ("straight", "turning", "occlusion", "aggressive", "cluttered", "crowd")
RECORD_SEED_BASE = 1_000_000
"""Episode k of a recording resets the env with seed ``RECORD_SEED_BASE + seed_offset + k``;
the benchmark's default seeds (0, 1, 2, ...) and the validation seeds are far from it."""


@dataclass(frozen=True)
class RecordSpec:
    """What one recording flies."""

    tracker: str
    scenarios: tuple[str, ...] = DEFAULT_SCENARIOS
    episodes: int = 48
    max_steps: int = 200
    seed_offset: int = 0

    def __post_init__(self) -> None:
        from jitgym.sim.scenarios import scenario_names

        if not (isinstance(self.episodes, int) and self.episodes >= 1):
            raise ValueError(f"episodes must be an int >= 1, got {self.episodes!r}")
        if not (isinstance(self.max_steps, int) and self.max_steps >= 2):
            raise ValueError(f"max_steps must be an int >= 2, got {self.max_steps!r}")
        if not (isinstance(self.seed_offset, int) and self.seed_offset >= 0):
            raise ValueError(f"seed_offset must be an int >= 0, got {self.seed_offset!r}")
        unknown = sorted(set(self.scenarios) - set(scenario_names()))
        if not self.scenarios or unknown:
            raise ValueError(
                f"scenarios must be a non-empty list of {scenario_names()}, got {self.scenarios!r}"
            )

    def episode(self, k: int) -> tuple[str, int, str, float]:
        """(scenario, env seed, policy, action noise σ) of episode ``k``."""
        policy, noise = FLIGHT_MIX[k % len(FLIGHT_MIX)]
        scenario = self.scenarios[(k // len(FLIGHT_MIX)) % len(self.scenarios)]
        return scenario, RECORD_SEED_BASE + self.seed_offset + k, policy, noise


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
    from policies import load_policy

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


def episode_path(out: Path, k: int) -> Path:
    return out / f"episode_{k:04d}.npz"


def record(
    spec: RecordSpec,
    out: str | Path,
    perception_kwargs: dict | None = None,
    progress: bool = True,
) -> list[Path]:
    """Record every episode of ``spec`` into ``out`` that is not there yet (resumes a killed
    run); refuses a folder recorded with other settings. Returns the episode files."""
    from tqdm import tqdm

    from jitgym.perception.backends import make_backend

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
    backend = make_backend(spec.tracker, **(perception_kwargs or {})) if todo else None
    for k in todo:
        arrays = record_episode(spec, k, backend)
        tmp = paths[k].with_suffix(".tmp.npz")
        np.savez_compressed(tmp, **arrays)
        os.replace(tmp, paths[k])
        bar.update(1)
    bar.close()
    return paths


def load_records(folder: str | Path) -> list[dict[str, np.ndarray]]:
    """Every complete episode of a recording folder, in episode order."""
    folder = Path(folder)
    if not (folder / "manifest.json").exists():
        raise FileNotFoundError(f"{folder} is not a recording folder (no manifest.json)")
    files = sorted(folder.glob("episode_[0-9][0-9][0-9][0-9].npz"))
    if not files:
        raise FileNotFoundError(f"{folder} holds no recorded episodes")
    episodes = []
    for f in files:
        with np.load(f) as d:
            ep = {k: d[k] for k in ("people", "tracks", "frames")}
            ep["meta"] = json.loads(str(d["meta"]))
        episodes.append(ep)
    return episodes
