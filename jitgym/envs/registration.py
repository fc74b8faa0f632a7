"""Versioned Gymnasium ids. Time limits are a registration setting, not env code."""

from __future__ import annotations

import gymnasium as gym

ENTRY_POINT = "jitgym.envs.follow_env:FollowEnv"
# gymnasium.make_vec(..., vectorization_mode="vector_entry_point"): the batched env (oracle)
VECTOR_ENTRY_POINT = "jitgym.envs.vector:make_vector_env"
MAX_EPISODE_STEPS = 500  # 50 s at the default 10 Hz control rate

# id → fixed kwargs. Follow-v0 takes the scenario as an argument (default: occlusion).
ENV_IDS: dict[str, dict] = {
    "jitgym/Follow-v0": {},
    "jitgym/FollowStraight-v0": {"scenario": "straight"},
    "jitgym/FollowTurning-v0": {"scenario": "turning"},
    "jitgym/FollowAggressive-v0": {"scenario": "aggressive"},
    "jitgym/FollowOcclusion-v0": {"scenario": "occlusion"},
    "jitgym/FollowCluttered-v0": {"scenario": "cluttered"},
    "jitgym/FollowCrowd-v0": {"scenario": "crowd"},
}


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
