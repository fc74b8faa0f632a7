"""Versioned Gymnasium ids. Time limits are a registration setting, not env code."""

from __future__ import annotations

import gymnasium as gym

ENTRY_POINT = "jitgym.envs.follow_env:FollowEnv"
# gymnasium.make_vec(..., vectorization_mode="vector_entry_point"): the batched env (oracle)
VECTOR_ENTRY_POINT = "jitgym.envs.vector:make_vector_env"
MAX_EPISODE_STEPS = 500  # 50 s at the default 10 Hz control rate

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
                max_episode_steps=MAX_EPISODE_STEPS,
                kwargs=dict(kwargs),
            )
