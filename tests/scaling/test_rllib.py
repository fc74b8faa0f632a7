"""``jitgym.rllib.register``: every jitgym id in Ray's env registry, env_config as make's kwargs."""

import gymnasium as gym
import numpy as np

import jitgym.rllib


def test_register_puts_every_id_in_rays_registry_with_env_config_as_kwargs(ray_local):
    from ray.tune.registry import ENV_CREATOR, _global_registry

    ids = jitgym.rllib.register()
    assert ids == sorted(i for i in gym.registry if i.startswith("jitgym/"))
    assert {"jitgym/Follow-v0", "jitgym/FollowStraight-v0"} <= set(ids)
    for env_id in ids:
        assert _global_registry.contains(ENV_CREATOR, env_id), env_id
    creator = _global_registry.get(ENV_CREATOR, "jitgym/FollowTurning-v0")
    env = creator({"perception": "oracle", "max_episode_steps": 3})
    try:
        assert env.spec.id == "jitgym/FollowTurning-v0" and env.spec.max_episode_steps == 3
        assert env.unwrapped.config.scenario == "turning"
        obs, _ = env.reset(seed=1)
        reference = gym.make("jitgym/FollowTurning-v0", perception="oracle", max_episode_steps=3)
        expected, _ = reference.reset(seed=1)
        reference.close()
        assert np.array_equal(obs, expected)
        truncated = False
        for _ in range(3):
            *_, truncated, _ = env.step(env.action_space.sample() * 0)
        assert truncated
    finally:
        env.close()
