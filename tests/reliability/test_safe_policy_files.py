"""Policy files execute no code unless trusted (issue 40, item 2).

A crafted SB3 ``model.zip`` (its ``data`` JSON carries a cloudpickled payload, as SB3's own
files carry the policy class) and a crafted ``VecNormalize`` ``.pkl`` would create a marker
folder when unpickled. Through every default path (``load_policy`` on the file, a policy folder
and a run folder holding it, ``benchmark follow``, ``train_rl.py --resume`` / ``--init-from``,
``export_checkpoint``) they are refused with a message naming the file, and the marker is never
made; the safe format's files are read without unpickling.
"""

from __future__ import annotations

import base64
import json
import os
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from jitgym.errors import JitGymUserError
from jitgym.policies import SB3FollowPolicy, UntrustedFileError, load_policy
from jitgym.rl import export_checkpoint

ROOT = Path(__file__).resolve().parents[2]


class _Payload:
    """Unpickling this makes the folder ``marker``: proof that code ran."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (os.mkdir, (self.marker,))


def crafted_pkl(path: Path, marker: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps(_Payload(marker)))
    return path


def crafted_zip(path: Path, marker: Path) -> Path:
    """An SB3-shaped model.zip whose serialized policy class is the payload."""
    blob = base64.b64encode(pickle.dumps(_Payload(marker))).decode()
    data = {
        "policy_class": {
            ":type:": "<class 'abc.ABCMeta'>",
            ":serialized:": blob,
            "__module__": "stable_baselines3.common.policies",
        },
        "clip_range": {":type:": "<class 'function'>", ":serialized:": blob},
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("data", json.dumps(data))
        archive.writestr("_stable_baselines3_version", "2.9.2")
    return path


@pytest.fixture
def marker(tmp_path) -> Path:
    return tmp_path / "PWNED"


def test_the_crafted_files_do_run_code_when_unpickled(tmp_path):
    """The payloads are live: SB3's loader and pickle run them (so the refusals below count)."""
    from stable_baselines3.common.save_util import load_from_zip_file

    pickle.loads(crafted_pkl(tmp_path / "a.pkl", tmp_path / "m1").read_bytes())
    assert (tmp_path / "m1").is_dir()
    try:
        load_from_zip_file(crafted_zip(tmp_path / "a.zip", tmp_path / "m2"), device="cpu")
    except Exception:  # the payload is not a policy class; what matters is that it ran
        pass
    assert (tmp_path / "m2").is_dir()


def test_load_policy_refuses_a_crafted_zip_alone_in_a_folder_and_in_a_run(tmp_path, marker):
    model_zip = crafted_zip(tmp_path / "model.zip", marker)
    crafted_pkl(tmp_path / "vecnormalize.pkl", marker)
    with pytest.raises(UntrustedFileError, match=f"{model_zip}.*trust"):
        load_policy(str(model_zip))
    # A policy folder of the earlier layout (policy.json beside a model.zip).
    legacy = tmp_path / "legacy"
    crafted_zip(legacy / "model.zip", marker)
    (legacy / "policy.json").write_text(json.dumps({"algo": "ppo"}))
    with pytest.raises(UntrustedFileError, match="legacy/model.zip"):
        load_policy(str(legacy))
    # A train_rl.py run folder without final/: its newest checkpoint.
    run = tmp_path / "run"
    crafted_zip(run / "checkpoints" / "rl_model_64_steps.zip", marker)
    crafted_pkl(run / "checkpoints" / "rl_model_vecnormalize_64_steps.pkl", marker)
    with pytest.raises(UntrustedFileError, match="rl_model_64_steps.zip"):
        load_policy(str(run))
    with pytest.raises(UntrustedFileError):
        export_checkpoint(
            run / "checkpoints" / "rl_model_64_steps.zip",
            run / "checkpoints" / "rl_model_vecnormalize_64_steps.pkl",
            tmp_path / "exported",
        )
    assert not marker.exists()


