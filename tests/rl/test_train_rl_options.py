"""train_rl.py's algorithms, hyperparameter sources (flags > --hyperparams YAML > defaults),
env kwargs, frame stacking and throughput, with tiny budgets (dummy VecEnv, one env, oracle
perception, the straight scenario)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from jitgym.policies import load_policy

ROOT = Path(__file__).resolve().parents[2]
ALGOS = ["ppo", "a2c", "sac", "td3", "recurrentppo", "tqc"]


def _args(mod, out, **kw):
    base = dict(
        scenario="straight",
        total_timesteps=64,
        n_envs=1,
        vec_env="dummy",
        eval_freq=10_000_000,
        checkpoint_freq=10_000_000,
        out=str(out),
        progress_bar=False,
    )
    base.update(kw)
    return mod.Args(**base)


def _small(algo: str) -> dict:
    """Per-algorithm budget flags: a rollout of 64 steps, minibatches of 32."""
    if algo in ("ppo", "recurrentppo"):
        return {"n_steps": 64, "batch_size": 32}
    if algo == "a2c":
        return {"n_steps": 16}
    return {"batch_size": 32}


def _fly_beside_sb3(model, folder: Path, frame_stack: int, steps: int = 12) -> int:
    """Step the follow env through SB3's own wrappers (VecFrameStack, VecNormalize with the
    run's statistics) with the model's actions over episodes of 5 steps, and check that the
    policy loaded from ``folder`` gives the same action from each raw observation alone.
    Returns the number of episode ends crossed."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack, VecNormalize

    from jitgym.rl import make_env_fn

    policy = load_policy(str(folder))
    assert policy.frame_stack == frame_stack
    kwargs = {"scenario": "straight", "perception": "oracle", "max_episode_steps": 5}
    base = DummyVecEnv([make_env_fn("jitgym/Follow-v1", kwargs, 7, 0)])
    trained = model.get_vec_normalize_env()
    venv = VecNormalize(
        VecFrameStack(base, frame_stack), training=False, norm_reward=False,
        clip_obs=trained.clip_obs,
    )  # fmt: skip
    venv.obs_rms = trained.obs_rms
    obs, state, start, ends = venv.reset(), None, np.array([True]), 0
    policy.reset()
    for _ in range(steps):
        expected, state = model.predict(obs, state=state, episode_start=start, deterministic=True)
        action = policy.predict(base.buf_obs[None][0])  # the env's own observation
        assert action.shape == (4,) and np.all(np.abs(action) <= 1.0)
        np.testing.assert_array_equal(action, expected[0])
        obs, _, start, _ = venv.step(expected)
        if start[0]:
            policy.reset()
            ends += 1
    venv.close()
    return ends


@pytest.mark.parametrize("algo", ALGOS)
def test_every_algo_trains_256_steps_and_its_frame_stacked_final_flies_as_the_model(
    train_rl, tmp_path, algo
):
    torch.set_num_threads(1)
    run = tmp_path / algo
    folder, model = train_rl.main(
        _args(train_rl, run, algo=algo, total_timesteps=256, frame_stack=3, **_small(algo))
    )
    assert model.num_timesteps >= 256
    meta = json.loads((folder / "policy.json").read_text())
    assert meta["algo"] == algo and meta["frame_stack"] == 3
    assert meta["architecture"]["kwargs"]["observation_space"]["shape"] == [3 * 45]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["timesteps"] == model.num_timesteps and summary["wall_time_s"] > 0
    assert summary["steps_per_s"] == meta["steps_per_s"] > 0
    if algo == "recurrentppo":
        assert load_policy(str(run)).recurrent
    # The loaded policy stacks the observations itself; its actions equal the SB3 model's on
    # the same observations, across two episode ends (stack and LSTM state reset each).
    assert _fly_beside_sb3(model, folder, frame_stack=3) == 2


def test_a_frame_stacked_runs_checkpoint_loads_with_its_frame_stack(train_rl, tmp_path):
    import shutil
    import warnings

    from jitgym.policies import UnsafeFileWarning

    run = tmp_path / "run"
    train_rl.main(
        _args(train_rl, run, frame_stack=2, n_steps=32, batch_size=32, checkpoint_freq=32)
    )
    shutil.rmtree(run / "final")  # a run stopped before its end: its newest checkpoint
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnsafeFileWarning)
        policy = load_policy(str(run), trust=True)
    assert policy.frame_stack == 2 and policy.meta["source"].endswith("rl_model_64_steps.zip")
    obs = np.zeros(45, dtype=np.float32)
    assert policy.predict(obs).shape == (4,) and policy.predict(obs).shape == (4,)


