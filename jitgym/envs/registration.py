"""Versioned Gymnasium ids, and :func:`register_scenario` (``jitgym.register_scenario``).

The ids register no step limit (``max_episode_steps=None``): an episode lasts ``episode_s``
seconds (default 50), a number of steps that depends on ``control_hz``, so the env truncates
itself; ``env.spec.max_episode_steps`` reports that count, and ``gymnasium.make(...,
max_episode_steps=k)`` ends episodes after k steps if that is sooner.
"""

from __future__ import annotations

import gymnasium as gym

ENTRY_POINT = "jitgym.envs.follow_env:FollowEnv"
# gymnasium.make_vec(..., vectorization_mode="vector_entry_point"): the batched env (oracle)
VECTOR_ENTRY_POINT = "jitgym.envs.vector:make_vector_env"

SCENARIO_IDS = {
    "Straight": "straight",
    "Turning": "turning",
    "Aggressive": "aggressive",
    "Occlusion": "occlusion",
    "Cluttered": "cluttered",
    "Crowd": "crowd",
}
# What each version fixes: v1 adds the distance band to success (follow_band_m = 2 m).
VERSION_KWARGS = {0: {}, 1: {"follow_band_m": 2.0}}
LATEST_VERSION = 1
LATEST_ID = f"jitgym/Follow-v{LATEST_VERSION}"


def version_kwargs(version: int) -> dict:
    """The ``gymnasium.make`` keywords that turn any id into version ``version``'s behaviour
    (every field some version fixes, at that version's value or the ``FollowConfig`` default)."""
    if version not in VERSION_KWARGS:
        raise ValueError(f"env version must be one of {sorted(VERSION_KWARGS)}, got {version!r}")
    from jitgym.envs.config import FollowConfig

    names = sorted({k for fixed in VERSION_KWARGS.values() for k in fixed})
    default = FollowConfig.__dataclass_fields__
    return {k: VERSION_KWARGS[version].get(k, default[k].default) for k in names}


# id → fixed kwargs. Follow-vN takes the scenario as an argument (default: occlusion).
ENV_IDS: dict[str, dict] = {}
for _version, _fixed in VERSION_KWARGS.items():
    ENV_IDS[f"jitgym/Follow-v{_version}"] = dict(_fixed)
    for _name, _scenario in SCENARIO_IDS.items():
        ENV_IDS[f"jitgym/Follow{_name}-v{_version}"] = {"scenario": _scenario, **_fixed}


def register_envs() -> None:
    for env_id, kwargs in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point=ENTRY_POINT,
                vector_entry_point=VECTOR_ENTRY_POINT,
                max_episode_steps=None,  # the env ends episodes at episode_s
                kwargs=dict(kwargs),
            )


def register_scenario(name: str, factory, *, overwrite: bool = False) -> None:
    """Register scenario ``name``: ``factory(seed, **params) -> Scenario`` or a
    ``ScenarioConfig`` (:func:`jitgym.sim.scenarios.register_scenario`); then
    ``gymnasium.make(..., scenario=name, scenario_kwargs={...})`` flies it."""
    from jitgym.sim.scenarios import register_scenario as register

    register(name, factory, overwrite=overwrite)
