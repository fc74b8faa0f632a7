"""``train_rl.py --resume``: the same run only, from its newest checkpoint whose files all load,
with its logs cut back to that checkpoint, its replay buffer and the envs' scene generators
restored; a killed run resumes to the full step count (fault injection).

Tiny budgets throughout: PPO (SAC once) on the straight scenario with oracle perception, one
env in a ``DummyVecEnv``, episodes of 16 steps.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from jitgym.outputs import OutputFolderError
from jitgym.policies import UnsafeFileWarning, load_policy
from jitgym.rl import (
    CheckpointWarning,
    count_monitor_rows,
    generator_from_state,
    generator_state,
    monitor_rows_within,
    read_training_state,
    training_state,
    truncate_monitor,
)

from .conftest import child_env

ROOT = Path(__file__).resolve().parents[2]
EPISODE = '{"max_episode_steps": 16}'


def _args(mod, out, **kw):
    base = dict(
        algo="ppo", scenario="straight", perception="oracle", total_timesteps=64, n_envs=1,
        vec_env="dummy", n_steps=64, batch_size=32, eval_freq=10_000_000, checkpoint_freq=64,
        env_kwargs=EPISODE, out=str(out), progress_bar=False,
    )  # fmt: skip
    base.update(kw)
    return mod.Args(**base)


def _rows(path: Path) -> list[str]:
    """A monitor CSV's episode rows (after the ``#`` line and the column line)."""
    lines = path.read_text().splitlines()
    assert lines[0].startswith("#") and lines[1].startswith("r,l,t"), lines[:2]
    assert not any(line.startswith(("#", "r,")) for line in lines[2:])
    return lines[2:]


@pytest.fixture(scope="module")
def finished_run(train_rl, tmp_path_factory):
    """A 128-step run: checkpoints at 64 and 128, an evaluation at each."""
    run = tmp_path_factory.mktemp("finished") / "run"
    train_rl.main(_args(train_rl, run, total_timesteps=128, eval_freq=64, eval_episodes=1))
    return run


def _copy(run: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(run, tmp_path / "run"))


def test_a_new_run_into_another_runs_out_is_refused_unless_overwrite(
    train_rl, finished_run, tmp_path
):
    run = _copy(finished_run, tmp_path)
    with pytest.raises(OutputFolderError, match=r"is not empty.*--overwrite.*--resume"):
        train_rl.main(_args(train_rl, run, seed=3))
    assert (run / "checkpoints" / "rl_model_128_steps.zip").exists()  # left as it was
    train_rl.main(_args(train_rl, run, seed=3, overwrite=True))
    # Cleared first: nothing of the old run is left beside the new one.
    names = {p.name for p in (run / "checkpoints").iterdir()}
    assert names == {"rl_model_64_steps.zip", "rl_model_vecnormalize_64_steps.pkl",
                     "rl_model_state_64_steps.json"}  # fmt: skip
    assert json.loads((run / "args.json").read_text())["seed"] == 3
    assert not (run / "eval" / "evaluations.npz").exists()
    with pytest.raises(OutputFolderError, match="exclude each other"):
        train_rl.main(_args(train_rl, run, resume=True, overwrite=True))


def test_resume_refuses_another_configuration_naming_each_difference(
    train_rl, finished_run, tmp_path
):
    run = _copy(finished_run, tmp_path)
    recorded = (run / "args.json").read_bytes()
    changed = dict(seed=1, scenario="turning", learning_rate=1e-3, n_envs=2, vec_env="subproc")
    with pytest.raises(ValueError, match="another configuration") as refused:
        train_rl.main(_args(train_rl, run, resume=True, trust_files=True, **changed))
    message = str(refused.value)
    for named in ("seed: recorded 0, given 1", "vec_env: recorded 'dummy', given 'subproc'",
                  "env_kwargs.scenario: recorded 'straight', given 'turning'",
                  "algo_kwargs.learning_rate: recorded 0.0003, given 0.001",
                  "n_envs: recorded 1, given 2"):  # fmt: skip
        assert named in message, message
    for unchanged in ("total_timesteps", "algo:", "frame_stack"):
        assert unchanged not in message, message
    assert (run / "args.json").read_bytes() == recorded  # refused before anything is written
    # A folder that records no configuration is not resumed either.
    (run / "args.json").unlink()
    with pytest.raises(OutputFolderError, match="holds no args.json"):
        train_rl.main(_args(train_rl, run, resume=True, trust_files=True))


