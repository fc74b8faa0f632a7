"""Recorded tracker errors: what a recording flies (:class:`RecordSpec`), its file layout and
reading it back. The flights themselves are :mod:`jitgym.bench.pem_record`'s (they drive the
env with policies, a layer above perception).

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
from dataclasses import dataclass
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
