"""The observation vector's named layout (one float32 vector, slices by name), and the same
fields as a gymnasium ``Dict`` (``observation_mode="dict"``)."""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np


@dataclass(frozen=True)
class Field:
    name: str
    size: int
    low: float
    high: float
    unit: str
    meaning: str


def default_fields(n_sectors: int) -> list[Field]:
    return [
        Field(
            "box",
            4,
            0.0,
            1.0,
            "image fraction",
            "locked box centre x, centre y, width, height / image size (0 when none)",
        ),
        Field("box_score", 1, 0.0, 1.0, "-", "locked track's score (0 when none)"),
        Field("box_visible", 1, 0.0, 1.0, "bool", "1 when the locked track is present this step"),
        Field("track_age", 1, 0.0, 1.0, "× 10 s", "time the current lock has been held, / 10 s"),
        Field(
            "time_since_seen",
            1,
            0.0,
            1.0,
            "× 5 s",
            "time since the locked track was last seen, / 5 s",
        ),
        Field(
            "target_rel_pos",
            3,
            -20.0,
            20.0,
            "m",
            "fused target position minus drone position, yaw frame (fwd, left, up)",
        ),
        Field("target_vel", 3, -5.0, 5.0, "m/s", "fused target velocity, yaw frame"),
        Field("target_pos_std", 3, 0.0, 10.0, "m", "fused position standard deviation per axis"),
        Field("estimate_valid", 1, 0.0, 1.0, "bool", "1 when the Kalman filter is initialised"),
        Field("drone_vel", 3, -15.0, 15.0, "m/s", "drone velocity (odometry), yaw frame"),
        Field("roll_pitch", 2, -np.pi, np.pi, "rad", "drone roll and pitch (odometry)"),
        Field("yaw_rate", 1, -10.0, 10.0, "rad/s", "drone body yaw rate"),
        Field("altitude", 1, -1.0, 30.0, "m", "drone height above ground (odometry)"),
        Field(
            "lidar_sectors",
            n_sectors,
            0.0,
            1.0,
            "× range",
            "nearest LiDAR obstacle per horizontal sector within ±0.75 m of the drone's "
            "height, / sector range (1 = free); sector 0 is straight ahead, CCW",
        ),
        Field("prev_action", 4, -1.0, 1.0, "-", "previous action"),
    ]


class ObservationLayout:
    """Named slices of the observation vector: ``layout["box"]`` is a ``slice``."""

    def __init__(self, fields: list[Field]) -> None:
        self.fields = fields
        self.slices: dict[str, slice] = {}
        start = 0
        for f in fields:
            self.slices[f.name] = slice(start, start + f.size)
            start += f.size
        self.size = start
        self.low = np.concatenate([np.full(f.size, f.low, np.float32) for f in fields])
        self.high = np.concatenate([np.full(f.size, f.high, np.float32) for f in fields])

    def __getitem__(self, name: str) -> slice:
        return self.slices[name]

    def __contains__(self, name: str) -> bool:
        return name in self.slices

    def names(self) -> list[str]:
        return [f.name for f in self.fields]

    def pack(self, parts: dict[str, np.ndarray]) -> np.ndarray:
        """Concatenate named parts in layout order, clip to the bounds, replace non-finite by 0."""
        out = np.empty(self.size, dtype=np.float32)
        for f in self.fields:
            out[self.slices[f.name]] = parts[f.name]
        out = np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)
        return np.clip(out, self.low, self.high)

    def dict_space(self) -> gym.spaces.Dict:
        """A ``Dict`` with one float32 ``Box((size,))`` per field, in layout order."""
        return gym.spaces.Dict(
            [
                (f.name, gym.spaces.Box(f.low, f.high, shape=(f.size,), dtype=np.float32))
                for f in self.fields
            ]
        )

    def unpack(self, flat: np.ndarray) -> dict[str, np.ndarray]:
        """The fields of ``flat`` ((size,) or (N, size)) by name, views along the last axis."""
        return {name: flat[..., s] for name, s in self.slices.items()}

    def markdown_table(self) -> str:
        rows = ["| index | name | meaning | unit | range |", "| --- | --- | --- | --- | --- |"]
        for f in self.fields:
            s = self.slices[f.name]
            idx = f"{s.start}" if f.size == 1 else f"{s.start}–{s.stop - 1}"
            rows.append(
                f"| {idx} | `{f.name}` | {f.meaning} | {f.unit} | [{f.low:g}, {f.high:g}] |"
            )
        return "\n".join(rows)
