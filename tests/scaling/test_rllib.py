"""``jitgym.rllib``: every jitgym id in Ray's env registry (env_config as make's kwargs), PPO
trained with RLlib on the oracle env, and its checkpoint flown through the RLlib policy adapter
(``jitgym.policies.rllib_policy``) in the follow benchmark."""

import shutil
import sys

import gymnasium as gym
import numpy as np
import pytest

import jitgym.rllib
from jitgym.bench.follow import run_benchmark
from jitgym.errors import JitGymUserError
from jitgym.policies import UnsafeFileWarning, UntrustedFileError, check_policy, load_policy
from jitgym.policies.rllib_policy import RLlibFollowPolicy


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


# ---- train_ppo and the RLlib policy adapter ----------------------------------------------------

TINY_PPO = dict(
    iterations=2,
    num_env_runners=1,
    train_batch_size=64,
    minibatch_size=32,
    num_epochs=1,
    hidden_sizes=(32, 32),
)
ORACLE_SHORT = {"perception": "oracle", "max_episode_steps": 20}


@pytest.fixture(scope="module")
def ppo_run(ray_local, tmp_path_factory):
    """Two PPO iterations on the oracle env (64 steps each, one env runner): the run folder."""
    out = tmp_path_factory.mktemp("rllib") / "ppo"
    checkpoint = jitgym.rllib.train_ppo(
        "jitgym/FollowStraight-v1", ORACLE_SHORT, out=out, **TINY_PPO
    )
    assert checkpoint == out / "checkpoint"
    return out


def test_ppo_trains_two_iterations_and_its_policy_flies_a_benchmark_episode(ppo_run):
    assert (ppo_run / "checkpoint" / "rllib_checkpoint.json").is_file()
    with pytest.warns(UnsafeFileWarning, match="RLlib checkpoint"):
        result = run_benchmark(
            [str(ppo_run)], ["straight"], ["oracle"], episodes=1, workers=1,
            max_episode_steps=20, trust_files=True, progress=False,
        )  # fmt: skip
    (episode,) = result.episodes
    assert episode.policy == str(ppo_run) and episode.scenario == "straight"
    assert 1 <= episode.length <= 20 and np.isfinite(episode.total_reward)
    assert episode.termination_reason in ("time_limit", "collision", "lost", "mislead")
    assert [row.episodes for row in result.summary] == [1]


def test_rllib_policy_is_deterministic_in_range_and_each_folder_form_loads_the_module(ppo_run):
    checkpoint = ppo_run / "checkpoint"
    module = checkpoint / "learner_group" / "learner" / "rl_module" / "default_policy"
    env = gym.make("jitgym/FollowStraight-v1", perception="oracle")
    try:
        observations = [env.reset(seed=s)[0] for s in range(3)]
        observations += [env.step(env.action_space.sample() * 0)[0] for _ in range(3)]
        with pytest.warns(UnsafeFileWarning):
            policies = [load_policy(str(p), env, trust=True) for p in (ppo_run, checkpoint, module)]
    finally:
        env.close()
    assert all(isinstance(p, RLlibFollowPolicy) for p in policies)
    assert policies[0].name == "ppo"
    actions = [[p.predict(obs) for obs in observations] for p in policies]
    for action in actions[0]:
        assert action.dtype == np.float32 and action.shape == (4,)
        assert np.all(np.abs(action) <= 1.0)
    policies[0].reset()
    again = [policies[0].predict(obs) for obs in observations]
    assert all(np.array_equal(a, b) for a, b in zip(actions[0], again, strict=True))
    for other in actions[1:]:  # the same module whichever folder names it
        assert all(np.array_equal(a, b) for a, b in zip(actions[0], other, strict=True))
    assert len({a.tobytes() for a in actions[0]}) > 1  # it reads the observation


def test_an_rllib_checkpoint_is_refused_without_trust_before_it_is_read(ppo_run):
    with pytest.raises(
        UntrustedFileError, match=r"checkpoint is an RLlib checkpoint .*--trust-files"
    ):
        check_policy(str(ppo_run))
    with pytest.raises(UntrustedFileError, match="RLlib checkpoint"):
        load_policy(str(ppo_run / "checkpoint"))
    with pytest.raises(UntrustedFileError):
        run_benchmark([str(ppo_run)], ["straight"], episodes=1, workers=1, progress=False)