def test_frame_stacked_policy_fills_its_stack_as_vec_frame_stack_does():
    import gymnasium as gym
    from gymnasium import spaces
    from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack

    from jitgym.policies import SB3FollowPolicy

    class Replay(gym.Env):
        """An env that plays back fixed observations."""

        def __init__(self, observations):
            self.observations, self.k = observations, 0
            self.observation_space = spaces.Box(-10, 10, (3,), np.float32)
            self.action_space = spaces.Box(-1, 1, (1,), np.float32)

        def reset(self, seed=None, options=None):
            self.k = 0
            return self.observations[0], {}

        def step(self, action):
            self.k += 1
            done = self.k == 3  # an episode end, so the stack starts again from zeros
            return self.observations[self.k], 0.0, done, False, {}

    class Echo:
        """A policy that returns its input: what the network is given."""

        observation_space = spaces.Box(-10, 10, (9,), np.float32)

        def predict(self, obs, deterministic=True):
            return obs, None

    observations = np.arange(1, 1 + 3 * 6, dtype=np.float32).reshape(6, 3)
    venv = VecFrameStack(DummyVecEnv([lambda: Replay(observations)]), 3)
    policy = SB3FollowPolicy(Echo(), frame_stack=3)
    stacked = [venv.reset()[0]]
    stacked += [venv.step(np.zeros((1, 1)))[0][0] for _ in range(3)]
    policy.reset()
    got = [policy.predict(o) for o in observations[:3]]
    policy.reset()  # the episode ended: the env's reset observation starts a new stack
    got.append(policy.predict(observations[0]))
    np.testing.assert_array_equal(np.stack(got), np.stack(stacked))
    np.testing.assert_array_equal(got[0], [0, 0, 0, 0, 0, 0, 1, 2, 3])


def test_hyperparams_yaml_applies_under_the_flags_and_env_kwargs_reach_the_env(train_rl, tmp_path):
    yml = tmp_path / "ppo.yml"
    yml.write_text(
        "jitgym/Follow-v1:\n"
        "  n_timesteps: !!float 64\n"
        "  policy: 'MlpPolicy'\n"
        "  n_steps: 32\n"
        "  batch_size: 16\n"
        "  ent_coef: 0.02\n"
        "  learning_rate: lin_1e-3\n"
        '  policy_kwargs: "dict(net_arch=[32, 32], activation_fn=nn.ReLU)"\n'
        "  normalize: \"{'norm_obs': True, 'norm_reward': False}\"\n"
        "  env_kwargs:\n"
        "    follow_distance_m: 5.0\n"
        "    follow_height_m: 2.5\n"
    )
    args = _args(
        train_rl, tmp_path / "run", total_timesteps=None, hyperparams=str(yml), batch_size=32,
        env_kwargs='{"follow_distance_m": 6.0}',
    )  # fmt: skip
    _, model = train_rl.main(args)
    assert model.num_timesteps == 64  # the file's n_timesteps
    assert model.n_steps == 32 and model.ent_coef == 0.02  # the file's
    assert model.batch_size == 32  # the flag's, over the file's 16
    assert model.policy.activation_fn is torch.nn.ReLU
    assert model.policy.mlp_extractor.policy_net[0].out_features == 32
    assert model.lr_schedule(1.0) == pytest.approx(1e-3)
    assert model.lr_schedule(0.5) == pytest.approx(5e-4)
    assert model.get_vec_normalize_env().norm_reward is False
    config = model.get_env().get_attr("config")[0]
    assert config.follow_distance_m == 6.0  # --env-kwargs over the file's env_kwargs
    assert config.follow_height_m == 2.5  # the file's
    assert config.scenario == "straight"


def test_algo_kwargs_reach_the_algorithm(train_rl, tmp_path):
    _, model = train_rl.main(
        _args(train_rl, tmp_path / "run", algo="a2c", n_steps=16,
              algo_kwargs='{"ent_coef": 0.01, "policy_kwargs": {"net_arch": [24, 24], '
                          '"activation_fn": "nn.ReLU"}}')
    )  # fmt: skip
    assert model.ent_coef == 0.01 and model.n_steps == 16 and model.gamma == 0.98
    assert model.policy.mlp_extractor.policy_net[0].out_features == 24
    assert model.policy.activation_fn is torch.nn.ReLU


def _settings(mod, **kw):
    return mod.resolve_settings(mod.Args(**kw))


