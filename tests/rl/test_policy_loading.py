"""The policy-loading contract of ``jitgym.policies.load_policy`` and ``benchmark follow
--policies``: shipped names, train_rl.py run folders, SB3 / sb3-contrib ``.zip`` files (trusted),
``module:callable``; the safe format acts as the SB3 model did; recurrent state per episode."""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import jitgym  # noqa: F401  (registers the ids)
from jitgym.bench.follow import run_benchmark
from jitgym.cli import main
from jitgym.errors import JitGymUserError
from jitgym.policies import (
    SB3FollowPolicy,
    UnsafeFileWarning,
    UntrustedFileError,
    export_policy,
    load_policy,
    policy_names,
)

ROOT = Path(__file__).resolve().parents[2]
REFERENCE = ROOT / "tests" / "rl" / "data" / "ppo_follow_reference.npz"
BENCH = dict(scenarios=["straight"], episodes=1, max_episode_steps=5, workers=1, progress=False)


class SpacesEnv(gym.Env):
    """The follow env's spaces without its simulator: enough to build an SB3 model."""

    def __init__(self, observation_space, action_space):
        self.observation_space = observation_space
        self.action_space = action_space


@pytest.fixture(scope="module")
def follow_env():
    env = gym.make("jitgym/Follow-v0", perception="oracle", max_episode_steps=5)
    yield env
    env.close()


@pytest.fixture(scope="module")
def spaces_env(follow_env):
    return SpacesEnv(follow_env.observation_space, follow_env.action_space)


def _perturbed(model, seed: int = 0):
    """Random weights of the right shapes, so that actions depend on every parameter."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.policy.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=gen))
    return model


def _observations(space, n: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    low = np.where(np.isfinite(space.low), space.low, -5.0)
    high = np.where(np.isfinite(space.high), space.high, 5.0)
    return rng.uniform(low, high, size=(n, *space.shape)).astype(np.float32)


def _vecnormalize(spaces_env, path: Path, seed: int = 0):
    """A ``VecNormalize`` with non-trivial statistics, saved as SB3 does (a pickle)."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    vn = VecNormalize(DummyVecEnv([lambda: spaces_env]), clip_obs=5.0)
    rng = np.random.default_rng(seed)
    shape = spaces_env.observation_space.shape
    vn.obs_rms.mean = rng.normal(0.0, 0.5, shape)
    vn.obs_rms.var = rng.uniform(0.2, 3.0, shape)
    vn.save(str(path))
    return vn


def _sb3_action(model, vec_normalize, obs: np.ndarray) -> np.ndarray:
    """What SB3 does with one observation: normalise with the VecNormalize, then predict."""
    action, _ = model.predict(vec_normalize.normalize_obs(obs), deterministic=True)
    return np.asarray(action, dtype=np.float32)


def _load_trusted(*args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnsafeFileWarning)
        return load_policy(*args, trust=True, **kwargs)


# ---- the shipped policy and the safe format ------------------------------------------------------


def test_shipped_policy_is_the_safe_format_and_acts_as_the_sb3_model_did():
    assert "ppo-follow" in policy_names()
    folder = ROOT / "policies" / "ppo-follow"
    assert not list(folder.glob("*.zip")) and not list(folder.glob("*.pkl"))
    assert json.loads((folder / "policy.json").read_text())["format"] == "jitgym.policy/1"
    policy = load_policy("ppo-follow")
    reference = np.load(REFERENCE)  # the SB3 model.zip's actions, recorded at the conversion
    assert len(reference["observations"]) >= 300
    actions = np.stack([policy.predict(obs) for obs in reference["observations"]])
    np.testing.assert_array_equal(actions, reference["actions"])


@pytest.mark.parametrize("algo", ["ppo", "a2c", "sac", "td3", "tqc"])
def test_exported_policy_gives_the_sb3_models_actions(tmp_path, spaces_env, algo):
    from sb3_contrib import TQC
    from stable_baselines3 import A2C, PPO, SAC, TD3

    cls = {"ppo": PPO, "a2c": A2C, "sac": SAC, "td3": TD3, "tqc": TQC}[algo]
    model = _perturbed(cls("MlpPolicy", spaces_env, policy_kwargs={"net_arch": [32, 32]}))
    vn = _vecnormalize(spaces_env, tmp_path / "vn.pkl")
    folder = export_policy(model, tmp_path / "safe", vn, {"source": "test"})
    assert sorted(p.name for p in folder.iterdir()) == [
        "obs_norm.npz", "policy.json", "policy.pt", "spaces.npz",
    ]  # fmt: skip
    policy = SB3FollowPolicy.from_folder(folder)
    assert policy.meta["algo"] == algo and policy.meta["source"] == "test"
    obs = _observations(spaces_env.observation_space, 300)
    expected = np.stack([_sb3_action(model, vn, o) for o in obs])
    got = np.stack([policy.predict(o) for o in obs])
    np.testing.assert_array_equal(got, expected)


