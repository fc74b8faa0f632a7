"""Agile-flight attitude shake and wind gusts: the source of viewpoint jitter.

An agile follow drone's attitude is never still: aggressive manoeuvres and gusts rotate the
body-fixed camera. :class:`Disturbance` produces, as functions of time,

* an attitude excitation added to the controller's attitude setpoint: roll and pitch offsets
  (rad) and a yaw-rate offset (rad/s), each a sum of three sinusoids with seeded frequencies in
  ``freq_range_hz`` and random phases, scaled to the level's amplitude;
* a wind-gust force (N, world ENU, horizontal plus a third of it vertically), an
  Ornstein-Uhlenbeck process with standard deviation ``gust_std_n`` and time constant
  ``gust_tau_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class JitterConfig:
    """How hard the airframe is shaken. Amplitudes are peak values of the excitation."""

    roll_amp_deg: float = 0.0
    pitch_amp_deg: float = 0.0
    yaw_rate_amp_dps: float = 0.0
    freq_range_hz: tuple[float, float] = (0.3, 2.0)
    gust_std_n: float = 0.0
    gust_tau_s: float = 1.5

    def __post_init__(self) -> None:
        for name in ("roll_amp_deg", "pitch_amp_deg", "yaw_rate_amp_dps", "gust_std_n"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        lo, hi = self.freq_range_hz
        if not 0 < lo <= hi:
            raise ValueError(f"freq_range_hz must satisfy 0 < lo <= hi, got {self.freq_range_hz!r}")
        if not self.gust_tau_s > 0:
            raise ValueError(f"gust_tau_s must be > 0, got {self.gust_tau_s!r}")


# Documented levels (also used by the data-set generator's --jitter option).
JITTER_LEVELS: dict[str, JitterConfig] = {
    "none": JitterConfig(),
    "low": JitterConfig(roll_amp_deg=2.0, pitch_amp_deg=2.0, yaw_rate_amp_dps=10.0, gust_std_n=0.3),
    "medium": JitterConfig(
        roll_amp_deg=6.0,
        pitch_amp_deg=6.0,
        yaw_rate_amp_dps=30.0,
        gust_std_n=1.0,
        freq_range_hz=(0.4, 2.5),
    ),
    "high": JitterConfig(
        roll_amp_deg=12.0,
        pitch_amp_deg=10.0,
        yaw_rate_amp_dps=60.0,
        gust_std_n=2.5,
        freq_range_hz=(0.5, 3.0),
    ),
}


def jitter_level(name: str) -> JitterConfig:
    try:
        return JITTER_LEVELS[name]
    except KeyError:
        raise ValueError(f"unknown jitter level {name!r}; valid: {sorted(JITTER_LEVELS)}") from None


class Disturbance:
    """Seeded excitation and gust generator; call :meth:`update` at the outer-loop rate."""

    def __init__(self, config: JitterConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        lo, hi = config.freq_range_hz
        # Three sinusoids per channel; weights sum to 1 so the amplitude is the peak bound.
        self._freqs = rng.uniform(lo, hi, size=(3, 3))
        self._phases = rng.uniform(0, 2 * np.pi, size=(3, 3))
        w = rng.uniform(0.5, 1.0, size=(3, 3))
        self._weights = w / w.sum(axis=1, keepdims=True)
        self._amps = np.array(
            [
                math.radians(config.roll_amp_deg),
                math.radians(config.pitch_amp_deg),
                math.radians(config.yaw_rate_amp_dps),
            ]
        )
        self.force = np.zeros(3)
        self.active = bool(self._amps.any() or config.gust_std_n > 0)

    def excitation(self, t: float) -> tuple[float, float, float]:
        """Roll offset (rad), pitch offset (rad), yaw-rate offset (rad/s) at time ``t``."""
        if not self._amps.any():
            return (0.0, 0.0, 0.0)
        s = np.sin(2 * np.pi * self._freqs * t + self._phases)
        v = self._amps * (self._weights * s).sum(axis=1)
        return (float(v[0]), float(v[1]), float(v[2]))

    def update(self, dt: float) -> np.ndarray:
        """Advance the gust process by ``dt`` and return the force (3,) in N, world ENU."""
        cfg = self.config
        if cfg.gust_std_n <= 0:
            return self.force
        # Exact OU discretisation: x ← a x + σ √(1 - a²) ξ
        a = math.exp(-dt / cfg.gust_tau_s)
        std = np.array([1.0, 1.0, 1.0 / 3.0]) * cfg.gust_std_n
        self.force = a * self.force + std * math.sqrt(1 - a * a) * self.rng.standard_normal(3)
        return self.force