def test_defaults_and_bad_hyperparameters_are_named(train_rl, tmp_path):
    mod = train_rl
    s = _settings(mod)
    assert (s.total_timesteps, s.n_envs, s.frame_stack, s.policy) == (300_000, 2, 1, "MlpPolicy")
    assert s.algo_kwargs == {
        "learning_rate": 3e-4, "gamma": 0.98, "batch_size": 256, "n_steps": 1024,
        "policy_kwargs": {"net_arch": [128, 128]},
    }  # fmt: skip
    assert _settings(mod, algo="recurrentppo").policy == "MlpLstmPolicy"
    assert "n_steps" not in _settings(mod, algo="sac").algo_kwargs  # n-step returns: SB3's 1
    with pytest.raises(ValueError, match=r"--algo must be one of ppo, a2c, sac, td3.*'dqn'"):
        _settings(mod, algo="dqn")
    yml = tmp_path / "h.yml"
    yml.write_text("n_stepz: 5\nent_coef: 0.1\nenv_wrapper: x\n")
    with pytest.raises(ValueError, match=r"unknown keys \['env_wrapper', 'n_stepz'\] for ppo"):
        _settings(mod, hyperparams=str(yml))
    yml.write_text("policy_kwargs: \"dict(x=__import__('os').system('true'))\"\n")
    with pytest.raises(ValueError, match="is not allowed"):
        _settings(mod, hyperparams=str(yml))
    yml.write_text("policy: CnnLstmPolicy\n")
    with pytest.raises(ValueError, match="policy must be one of"):
        _settings(mod, hyperparams=str(yml))
    with pytest.raises(ValueError, match="cannot read it"):
        _settings(mod, hyperparams=str(tmp_path / "missing.yml"))
    with pytest.raises(ValueError, match=r"\['foo'\] are not arguments of PPO"):
        _settings(mod, algo_kwargs='{"foo": 1}')
    with pytest.raises(ValueError, match="--algo-kwargs must be a JSON object"):
        _settings(mod, algo_kwargs="[1]")
    with pytest.raises(ValueError, match="given twice, by --gamma and by --algo-kwargs"):
        _settings(mod, gamma=0.9, algo_kwargs='{"gamma": 0.99}')
    with pytest.raises(ValueError, match="--batch-size 32: a2c has no batch_size"):
        _settings(mod, algo="a2c", batch_size=32)
    with pytest.raises(ValueError, match="gamma must be a number in"):
        _settings(mod, gamma=1.5)
    with pytest.raises(ValueError, match="learning_rate must be a number > 0.*'lin_x'"):
        _settings(mod, algo_kwargs='{"learning_rate": "lin_x"}')


@pytest.mark.parametrize(
    ("field", "value", "named"),
    [
        ("total_timesteps", -5, "--total-timesteps must be a positive integer, got -5"),
        ("total_timesteps", 0, "--total-timesteps must be a positive integer, got 0"),
        ("n_envs", 0, "--n-envs must be a positive integer, got 0"),
        ("frame_stack", 0, "--frame-stack must be a positive integer, got 0"),
        ("n_steps", -1, "n_steps must be a positive integer, got -1"),
    ],
)
def test_nonsense_numbers_are_refused_by_name(train_rl, tmp_path, field, value, named):
    with pytest.raises(ValueError, match=named):
        train_rl.main(_args(train_rl, tmp_path / "run", **{field: value}))
    assert not (tmp_path / "run").exists()  # refused before anything is written


def test_nonsense_yaml_numbers_are_refused_by_name(train_rl, tmp_path):
    yml = tmp_path / "h.yml"
    yml.write_text("n_timesteps: -1\n")
    with pytest.raises(ValueError, match=r"h.yml: n_timesteps must be a positive integer"):
        _settings(train_rl, hyperparams=str(yml))
    yml.write_text("normalize: {norm_obs: true, clip: 3}\n")
    with pytest.raises(ValueError, match=r"normalize has unknown keys \['clip'\]"):
        _settings(train_rl, hyperparams=str(yml))


def test_env_kwargs_and_perception_pass_through_to_the_batched_env(train_rl):
    mod = train_rl
    pem = _settings(
        mod, vec_env="batched", perception="pem", perception_kwargs='{"path": "model.json"}',
        env_kwargs='{"follow_distance_m": 5.0, "max_episode_steps": 20}',
    )  # fmt: skip
    assert pem.env_kwargs == {
        "scenario": "straight,turning,occlusion,cluttered", "perception": "pem",
        "follow_distance_m": 5.0, "max_episode_steps": 20,
        "perception_kwargs": {"path": "model.json"},  # unchanged: no threads for a model file
    }  # fmt: skip
    assert "perception_kwargs" not in _settings(mod, perception="jittrack-pem").env_kwargs
    tracker = _settings(mod, perception="motr-baseline").env_kwargs["perception_kwargs"]
    assert tracker == {"threads": 1}
    for bad in ("[1]", "{follow_distance_m: 5}"):
        with pytest.raises(ValueError, match="--env-kwargs must be a JSON object"):
            _settings(mod, env_kwargs=bad)
    with pytest.raises(ValueError, match=r"--env-kwargs: \['scenario'\] have their own flags"):
        _settings(mod, env_kwargs='{"scenario": "crowd"}')