# ---- recurrent policies --------------------------------------------------------------------------


def _recurrent(spaces_env):
    from sb3_contrib import RecurrentPPO

    kwargs = {"lstm_hidden_size": 16, "net_arch": [16]}
    model = RecurrentPPO("MlpLstmPolicy", spaces_env, n_steps=8, batch_size=8, policy_kwargs=kwargs)
    return _perturbed(model)


def _chain(model, obs: np.ndarray) -> np.ndarray:
    """The model's actions over one episode, its LSTM state carried step to step."""
    state, actions = None, []
    for k, o in enumerate(obs):
        action, state = model.predict(
            o, state=state, episode_start=np.array([k == 0]), deterministic=True
        )
        actions.append(action)
    return np.stack(actions).astype(np.float32)


def test_recurrent_zip_carries_its_state_and_resets_it_per_episode(tmp_path, spaces_env):
    model = _recurrent(spaces_env)
    model.save(tmp_path / "model.zip")
    policy = _load_trusted(str(tmp_path / "model.zip"))
    assert policy.recurrent and policy.meta["algo"] == "recurrentppo"
    obs = np.repeat(_observations(spaces_env.observation_space, 1), 6, axis=0)
    expected = _chain(model, obs)
    # The same observation six times: the actions change only through the carried state.
    assert not np.allclose(expected[0], expected[-1])
    for _episode in range(2):
        policy.reset()
        got = np.stack([policy.predict(o) for o in obs])
        np.testing.assert_array_equal(got, expected)
    # The safe format keeps the recurrent policy as it is.
    exported = SB3FollowPolicy.from_folder(export_policy(model, tmp_path / "safe"))
    exported.reset()
    np.testing.assert_array_equal(np.stack([exported.predict(o) for o in obs]), expected)


def test_recurrent_zip_flies_a_benchmark_episode(tmp_path, spaces_env):
    model = _recurrent(spaces_env)
    model.save(tmp_path / "lstm.zip")
    with pytest.warns(UnsafeFileWarning, match="lstm.zip"):
        result = run_benchmark([str(tmp_path / "lstm.zip")], trust_files=True, **BENCH)
    assert [e.length for e in result.episodes] == [5]


# ---- plain SB3 files, run folders, module:callable: one benchmark episode each -------------------


def test_plain_sb3_zip_with_vecnormalize_flies_a_benchmark_episode(tmp_path, spaces_env):
    from stable_baselines3 import PPO

    model = _perturbed(PPO("MlpPolicy", spaces_env, n_steps=16, batch_size=16))
    model.save(tmp_path / "model.zip")
    vn = _vecnormalize(spaces_env, tmp_path / "vecnormalize.pkl")
    spec = str(tmp_path / "model.zip")
    with pytest.raises(UntrustedFileError, match="model.zip"):
        run_benchmark([spec], **BENCH)
    with pytest.warns(UnsafeFileWarning) as caught:
        policy = load_policy(spec, trust=True)
    named = " ".join(str(w.message) for w in caught)
    assert "model.zip" in named and "vecnormalize.pkl" in named
    obs = _observations(spaces_env.observation_space, 20)
    expected = np.stack([_sb3_action(model, vn, o) for o in obs])
    np.testing.assert_array_equal(np.stack([policy.predict(o) for o in obs]), expected)
    with pytest.warns(UnsafeFileWarning):
        result = run_benchmark([spec], trust_files=True, **BENCH)
    assert result.episodes[0].policy == spec and result.episodes[0].length == 5


def test_train_rl_run_folder_and_its_final_fly_a_benchmark_episode(train_rl, tmp_path, capsys):
    mod = train_rl
    run = tmp_path / "run"
    args = mod.Args(
        scenario="straight", total_timesteps=32, n_envs=1, vec_env="dummy", n_steps=32,
        batch_size=32, eval_freq=10_000_000, checkpoint_freq=10_000_000, out=str(run),
        progress_bar=False,
    )  # fmt: skip
    final, _ = mod.main(args)
    # final/ is written in the safe format: nothing in it unpickles.
    assert sorted(p.name for p in final.iterdir()) == [
        "obs_norm.npz", "policy.json", "policy.pt", "spaces.npz",
    ]  # fmt: skip
    for spec in (str(run), str(final)):
        code = main(
            ["benchmark", "follow", "--policies", spec, "--scenarios", "straight",
             "--episodes", "1", "--max-episode-steps", "5", "--workers", "1",
             "--out", str(tmp_path / f"bench-{Path(spec).name}"), "--no-progress",
             "--no-videos", "--json"]
        )  # fmt: skip
        assert code == 0
        out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert out["summary"][0]["policy"] == spec and out["summary"][0]["mean_length"] == 5


