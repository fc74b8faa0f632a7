"""Smoke and determinism tests of train_rl.py with tiny budgets."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from jitgym.policies import UnsafeFileWarning


def _args(mod, out, **kw):
    base = dict(
        algo="ppo",
        scenario="straight",
        total_timesteps=64,
        n_envs=1,
        vec_env="dummy",
        n_steps=64,
        batch_size=32,
        eval_freq=10_000_000,
        checkpoint_freq=10_000_000,
        out=str(out),
        progress_bar=False,
    )
    base.update(kw)
    return mod.Args(**base)


def _names_both_files(caught, steps: str) -> None:
    """The trust warnings name the checkpoint's .zip and its VecNormalize .pkl."""
    text = " ".join(str(w.message) for w in caught)
    assert f"rl_model_{steps}_steps.zip" in text, text
    assert f"rl_model_vecnormalize_{steps}_steps.pkl" in text, text


def test_smoke_train_save_load_evaluate(train_rl, tmp_path):
    mod = train_rl
    folder, model = mod.main(_args(mod, tmp_path / "run", total_timesteps=128))
    assert model.num_timesteps >= 128
    assert (folder / "policy.pt").exists() and (folder / "obs_norm.npz").exists()
    assert not (folder / "model.zip").exists()  # the safe format: nothing unpickled to load
    import jitgym  # noqa: F401
    from jitgym.policies import load_policy

    env = gym.make("jitgym/FollowStraight-v0", max_episode_steps=30, perception="oracle")
    policy = load_policy(str(folder), env)
    obs, _ = env.reset(seed=3)
    total = 0.0
    for _ in range(30):
        action = policy.predict(obs)
        assert action.shape == (4,) and np.all(np.abs(action) <= 1.0)
        obs, r, term, trunc, _ = env.step(action)
        total += r
        if term or trunc:
            break
    assert np.isfinite(total)
    # The saved normaliser is the training one: the policy sees normalised observations.
    z = policy.normalize(obs)
    assert z.shape == obs.shape and np.all(np.abs(z) <= 10.0)
    env.close()


def test_same_seed_same_first_rollout(train_rl, tmp_path):
    mod = train_rl
    torch.set_num_threads(1)
    _, a = mod.main(_args(mod, tmp_path / "a", seed=5))
    _, b = mod.main(_args(mod, tmp_path / "b", seed=5))
    _, c = mod.main(_args(mod, tmp_path / "c", seed=6))
    ra, rb, rc = a.rollout_buffer, b.rollout_buffer, c.rollout_buffer
    assert np.array_equal(ra.observations, rb.observations)
    assert np.array_equal(ra.actions, rb.actions) and np.array_equal(ra.rewards, rb.rewards)
    assert not np.array_equal(ra.actions, rc.actions)


def test_bad_algo_raises(train_rl, tmp_path):
    mod = train_rl
    with pytest.raises(ValueError, match="--algo"):
        mod.main(_args(mod, tmp_path, algo="dqn"))


def test_help_text_comes_from_field_docstrings(train_rl):
    mod = train_rl
    from jitgym.rl import dataclass_parser

    text = dataclass_parser(mod.Args).format_help()
    assert "comma-separated mix drawn per episode" in text and "--total-timesteps" in text


def test_resume_continues_counts_monitor_and_evaluations(train_rl, tmp_path):
    mod = train_rl
    torch.set_num_threads(1)
    run = tmp_path / "run"
    kw = dict(checkpoint_freq=64, eval_freq=64, eval_episodes=1)
    mod.main(_args(mod, run, total_timesteps=64, **kw))
    rows_before = len((run / "monitor" / "0.monitor.csv").read_text().splitlines())
    with pytest.warns(UnsafeFileWarning) as caught:
        _, model = mod.main(
            _args(mod, run, total_timesteps=128, resume=True, trust_files=True, **kw)
        )
    _names_both_files(caught, "64")
    # The step counter continues from the 64-step checkpoint instead of restarting at 0.
    assert 128 <= model.num_timesteps < 256
    evaluations = np.load(run / "eval" / "evaluations.npz")
    assert list(evaluations["timesteps"]) == [64, 128]
    # The monitor CSV is appended to (its header once), not overwritten.
    lines = (run / "monitor" / "0.monitor.csv").read_text().splitlines()
    assert len(lines) >= rows_before and sum(line.startswith("#") for line in lines) == 1
    from jitgym.rl import read_monitor

    episodes = read_monitor(run / "monitor")
    # Episode ends are counted in env steps: increasing, and within what was trained.
    assert len(episodes["r"]) == len(lines) - 2 and np.all(np.diff(episodes["steps"]) > 0)
    assert episodes["steps"][-1] <= model.num_timesteps
    assert (run / "training_curves.png").stat().st_size > 1000


def test_perception_kwargs_reach_the_env_and_bad_json_is_rejected(train_rl, tmp_path):
    mod = train_rl
    _, model = mod.main(
        _args(mod, tmp_path / "noisy", perception_kwargs='{"miss_rate": 0.5, "id_swap_prob": 0.2}')
    )
    config = model.get_env().get_attr("config")[0]
    assert dict(config.perception_kwargs) == {"miss_rate": 0.5, "id_swap_prob": 0.2}
    for bad in ("[0.5]", "{miss_rate: 0.5}"):
        with pytest.raises(ValueError, match="--perception-kwargs must be a JSON object"):
            mod.main(_args(mod, tmp_path / "bad", perception_kwargs=bad))