def test_benchmark_follow_refuses_a_crafted_zip_in_one_line(tmp_path, marker, cli):
    model_zip = crafted_zip(tmp_path / "evil" / "model.zip", marker)
    crafted_pkl(tmp_path / "evil" / "vecnormalize.pkl", marker)
    code, err = cli(["benchmark", "follow", "--policies", str(model_zip), "--scenarios",
                     "straight", "--episodes", "1", "--max-episode-steps", "3", "--workers", "1",
                     "--out", str(tmp_path / "b"), "--no-progress", "--no-videos"])  # fmt: skip
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith("jitgym benchmark follow: error: ") and str(model_zip) in err[0]
    assert "--trust-files" in err[0]
    assert not marker.exists()


def test_train_rl_resume_and_init_from_refuse_crafted_checkpoints(train_rl, tmp_path, marker):
    mod = train_rl
    run = tmp_path / "run"
    crafted_zip(run / "checkpoints" / "rl_model_64_steps.zip", marker)
    crafted_pkl(run / "checkpoints" / "rl_model_vecnormalize_64_steps.pkl", marker)
    base = dict(scenario="straight", total_timesteps=64, n_envs=1, vec_env="dummy", n_steps=64,
                batch_size=32, progress_bar=False)  # fmt: skip
    with pytest.raises(UntrustedFileError, match=r"rl_model_64_steps\.zip.*--trust-files"):
        mod.main(mod.Args(out=str(run), resume=True, **base))
    with pytest.raises(UntrustedFileError, match="--init-from"):
        mod.main(
            mod.Args(
                out=str(tmp_path / "next"),
                init_from=str(run / "checkpoints" / "rl_model_64_steps.zip"),
                **base,
            )
        )
    assert not marker.exists()


def test_train_rl_command_line_refusal_is_one_line_with_status_2(tmp_path, marker, train_rl_cli):
    run = tmp_path / "run"
    crafted_zip(run / "checkpoints" / "rl_model_64_steps.zip", marker)
    crafted_pkl(run / "checkpoints" / "rl_model_vecnormalize_64_steps.pkl", marker)
    done, err = train_rl_cli(
        "--resume", "--out", str(run), "--vec-env", "dummy", "--n-envs", "1", "--no-progress-bar"
    )
    assert done.returncode == 2 and len(err) == 1, done.stderr
    assert err[0].startswith("train_rl.py: error: ") and "--trust-files" in err[0]
    assert not marker.exists()


def _safe_folder(tmp_path: Path) -> Path:
    """A genuine safe-format folder (a tiny PPO over a 3-value observation)."""
    import gymnasium as gym
    from stable_baselines3 import PPO

    from jitgym.policies import export_policy

    class Env(gym.Env):
        observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)

    return export_policy(PPO("MlpPolicy", Env(), n_steps=8, batch_size=8), tmp_path / "safe")


def test_the_safe_format_never_unpickles(tmp_path, marker):
    folder = _safe_folder(tmp_path)
    assert SB3FollowPolicy.from_folder(folder).predict(np.zeros(3)).shape == (4,)
    # Weights replaced by a pickle payload: torch's weights-only reader refuses it.
    weights = folder / "policy.pt"
    genuine = weights.read_bytes()
    torch.save(_Payload(marker), weights)
    with pytest.raises(JitGymUserError, match="weights-only"):
        load_policy(str(folder))
    weights.write_bytes(genuine)
    # Statistics holding a pickled object array: numpy's reader refuses it.
    np.savez(folder / "obs_norm.npz", mean=np.array([_Payload(marker)], dtype=object),
             var=np.ones(3), clip=10.0, epsilon=1e-8)  # fmt: skip
    with pytest.raises(ValueError, match="allow_pickle"):
        load_policy(str(folder))
    (folder / "obs_norm.npz").unlink()
    # A policy.json naming a class outside torch / SB3.
    meta = json.loads((folder / "policy.json").read_text())
    meta["architecture"]["policy_class"] = "subprocess.Popen"
    (folder / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(JitGymUserError, match="not one of torch's or SB3's"):
        load_policy(str(folder))
    meta["architecture"]["policy_class"] = "stable_baselines3.common.policies.ActorCriticPolicy"
    meta["architecture"]["kwargs"]["activation_fn"] = {"class": "torch.nn.init.xavier_uniform_"}
    (folder / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(JitGymUserError, match="not a module or policy class"):
        load_policy(str(folder))
    assert not marker.exists()
