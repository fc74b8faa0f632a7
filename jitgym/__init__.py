"""JitGym: drone follow policies under camera jitter (JitTrack in PyBullet).

``import jitgym`` registers the environments (``jitgym/Follow-v0`` and the scenario variants).
"""

from jitgym.envs.registration import register_envs

__version__ = "0.1.0"

register_envs()
