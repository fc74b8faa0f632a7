"""JitGym: drone follow policies under camera jitter (JitTrack in PyBullet)."""

__version__ = "0.1.0"