POLICY_MODULE = """
import numpy as np

made_with = []


def hover(obs):
    return np.zeros(4, dtype=np.float32)


class Drifter:
    def __init__(self, env):
        made_with.append(env)
        self.resets = 0

    def reset(self):
        self.resets += 1

    def predict(self, obs):
        return np.full(4, 0.2, dtype=np.float32), None  # SB3's (action, state) is accepted


class NoEnv:
    def predict(self, obs):
        return [0.0, 0.0, 0.1, 0.0]
"""


def test_module_callables_fly_a_benchmark_episode(tmp_path, monkeypatch, follow_env):
    (tmp_path / "my_follow_policies.py").write_text(POLICY_MODULE)
    monkeypatch.chdir(tmp_path)  # found as `python -m` would: the working directory
    monkeypatch.delitem(sys.modules, "my_follow_policies", raising=False)
    specs = ["my_follow_policies:hover", "my_follow_policies:Drifter", "my_follow_policies:NoEnv"]
    result = run_benchmark(specs, **BENCH)
    assert [e.policy for e in result.episodes] == specs
    assert all(e.length == 5 for e in result.episodes)
    policy = load_policy("my_follow_policies:Drifter", follow_env)
    module = sys.modules["my_follow_policies"]
    assert module.made_with[-1] is follow_env  # constructed with the env
    policy.reset()
    assert policy.target.resets == 1
    np.testing.assert_array_equal(policy.predict(np.zeros(3)), np.full(4, 0.2, np.float32))
    assert load_policy("my_follow_policies:NoEnv").predict(None).dtype == np.float32
    with pytest.raises(JitGymUserError, match="has no missing"):
        load_policy("my_follow_policies:missing")
    with pytest.raises(JitGymUserError, match="(?i)no module"):
        load_policy("no_such_module_here:policy")


# ---- names and paths -----------------------------------------------------------------------------


def test_a_folder_in_the_working_directory_does_not_shadow_a_shipped_name(
    tmp_path, monkeypatch, spaces_env
):
    from stable_baselines3 import PPO

    export_policy(_perturbed(PPO("MlpPolicy", spaces_env), seed=3), tmp_path / "ppo-follow")
    monkeypatch.chdir(tmp_path)
    reference = np.load(REFERENCE)
    obs = reference["observations"][:20]
    shipped = load_policy("ppo-follow")
    np.testing.assert_array_equal(
        np.stack([shipped.predict(o) for o in obs]), reference["actions"][:20]
    )
    local = load_policy("./ppo-follow")  # given as a path: the local folder
    assert not np.array_equal(np.stack([local.predict(o) for o in obs]), reference["actions"][:20])
    # A local folder under a name that is not shipped is not loaded by its bare name either.
    (tmp_path / "ppo-follow").rename(tmp_path / "mine")
    with pytest.raises(JitGymUserError, match=r"give it as a path: \./mine"):
        load_policy("mine")
    assert load_policy("./mine").name == "mine"


def test_unknown_policy_is_one_line_listing_what_is_accepted(tmp_path, capsys):
    code = main(
        ["benchmark", "follow", "--policies", "nobody", "--scenarios", "straight",
         "--episodes", "1", "--out", str(tmp_path / "b"), "--no-progress"]
    )  # fmt: skip
    err = [
        line
        for line in capsys.readouterr().err.splitlines()
        if line.strip() and not line.startswith("pybullet build time")
    ]
    assert code == 2 and len(err) == 1, err
    for accepted in ("'nobody'", "ppo-follow", "run folder", ".zip", "module:callable"):
        assert accepted in err[0], (accepted, err)
    with pytest.raises(ValueError, match="unknown policy"):
        load_policy("nobody")
    with pytest.raises(JitGymUserError, match="no such file"):
        load_policy(str(tmp_path / "nothing.zip"))
    (tmp_path / "stats.pkl").write_bytes(b"")
    with pytest.raises(JitGymUserError, match="not a policy"):
        load_policy(str(tmp_path / "stats.pkl"))
