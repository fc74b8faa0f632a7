"""The JitGym envs in Ray's env registry, the one RLlib makes its envs from.

    import jitgym.rllib
    jitgym.rllib.register()
    config = PPOConfig().environment(
        "jitgym/FollowStraight-v0", env_config={"perception": "oracle", "max_episode_steps": 200}
    )

:func:`register` registers every ``jitgym/...`` Gymnasium id under the same name with
``ray.tune.registry.register_env``; RLlib's env runners then make the env with
``gymnasium.make(id, **env_config)``, so ``env_config`` takes what ``gymnasium.make`` takes for
that id (``FollowConfig``'s fields, ``max_episode_steps``). The env creator is a module-level
function, so env runners on other machines import it from this package.

Ray core and Tune come with the ``ray`` extra (``pip install -e .[ray]``). RLlib itself
pins ``gymnasium`` to one exact version (``ray[rllib]==2.61.0`` wants ``gymnasium==1.2.2``),
so it is not part of the extra (``docs/scaling.md``).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

from jitgym.scaling import import_ray

ID_PREFIX = "jitgym/"


def make_env(env_id: str, env_config: Mapping[str, Any] | None = None):
    """``gymnasium.make(env_id, **env_config)``: the env creator :func:`register` hands Ray
    (``env_config`` is RLlib's ``EnvContext``, a mapping; its worker fields are not kwargs)."""
    import gymnasium as gym

    import jitgym  # noqa: F401  (registers the ids in a fresh worker process)

    return gym.make(env_id, **dict(env_config or {}))


def env_ids() -> list[str]:
    """Every registered ``jitgym/...`` Gymnasium id, sorted."""
    import gymnasium as gym

    import jitgym  # noqa: F401

    return sorted(env_id for env_id in gym.registry if env_id.startswith(ID_PREFIX))


def register() -> list[str]:
    """Register every ``jitgym/...`` id with ``ray.tune.registry.register_env`` under the same
    name; returns the ids. Call it in the driver before building an RLlib algorithm.

    Raises:
        JitGymUserError: Ray is not installed (the message names ``pip install -e .[ray]``).
    """
    import_ray()
    from ray.tune.registry import register_env

    ids = env_ids()
    for env_id in ids:
        register_env(env_id, functools.partial(make_env, env_id))
    return ids