def test_batched_training_evaluates_with_a_frame_stack(train_rl, tmp_path):
    run = tmp_path / "batched"
    _, model = train_rl.main(
        _args(train_rl, run, vec_env="batched", n_envs=2, n_steps=16, batch_size=32,
              frame_stack=2, eval_freq=32, eval_episodes=1,
              env_kwargs='{"max_episode_steps": 10}')
    )  # fmt: skip
    assert model.num_timesteps >= 64
    evaluations = np.load(run / "eval" / "evaluations.npz")
    assert list(evaluations["timesteps"]) == [32, 64]
    config = model.get_env().get_attr("config")[0]
    assert config.perception == "oracle" and config.follow_band_m == 2.0  # the v1 id's rule


def test_progress_bar_shows_env_steps_per_second():
    import gymnasium as gym
    from stable_baselines3 import PPO

    from jitgym.rl import ThroughputProgressBar

    bar = ThroughputProgressBar(refresh_s=0.0)
    model = PPO("MlpPolicy", gym.make("Pendulum-v1"), n_steps=32, batch_size=32, n_epochs=1)
    model.learn(total_timesteps=64, callback=bar)
    rate, unit = bar.pbar.desc.split()
    assert unit == "steps/s" and float(rate.replace(",", "")) > 0
    assert bar.steps_per_s > 0


def test_total_timesteps_below_one_exits_2_with_one_line(tmp_path, train_rl_cli):
    done, err = train_rl_cli(
        "--total-timesteps", "-5", "--out", str(tmp_path / "run"), "--vec-env", "dummy",
        "--n-envs", "1",
    )  # fmt: skip
    assert done.returncode == 2 and len(err) == 1, done.stderr
    assert err[0] == "train_rl.py: error: --total-timesteps must be a positive integer, got -5"
    assert done.stdout == ""


@pytest.mark.parametrize("algo", ALGOS)
def test_shipped_hyperparameter_files_write_out_the_defaults(train_rl, algo):
    path = ROOT / "policies" / "hyperparams" / f"{algo}.yml"
    assert _settings(train_rl, algo=algo, hyperparams=str(path)) == _settings(train_rl, algo=algo)


def test_the_shipped_policys_hyperparameter_file_holds_its_card_settings(train_rl):
    """policies/hyperparams/ppo-follow.yml: what the ppo-follow model card says it trained with."""
    s = _settings(train_rl, hyperparams=str(ROOT / "policies" / "hyperparams" / "ppo-follow.yml"))
    assert (s.total_timesteps, s.n_envs, s.frame_stack) == (1_000_000, 32, 1)
    assert s.algo_kwargs == {
        "learning_rate": 3e-4, "gamma": 0.98, "batch_size": 512, "n_steps": 256,
        "policy_kwargs": {"net_arch": [128, 128]},
    }  # fmt: skip


@pytest.mark.parametrize(
    ("stage", "steps", "lr", "collision", "proximity"),
    [(2, 1_400_000, 2e-4, 10.0, 1.0), (3, 2_000_000, 1e-4, 20.0, 2.0)],
)
def test_the_shipped_policys_later_stages_hold_their_card_settings(
    train_rl, stage, steps, lr, collision, proximity
):
    """policies/hyperparams/ppo-follow-stage<k>.yml: the fine-tuning stages the model card
    names (the first stage's network, the proximity term on, perception strength drawn)."""
    path = ROOT / "policies" / "hyperparams" / f"ppo-follow-stage{stage}.yml"
    s = _settings(train_rl, hyperparams=str(path))
    assert (s.total_timesteps, s.n_envs, s.frame_stack) == (steps, 32, 1)
    assert s.algo_kwargs["learning_rate"] == lr
    assert s.algo_kwargs["policy_kwargs"] == {"net_arch": [128, 128]}
    weights = s.env_kwargs["reward_weights"]
    assert (weights["collision"], weights["proximity"]) == (collision, proximity)
    assert s.env_kwargs["domain_randomization"] == {"perception_strength": [1.0, 1.5]}
