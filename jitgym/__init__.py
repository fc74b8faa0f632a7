"""JitGym: drone follow policies under camera jitter (JitTrack in PyBullet).

``import jitgym`` registers the environments (``jitgym/Follow-v1``, ``-v0`` and the scenario
variants); ``jitgym.register_scenario(name, factory)`` adds a scenario.
"""

from jitgym.envs.registration import register_envs, register_scenario

__all__ = ["register_envs", "register_scenario"]

__version__ = "0.1.0"

register_envs()