def test_a_corrupt_newest_checkpoint_is_skipped_naming_it_and_the_one_used(
    train_rl, finished_run, tmp_path
):
    run = _copy(finished_run, tmp_path)
    ckpt = run / "checkpoints"
    newest = ckpt / "rl_model_128_steps.zip"
    newest.write_bytes(newest.read_bytes()[: newest.stat().st_size // 2])  # truncated
    leftover = ckpt / ".rl_model_192_steps.zip.partial-99999.zip"  # a killed write's
    leftover.write_bytes(b"PK")
    kept = json.loads((ckpt / "rl_model_state_64_steps.json").read_text())["monitor_rows"]
    before = _rows(run / "monitor" / "0.monitor.csv")
    assert len(before) > kept["0.monitor.csv"]  # episodes after step 64 to cut
    with pytest.warns(CheckpointWarning, match=r"rl_model_128_steps\.zip.*rl_model_64_steps\.zip"):
        _, model = train_rl.main(
            _args(train_rl, run, total_timesteps=192, eval_freq=64, eval_episodes=1,
                  resume=True, trust_files=True)
        )  # fmt: skip
    assert model.num_timesteps == 192
    assert not leftover.exists()
    # The evaluations and episodes after step 64 were the stopped run's: gone, not doubled.
    assert list(np.load(run / "eval" / "evaluations.npz")["timesteps"]) == [64, 128, 192]
    after = _rows(run / "monitor" / "0.monitor.csv")
    assert after[: kept["0.monitor.csv"]] == before[: kept["0.monitor.csv"]]
    assert sum(int(row.split(",")[1]) for row in after) <= 192
    state = read_training_state(ckpt / "rl_model_state_192_steps.json")
    assert state.monitor_rows == {"0.monitor.csv": len(after)}


def test_a_checkpoint_without_its_state_file_resumes_cut_by_episode_lengths(
    train_rl, finished_run, tmp_path
):
    """An older train_rl.py's checkpoint (no state file), the run stopped after step 64."""
    run = _copy(finished_run, tmp_path)
    ckpt = run / "checkpoints"
    for path in {*ckpt.glob("rl_model_state_*"), *ckpt.glob("rl_model_*128_steps.*")}:
        path.unlink()
    monitor = run / "monitor" / "0.monitor.csv"
    ends = np.cumsum([int(row.split(",")[1]) for row in _rows(monitor)])
    assert ends[-1] > 64
    with pytest.warns(CheckpointWarning, match="rl_model_64_steps.zip has no state file"):
        _, model = train_rl.main(
            _args(train_rl, run, total_timesteps=64, resume=True, trust_files=True)
        )
    assert model.num_timesteps == 64  # the checkpoint's, nothing more to train
    assert len(_rows(monitor)) == int(np.sum(ends <= 64))


def _event_steps(tb: Path) -> list[int]:
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    files = sorted(tb.glob("**/events.out.tfevents.*"))
    assert files, f"no event files under {tb}"
    return [event.step for path in files for event in EventFileLoader(str(path)).Load()]


def test_tensorboard_events_and_a_later_best_model_are_cut_back_to_the_checkpoint(
    train_rl, finished_run, tmp_path
):
    """Resuming from step 64 keeps TensorBoard's events up to 64 only (the stopped run's
    later ones would be doubled by the resumed run's) and drops a best_sb3 model saved past
    64; a torn last record (a killed writer) ends the file without an error."""
    run = _copy(finished_run, tmp_path)
    ckpt = run / "checkpoints"
    assert max(_event_steps(run / "tb")) > 64
    best = run / "best_sb3" / "best_model.zip"
    shutil.copy(ckpt / "rl_model_128_steps.zip", best)  # the best evaluation came after 64
    for path in ckpt.glob("rl_model_*128_steps.*"):
        path.unlink()
    events = sorted((run / "tb").glob("**/events.out.tfevents.*"))[0]
    with open(events, "ab") as handle:
        handle.write(b"\x10\x00\x00\x00")  # a torn record header
    _, model = train_rl.main(
        _args(train_rl, run, total_timesteps=64, resume=True, trust_files=True)
    )
    assert model.num_timesteps == 64
    steps = _event_steps(run / "tb")
    assert steps and max(steps) <= 64 and 64 in steps
    assert not best.exists()


def test_an_off_policy_run_resumes_with_its_replay_buffer(train_rl, tmp_path):
    run = tmp_path / "sac"
    kw = dict(algo="sac", batch_size=32, n_steps=None, algo_kwargs='{"buffer_size": 1000}')
    train_rl.main(_args(train_rl, run, total_timesteps=192, **kw))
    ckpt = run / "checkpoints"
    buffers = sorted(p.name for p in ckpt.glob("rl_model_replay_buffer_*"))
    # Kept with the newest two checkpoints only (a buffer can be its whole capacity).
    assert buffers == [
        "rl_model_replay_buffer_128_steps.npz",
        "rl_model_replay_buffer_192_steps.npz",
    ]
    with np.load(ckpt / buffers[1], allow_pickle=False) as saved:  # the filled rows, no pickle
        observations = saved["observations"]
    assert observations.shape[0] == 192
    _, model = train_rl.main(
        _args(train_rl, run, total_timesteps=256, resume=True, trust_files=True, **kw)
    )
    assert model.num_timesteps == 256
    assert model.replay_buffer.size() == 256  # 192 loaded, 64 added (an empty one: 64)
    np.testing.assert_array_equal(model.replay_buffer.observations[:192], observations)


def test_the_envs_continue_with_fresh_scenes_after_a_resume(train_rl, tmp_path, monkeypatch):
    """The resumed run's training and evaluation episodes start in the scenes the stopped run's
    envs would have drawn next (an uninterrupted run's), not in their first ones again."""
    from jitgym.envs.follow_env import FollowEnv

    seen: list[tuple[int, int]] = []
    reset = FollowEnv.reset

    def recording_reset(self, *, seed=None, options=None):
        obs, info = reset(self, seed=seed, options=options)
        seen.append((id(self), info["scenario_seed"]))
        return obs, info

    monkeypatch.setattr(FollowEnv, "reset", recording_reset)

    def scenes(args) -> tuple[list[int], list[int]]:
        """The scenario seeds of the training env's and the evaluation env's resets after
        the one make_env_fn makes (the training env is made first)."""
        seen.clear()
        train_rl.main(args)
        ids = list(dict.fromkeys(env for env, _ in seen))
        return tuple([s for env, s in seen if env == ids[i]][1:] for i in (0, 1))

    kw = dict(eval_freq=64, eval_episodes=1)
    whole, whole_eval = scenes(_args(train_rl, tmp_path / "whole", total_timesteps=192, **kw))
    run = tmp_path / "stopped"
    first, first_eval = scenes(_args(train_rl, run, total_timesteps=64, **kw))
    k, j = len(first), len(first_eval)
    assert (first, first_eval) == (whole[:k], whole_eval[:j])  # the same run up to there
    with pytest.warns(UnsafeFileWarning):
        resumed, resumed_eval = scenes(
            _args(train_rl, run, total_timesteps=192, resume=True, trust_files=True, **kw)
        )
    n = min(len(resumed), len(whole) - k)
    assert n >= 2 and resumed[:n] == whole[k : k + n], (whole, first, resumed)
    assert resumed[0] != whole[0]
    # Evaluations (one episode at 128 and at 192) fly the held-out scenes that came next.
    assert resumed_eval == whole_eval[j:] and len(resumed_eval) == 4, (whole_eval, resumed_eval)


class _VecEnv:
    """What training_state / restore_training_state use of an SB3 VecEnv."""

    num_envs = 1

    def __init__(self):
        self.np_random = np.random.default_rng(5)

    def get_attr(self, name):
        return [getattr(self, name)]

    def set_attr(self, name, value, indices=None):
        setattr(self, name, value)


class _Model:
    """What training_state / restore_training_state use of an SB3 model."""

    num_timesteps = 64

    def __init__(self):
        self.action_space = gym.spaces.Box(-1, 1, (2,), seed=3)
        self.env = _VecEnv()

    def get_env(self):
        return self.env


def test_the_generators_round_trip_through_the_json_state_file(tmp_path):
    import random

    import torch

    from jitgym.rl import restore_training_state

    def draws(model):
        return (random.random(), np.random.rand(), torch.rand(1).item(),  # noqa: NPY002
                model.action_space.sample().tolist(), model.env.np_random.random())  # fmt: skip

    model = _Model()
    model.env.np_random.random(3)
    path = tmp_path / "rl_model_state_64_steps.json"
    path.write_text(json.dumps(training_state(model)))
    expected = draws(model)
    random.seed(9), np.random.seed(9), torch.manual_seed(9)  # noqa: NPY002
    model.action_space.seed(9)
    model.env.np_random = np.random.default_rng(9)
    restore_training_state(read_training_state(path), model)
    assert draws(model) == expected
    copy = generator_from_state(json.loads(json.dumps(generator_state(model.env.np_random))))
    assert copy.random() == model.env.np_random.random()
    with pytest.raises(ValueError, match="bit-generator"):
        generator_from_state({"bit_generator": "seed"})
    path.write_text('{"format": 1}')
    with pytest.raises(ValueError, match=f"{path} is not a checkpoint state file"):
        read_training_state(path)


def test_monitor_csvs_are_cut_back_by_rows_and_by_episode_lengths(tmp_path):
    path = tmp_path / "0.monitor.csv"
    rows = [f"1.0,{n},0.{i},True" for i, n in enumerate((16, 16, 10, 16))]
    text = '#{"t_start": 5.0, "env_id": "x"}\nr,l,t,success\n' + "\n".join(rows) + "\n1.0,1"
    path.write_text(text)  # the last line cut short by a kill
    assert count_monitor_rows(path) == 4
    assert monitor_rows_within(path, 42) == 3 and monitor_rows_within(path, 41) == 2
    assert truncate_monitor(path, 2) == 2
    assert path.read_text().splitlines()[2:] == rows[:2]
    assert truncate_monitor(path, 9) == 0 and count_monitor_rows(path) == 2


@pytest.mark.parametrize("kill_seed", [1, 2])
def test_a_killed_run_resumes_to_the_full_count_without_replayed_episodes(
    train_rl, tmp_path, kill_seed
):
    """SIGKILL after a random number of checkpoint files (3 a checkpoint) and a random delay,
    then ``--resume``: the total step count, a final policy that loads, each episode logged
    once, and a changed seed refused."""
    total = 576  # checkpoints every 64 steps
    run = tmp_path / "run"
    ckpt, monitor = run / "checkpoints", run / "monitor" / "0.monitor.csv"
    argv = [sys.executable, str(ROOT / "train_rl.py"), "--out", str(run), "--algo", "ppo",
            "--scenario", "straight", "--perception", "oracle", "--vec-env", "dummy",
            "--n-envs", "1", "--n-steps", "64", "--batch-size", "32", "--total-timesteps",
            str(total), "--checkpoint-freq", "64", "--eval-freq", "10000000", "--env-kwargs",
            EPISODE, "--no-progress-bar"]  # fmt: skip
    rng = np.random.default_rng(kill_seed)
    files_at_kill, delay_s = int(rng.integers(3, 19)), float(rng.uniform(0.0, 0.5))
    log = (tmp_path / "killed.log").open("w")
    proc = subprocess.Popen(argv, env=child_env(), stdout=log, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 50
    while proc.poll() is None and time.monotonic() < deadline:
        if (
            ckpt.is_dir()
            and sum(not p.name.startswith(".") for p in ckpt.iterdir()) >= files_at_kill
        ):
            break
        time.sleep(0.005)
    time.sleep(delay_s)
    os.kill(proc.pid, signal.SIGKILL)
    killed_at = time.time()
    assert proc.wait() == -signal.SIGKILL, (tmp_path / "killed.log").read_text()
    killed_rows = _rows(monitor)
    newest = max(int(p.stem.split("_")[3]) for p in ckpt.glob("rl_model_state_*_steps.json"))
    kept = json.loads((ckpt / f"rl_model_state_{newest}_steps.json").read_text())
    kept = kept["monitor_rows"]["0.monitor.csv"]

    done = subprocess.run(argv + ["--resume", "--trust-files"], env=child_env(),
                          capture_output=True, text=True, timeout=50)  # fmt: skip
    assert done.returncode == 0, done.stderr
    summary = json.loads((run / "summary.json").read_text())
    assert summary["timesteps"] == total and summary["trained_timesteps"] == total - newest
    env = gym.make("jitgym/Follow-v1", scenario="straight", perception="oracle")
    obs, _ = env.reset(seed=0)
    assert load_policy(str(run / "final"), env).predict(obs).shape == (4,)
    env.close()
    # Each episode once: the rows up to the checkpoint are the stopped run's, every later one
    # was written by the resumed run (the stopped run's later episodes are gone).
    rows = _rows(monitor)
    t_start = json.loads(monitor.read_text().splitlines()[0][1:])["t_start"]
    assert rows[:kept] == killed_rows[:kept]
    assert all(t_start + float(row.split(",")[2]) > killed_at for row in rows[kept:])
    assert sum(int(row.split(",")[1]) for row in rows) <= total
    assert not [p.name for p in ckpt.iterdir() if p.name.startswith(".")]
    with pytest.raises(ValueError, match="seed: recorded 0, given 1"):
        train_rl.main(
            _args(train_rl, run, total_timesteps=total, resume=True, trust_files=True, seed=1)
        )