def test_exported_checkpoint_acts_like_the_checkpoint(train_rl, tmp_path):
    import pickle

    from stable_baselines3 import PPO

    from jitgym.policies import SB3FollowPolicy
    from jitgym.rl import export_checkpoint

    mod = train_rl
    run = tmp_path / "run"
    mod.main(_args(mod, run, total_timesteps=64, checkpoint_freq=64))
    ckpt = run / "checkpoints"
    pair = (ckpt / "rl_model_64_steps.zip", ckpt / "rl_model_vecnormalize_64_steps.pkl")
    with pytest.raises(ValueError, match="trust"):
        export_checkpoint(*pair, tmp_path / "refused")
    with pytest.warns(UnsafeFileWarning) as caught:
        folder = export_checkpoint(
            *pair, tmp_path / "exported", extra={"source": "test"}, trust=True
        )
    _names_both_files(caught, "64")
    policy = SB3FollowPolicy.from_folder(folder)
    assert policy.meta["timesteps"] == 64 and policy.meta["source"] == "test"
    # The same action as the checkpoint's model on the checkpoint's normalised observation.
    model = PPO.load(ckpt / "rl_model_64_steps.zip", device="cpu")
    with open(ckpt / "rl_model_vecnormalize_64_steps.pkl", "rb") as handle:
        vec_normalize = pickle.load(handle)
    obs = np.random.default_rng(0).uniform(-2, 2, size=model.observation_space.shape)
    obs = obs.astype(np.float32)
    expected, _ = model.predict(vec_normalize.normalize_obs(obs), deterministic=True)
    np.testing.assert_allclose(policy.predict(obs), expected, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="algo must be one of"):
        export_checkpoint(ckpt / "rl_model_64_steps.zip", ckpt / "x.pkl", tmp_path / "x", "dqn")


def test_init_from_starts_a_curriculum_stage_from_another_runs_checkpoint(train_rl, tmp_path):
    mod = train_rl
    first = tmp_path / "clean"
    mod.main(_args(mod, first, total_timesteps=64, checkpoint_freq=64))
    ckpt = first / "checkpoints" / "rl_model_64_steps.zip"
    with pytest.warns(UnsafeFileWarning) as caught:
        _, model = mod.main(
            _args(mod, tmp_path / "noisy", total_timesteps=128, init_from=str(ckpt),
                  perception_kwargs='{"miss_rate": 0.3}', trust_files=True)
        )  # fmt: skip
    _names_both_files(caught, "64")
    assert 128 <= model.num_timesteps < 192  # continued from 64, not restarted at 0
    with pytest.raises(ValueError, match="--init-from must be"):
        mod.main(_args(mod, tmp_path / "bad", init_from=str(tmp_path / "model.zip")))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        mod.main(_args(mod, tmp_path / "bad", init_from=str(tmp_path / "rl_model_5_steps.zip")))


def test_init_from_a_saved_policy_folder_continues_its_weights_and_statistics(
    train_rl, tmp_path
):
    """--init-from a safe-format folder: the new run starts from its weights (the first
    stage's actions before any update), its observation statistics and its step count;
    nothing unpickled, so no --trust-files; a folder of another network is refused."""
    import warnings

    from jitgym.policies import load_policy

    mod = train_rl
    stage1, _ = mod.main(_args(mod, tmp_path / "stage1", total_timesteps=64))
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnsafeFileWarning)  # nothing unpickled
        _, model = mod.main(
            _args(mod, tmp_path / "stage2", total_timesteps=128, init_from=str(stage1),
                  learning_rate=1e-12)
        )  # fmt: skip
    assert 128 <= model.num_timesteps < 192  # continued from 64
    env = gym.make("jitgym/FollowStraight-v0", perception="oracle")
    obs, _ = env.reset(seed=5)
    first = load_policy(str(stage1), env)
    second = load_policy(str(tmp_path / "stage2" / "final"), env)
    # lr 1e-12: the weights are the first stage's; the statistics moved on from its 64 steps.
    for a, b in zip(first.policy.parameters(), second.policy.parameters(), strict=True):
        assert torch.allclose(a, b, atol=1e-6)
    assert not np.array_equal(first.normalizer.mean, second.normalizer.mean)
    env.close()
    with pytest.raises(ValueError, match="network differs"):
        mod.main(
            _args(mod, tmp_path / "wide", init_from=str(stage1),
                  algo_kwargs='{"policy_kwargs": {"net_arch": [8]}}')
        )  # fmt: skip
    with pytest.raises(ValueError, match="not --algo a2c"):
        mod.main(_args(mod, tmp_path / "a2c", algo="a2c", batch_size=None, init_from=str(stage1)))
    with pytest.raises(ValueError, match="needs a policy.json"):
        mod.main(_args(mod, tmp_path / "empty", init_from=str(tmp_path)))


def test_tracker_envs_get_one_torch_thread_unless_told(train_rl, tmp_path):
    mod = train_rl
    _, model = mod.main(_args(mod, tmp_path / "jt", perception="jittrack"))
    assert dict(model.get_env().get_attr("config")[0].perception_kwargs) == {"threads": 1}