def test_a_checkpoint_whose_connectors_change_observations_is_refused_by_name(ppo_run, tmp_path):
    import ray.cloudpickle as pickle
    from ray.rllib.connectors.env_to_module.mean_std_filter import MeanStdFilter

    copy = tmp_path / "filtered"
    shutil.copytree(ppo_run / "checkpoint", copy)
    ctor_file = copy / "env_runner" / "env_to_module_connector" / "class_and_ctor_args.pkl"
    ctor = pickle.loads(ctor_file.read_bytes())
    ctor["ctor_args_and_kwargs"][1]["connectors"].insert(1, (MeanStdFilter, (), {}))
    ctor_file.write_bytes(pickle.dumps(ctor))
    with (
        pytest.warns(UnsafeFileWarning),
        pytest.raises(JitGymUserError, match="env_to_module_connector: MeanStdFilter"),
    ):
        load_policy(str(copy), trust=True)


@pytest.mark.parametrize(
    ("model_config", "action_high", "message"),
    [
        ({"use_lstm": True, "lstm_cell_size": 8, "fcnet_hiddens": [8]}, 1.0, "recurrent"),
        ({"fcnet_hiddens": [8]}, 2.0, r"acts in Box\(-2.0, 2.0, \(4,\), float32\), not"),
    ],
    ids=["recurrent", "action-space"],
)
def test_a_module_the_adapter_cannot_fly_is_refused(tmp_path, model_config, action_high, message):
    from ray.rllib.algorithms.ppo.torch.default_ppo_torch_rl_module import (
        DefaultPPOTorchRLModule,
    )
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    env = gym.make("jitgym/FollowStraight-v1", perception="oracle")
    spec = RLModuleSpec(
        module_class=DefaultPPOTorchRLModule,
        observation_space=env.observation_space,
        action_space=gym.spaces.Box(-action_high, action_high, (4,), np.float32),
        model_config=model_config,
    )
    env.close()
    spec.build().save_to_path(tmp_path / "module")
    with pytest.warns(UnsafeFileWarning), pytest.raises(JitGymUserError, match=message):
        load_policy(str(tmp_path / "module"), trust=True)


def test_a_module_for_another_observation_shape_is_refused_with_both_shapes(ppo_run):
    env = gym.make("jitgym/FollowStraight-v1", perception="oracle", lidar_sectors=8)
    try:
        with (
            pytest.warns(UnsafeFileWarning),
            pytest.raises(JitGymUserError, match=r"shape \(45,\), the env gives \(37,\)"),
        ):
            load_policy(str(ppo_run), env, trust=True)
    finally:
        env.close()


def test_an_rllib_checkpoint_without_rllib_names_the_install_command(ppo_run, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray.rllib.core.rl_module.rl_module", None)
    with pytest.raises(
        JitGymUserError, match=r"RLlib policies need RLlib.*pip install -e '\.\[ray\]'"
    ):
        check_policy(str(ppo_run), trust=True)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"env_id": "CartPole-v1"}, r"one of the jitgym ids \[.*\], got 'CartPole-v1'"),
        ({"iterations": 0}, "iterations must be an int >= 1, got 0"),
        ({"num_env_runners": -1}, "num_env_runners must be an int >= 0, got -1"),
        ({"minibatch_size": 128}, "minibatch_size 128 > train_batch_size 64"),
        ({"hidden_sizes": ()}, r"hidden_sizes must be a non-empty sequence of ints >= 1, got \(\)"),
        ({"env_config": {"perception": "sonar"}}, "env_config .* perception must be .*'sonar'"),
        ({"address": "my-cluster"}, "host:port .* got 'my-cluster'"),
    ],
)  # fmt: skip
def test_train_ppo_refuses_bad_arguments_before_training(tmp_path, change, message):
    arguments = {"env_id": "jitgym/FollowStraight-v1", "env_config": ORACLE_SHORT, **TINY_PPO}
    arguments.update(change)
    with pytest.raises(JitGymUserError, match=message):
        jitgym.rllib.train_ppo(out=tmp_path / "ppo", **arguments)
    assert not (tmp_path / "ppo").exists()
