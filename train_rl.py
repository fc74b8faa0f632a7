"""Train a follow policy on jitgym/Follow-v1 (by default) with stable-baselines3.

    python train_rl.py --algo ppo --scenario straight,turning,occlusion,cluttered \
        --total-timesteps 300000 --out runs/rl/ppo-oracle

Writes to ``--out``: ``final/`` (the safe policy format: policy.json, policy.pt, spaces.npz,
obs_norm.npz, nothing unpickled when loaded; load it, or the run folder, with
``jitgym.policies.load_policy("<folder>", env)``), ``checkpoints/`` (every ``checkpoint_freq``
steps and at the end, each file written whole or not at all: the model .zip and VecNormalize
.pkl, SB3 files that unpickle, so ``--resume`` and ``--init-from`` load them only with
``--trust-files``; sac / td3 / tqc's replay buffer as .npz; a JSON state file with the RNG and
env generators and the monitor row counts), ``best_sb3/`` (SB3's best-evaluation
model.zip; pair it with a checkpoint's VecNormalize), ``monitor/`` (episode CSVs), ``tb/``
(TensorBoard) and ``eval/evaluations.npz`` (the evaluation curve) and ``training_curves.png``
(evaluation and training returns and the training success rate against env steps).

``args.json`` holds the flags, ``settings.json`` what the run trains with once they are merged
with ``--hyperparams`` and the defaults, ``summary.json`` the steps trained, the wall time and
the env steps/s (also in ``final/policy.json`` and, while training, in the progress bar).

An ``--out`` with content is refused unless ``--overwrite`` (cleared first) or ``--resume``:
the run its ``args.json`` / ``settings.json`` record continues from its newest checkpoint whose
files all load, if it is this configuration (a difference is refused, naming it); its monitor
CSVs and evaluations are cut back to that checkpoint and the envs continue with the scenes
they would have drawn next (docs/reliability.md says what is and is not as in an
uninterrupted run).

Algorithms: ``ppo``, ``a2c``, ``sac``, ``td3`` (stable-baselines3), ``recurrentppo`` (its
``MlpLstmPolicy``) and ``tqc`` (sb3-contrib). Hyperparameters come, highest first, from the
flags given (``--n-steps``, ``--algo-kwargs '{"ent_coef": 0.01}'``, ...), the
``--hyperparams`` YAML file (rl-baselines3-zoo's keys) and the defaults (docs/rl.md).

Perception during training is a choice: ``oracle`` (no rendering, ≈ 150–200 env steps/s here)
or a frozen tracker (``jittrack``: renders and runs the network every step, far slower but what
the policy will meet). A policy trained with the oracle should be evaluated with the tracker in
the loop too (``jitgym benchmark follow --perception jittrack``).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from jitgym.envs.registration import LATEST_ID

ALGOS = ("ppo", "a2c", "sac", "td3", "recurrentppo", "tqc")
"""The algorithms ``--algo`` accepts (every SB3 / sb3-contrib one that fits a Box action)."""
ON_POLICY = ("ppo", "a2c", "recurrentppo")
TRACKERS = ("jittrack", "motr-baseline")
"""Perception backends that run a network in each env process (one torch thread each)."""

DEFAULTS: dict[str, Any] = {
    "total_timesteps": 300_000,
    "n_envs": 2,
    "frame_stack": 1,
    "learning_rate": 3e-4,
    "gamma": 0.98,
    "batch_size": 256,
    "policy_kwargs": {"net_arch": [128, 128]},
}
"""What applies when neither a flag nor ``--hyperparams`` sets a value, for the algorithms
that take it (and :data:`ON_POLICY_N_STEPS`; everything else is SB3's default)."""
ON_POLICY_N_STEPS = 1024
"""``n_steps`` of ``ppo``, ``a2c`` and ``recurrentppo`` (for sac / td3 / tqc it is the n-step
return, left at SB3's 1)."""
NORMALIZE = {"norm_obs": True, "norm_reward": True, "clip_obs": 10.0}
"""``VecNormalize``'s arguments unless the YAML's ``normalize`` says otherwise."""
RUN_KEYS = ("n_timesteps", "n_envs", "policy", "normalize", "frame_stack", "env_kwargs",
            "noise_type", "noise_std")  # fmt: skip
"""Keys of a ``--hyperparams`` file that are not the algorithm's constructor arguments."""
NORMALIZE_KEYS = ("norm_obs", "norm_reward", "clip_obs", "clip_reward", "gamma", "epsilon")
FLAG_OWNED_ENV_KWARGS = ("scenario", "perception", "perception_kwargs")
VEC_ENVS = ("subproc", "dummy", "batched")
RUN_IDENTITY = ("algo", "env_id", "seed", "vec_env", "init_from")
"""The flags that make another run beside the settings (:class:`Settings` holds the rest of
them merged: scenario, perception and its kwargs, env kwargs, hyperparameters, n_envs,
frame_stack); ``--resume`` refuses a folder whose recorded values differ."""


@dataclass(frozen=True)
class Args:
    algo: str = "ppo"
    """ppo, a2c, sac, td3 (stable-baselines3), recurrentppo or tqc (sb3-contrib)"""
    env_id: str = LATEST_ID
    """Gymnasium id of the env (the jitgym: prefix is added for subprocess workers; the
    batched env takes the id's registered arguments)"""
    scenario: str = "straight,turning,occlusion,cluttered"
    """scenario, or a comma-separated mix drawn per episode (the curriculum's mix)"""
    perception: str = "oracle"
    """perception backend during training: oracle (fast), an image-free perception-error model
    (jittrack-pem, motr-baseline-pem, pem) or jittrack / motr-baseline (slow)"""
    perception_kwargs: str = ""
    """JSON object of perception options, e.g. '{"miss_rate": 0.3, "id_swap_prob": 0.2}' (a
    noisier oracle, closer to a trained tracker's failures); empty: the backend's defaults"""
    env_kwargs: str = ""
    """JSON object of more env arguments (FollowConfig's fields, e.g. '{"follow_distance_m":
    6.0}'), over the YAML's env_kwargs; scenario and perception have their own flags"""
    algo_kwargs: str = ""
    """JSON object of the algorithm's constructor arguments, e.g. '{"ent_coef": 0.01,
    "policy_kwargs": {"net_arch": [256, 256]}}', over the YAML's"""
    hyperparams: str = ""
    """rl-baselines3-zoo style YAML file: n_timesteps, n_envs, policy, normalize, frame_stack,
    env_kwargs, noise_type, noise_std and the algorithm's arguments (learning_rate, n_steps,
    batch_size, gamma, ent_coef, policy_kwargs, ...); flags given override it"""
    total_timesteps: int | None = None
    """environment steps to train for, summed over all envs (default 300000)"""
    n_envs: int | None = None
    """parallel envs, SubprocVecEnv when > 1 (default 2)"""
    frame_stack: int | None = None
    """observations stacked by SB3's VecFrameStack; the saved policy stacks them itself
    (default 1: none)"""
    vec_env: str = "subproc"
    """subproc, dummy (one process; what the tests use) or batched (the native batched env,
    N envs stepped as one batch in this process; a tracker backend steps each env's own
    tracker)"""
    seed: int = 0
    """seed of the envs, the networks and SB3"""
    eval_freq: int = 20_000
    """evaluate every this many steps (summed over envs)"""
    eval_episodes: int = 6
    """episodes per evaluation, on held-out seeds (10,000 and up)"""
    checkpoint_freq: int = 50_000
    """save a checkpoint (model, VecNormalize, replay buffer for sac / td3 / tqc, the RNG and
    env state) at the first rollout start at or past every multiple of this many steps, and at
    the end"""
    n_steps: int | None = None
    """ppo, a2c, recurrentppo: steps per env per rollout (default 1024); sac, td3, tqc: n-step
    returns (SB3's default 1)"""
    batch_size: int | None = None
    """minibatch size (default 256; a2c has none)"""
    learning_rate: float | None = None
    """optimiser learning rate (default 3e-4)"""
    gamma: float | None = None
    """discount factor (default 0.98)"""
    out: str = "runs/rl/ppo-oracle"
    """output folder"""
    resume: bool = False
    """continue the run in OUT from its newest checkpoint whose files all load (refused when
    OUT's args.json / settings.json record another configuration: seed, algo, env, scenario,
    perception, kwargs, hyperparameters, n_envs, frame_stack, vec_env)"""
    overwrite: bool = False
    """clear OUT first (without it, or --resume, an OUT with content is refused)"""
    init_from: str = ""
    """start from another run's checkpoint (rl_model_<N>_steps.zip, its VecNormalize .pkl
    beside it) or from a saved policy folder (policy.json in the safe format, e.g.
    policies/ppo-follow: its weights and observation statistics, nothing unpickled) and
    continue its step count: the next stage of a curriculum (ignored when --resume finds a
    checkpoint in OUT)"""
    trust_files: bool = False
    """let --resume / --init-from load SB3 checkpoints (.zip and VecNormalize .pkl unpickle,
    which runs any code a crafted file holds): for files you trust only"""
    progress_bar: bool = True
    """show SB3's progress bar (with env steps/s)"""
    threads: int = 1
    """torch threads in the learner process"""


@dataclass(frozen=True)
class Settings:
    """What a run trains with: the flags, ``--hyperparams`` and the defaults merged. JSON
    data throughout (schedules as the zoo's ``"lin_<x>"``, torch classes by name)."""

    total_timesteps: int
    n_envs: int
    frame_stack: int
    policy: str
    normalize: dict | None
    """``VecNormalize``'s arguments; None: no ``VecNormalize``"""
    env_kwargs: dict
    algo_kwargs: dict
    noise: dict | None
    """``{"noise_type": ..., "noise_std": ...}`` (the zoo's action noise) or None"""


def main(args: Args):
    """Train; returns (folder of the saved final policy, the SB3 model).

    Raises:
        ValueError: a bad flag or hyperparameter; an ``--out`` that holds content without
            ``--overwrite`` / ``--resume``, or (``--resume``) another configuration's run, or
            no checkpoint that loads (``JitGymUserError`` subclasses: one line on the command
            line); SB3 files without ``--trust-files`` (``UntrustedFileError``).
    """
    from jitgym.outputs import OutputFolder

    settings = resolve_settings(args)  # every check before anything is written
    if args.vec_env not in VEC_ENVS:
        raise ValueError(f"--vec-env must be one of {', '.join(VEC_ENVS)}, got {args.vec_env!r}")
    for flag in ("eval_freq", "eval_episodes", "checkpoint_freq", "threads"):
        _positive_int("--" + flag.replace("_", "-"), getattr(args, flag))
    init_from = None
    if args.init_from and Path(args.init_from).is_dir():
        init_from = _policy_folder(Path(args.init_from), args, settings)
    elif args.init_from:
        init_from = _checkpoint_pair(Path(args.init_from), settings.normalize is not None)
    # One writer per folder; a folder with content is refused unless --overwrite (cleared
    # first) or --resume (checked to be this run's below).
    folder = OutputFolder(args.out, overwrite=args.overwrite, resume=args.resume)
    with folder as out:
        return _train(args, settings, out, folder.resumed, init_from)


def _train(args: Args, settings: Settings, out: Path, resumed: bool, init_from):
    """``main`` once the flags are checked and ``out`` is this run's (``resumed``: it holds an
    earlier part of it)."""
    import numpy as np
    import torch
    from stable_baselines3.common.callbacks import EvalCallback
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import (
        DummyVecEnv,
        SubprocVecEnv,
        VecFrameStack,
        VecMonitor,
        VecNormalize,
    )

    from jitgym.outputs import is_partial, write_text_atomic
    from jitgym.policies.sb3 import algorithm_classes
    from jitgym.policies.trust import require_trust
    from jitgym.rl import (
        AtomicCheckpointCallback,
        ThroughputProgressBar,
        batched_monitor,
        checkpoint_files,
        list_checkpoints,
        load_checkpoint,
        load_newest_checkpoint,
        make_env_fn,
        plot_training_curves,
        restore_training_state,
        save_policy,
    )

    algo_cls = algorithm_classes()[args.algo]
    n_envs = settings.n_envs
    normalized = settings.normalize is not None
    off_policy = args.algo not in ON_POLICY
    ckpt_dir, monitor_dir = out / "checkpoints", out / "monitor"

    # ---- resuming: this run's folder, its newest checkpoint whose files all load ------------
    candidates = list_checkpoints(ckpt_dir) if resumed else []
    flag = "--trust-files (train_rl.py --resume)"
    if candidates and not args.trust_files:  # SB3 files unpickle: refused before any is read
        newest = candidates[0]
        pickles = (newest.model, newest.vecnormalize)
        require_trust(next((p for p in pickles if p.is_file()), newest.model), False, flag)
    if resumed:
        _check_same_run(out, args, settings)
    write_text_atomic(out / "args.json", json.dumps(asdict(args), indent=2) + "\n")
    write_text_atomic(out / "settings.json", json.dumps(asdict(settings), indent=2) + "\n")
    for leftover in ckpt_dir.glob(".*"):  # a killed checkpoint write's temporary file
        if is_partial(leftover.name):
            leftover.unlink()

    # ---- seeding: one labelled block (a resumed run restores its checkpoint's state below) ---
    set_random_seed(args.seed)
    torch.set_num_threads(args.threads)

    checkpoint = None
    if candidates:
        checkpoint = load_newest_checkpoint(
            candidates, algo_cls, normalized=normalized, off_policy=off_policy,
            trust=args.trust_files, flag=flag,
        )  # fmt: skip
    if resumed:  # the logs as they were at the checkpoint (or none: the run starts over)
        _cut_logs_back(out, checkpoint, n_envs)
    source = checkpoint
    init_policy = None  # a saved policy folder's weights, loaded into the new model below
    if source is None and isinstance(init_from, InitPolicy):
        init_policy = init_from
    elif source is None and init_from is not None:  # the next stage of a curriculum
        steps = int(init_from[0].stem.split("_")[2])
        source = load_checkpoint(
            checkpoint_files(init_from[0].parent, steps), algo_cls, normalized=normalized,
            replay_buffer=False, state=False, trust=args.trust_files,
            flag="--trust-files (train_rl.py --init-from)",
        )  # fmt: skip

    # ---- env stack: Monitor → (Subproc|Dummy)VecEnv → VecFrameStack → VecNormalize ----------
    env_kwargs = settings.env_kwargs
    if args.vec_env == "batched":
        import gymnasium as gym

        from jitgym.envs.sb3_vec import FollowSB3VecEnv

        # The id's registered arguments (its version's rules), under the run's, as gym.make
        # would give them (importing jitgym registered the ids).
        spec = gym.spec(args.env_id.rpartition(":")[2])
        env_kwargs = {**spec.kwargs, **env_kwargs}

        monitor_dir.mkdir(parents=True, exist_ok=True)
        venv = batched_monitor(
            FollowSB3VecEnv(n_envs, **env_kwargs), monitor_dir / "batched.monitor.csv", resumed
        )
        # The evaluation env is wrapped as the training env is (SB3 syncs the statistics
        # wrapper by wrapper).
        eval_env = VecMonitor(FollowSB3VecEnv(1, **env_kwargs))
        if checkpoint is None:  # seeded at the first reset (make_env_fn seeds the others)
            venv.seed(args.seed)
            eval_env.seed(10_000 + args.seed)
    else:
        fns = [
            make_env_fn(args.env_id, env_kwargs, args.seed, i, str(monitor_dir), resumed)
            for i in range(n_envs)
        ]
        vec_cls = SubprocVecEnv if (args.vec_env == "subproc" and n_envs > 1) else DummyVecEnv
        venv = vec_cls(fns)
        eval_env = DummyVecEnv([make_env_fn(args.env_id, env_kwargs, 10_000 + args.seed, 0)])

    # VecNormalize over VecFrameStack: SB3's off-policy algorithms store the normaliser's
    # original observations in their replay buffer, which must be the stacked ones.
    if settings.frame_stack > 1:
        venv = VecFrameStack(venv, settings.frame_stack)
        eval_env = VecFrameStack(eval_env, settings.frame_stack)
    norm = None
    if source is not None and source.normalizer is not None:
        norm = source.normalizer
        norm.set_venv(venv)
    elif source is None and normalized:
        norm = VecNormalize(venv, **settings.normalize)
    if norm is not None:
        venv = norm
        # Evaluation shares the training normaliser's statistics (not updated while evaluating).
        eval_env = VecNormalize(
            eval_env, training=False, norm_obs=norm.norm_obs, norm_reward=False,
            clip_obs=norm.clip_obs, epsilon=norm.epsilon,
        )  # fmt: skip
        eval_env.obs_rms = norm.obs_rms

    if source is not None:
        model = source.model
        model.set_env(venv)
        model.tensorboard_log = str(out / "tb")
    else:
        model = algo_cls(
            settings.policy, venv, seed=args.seed, tensorboard_log=str(out / "tb"),
            device="cpu", verbose=0, **_algo_objects(settings, venv.action_space),
        )  # fmt: skip
    continued = source is not None
    if init_policy is not None:  # the next stage of a curriculum, from a saved policy
        init_policy.load_into(model, norm)
        continued = True

    # ---- where the envs' scenes and the generators continue -----------------------------------
    if checkpoint is not None and checkpoint.state is not None:
        # As they were at the checkpoint: the next resets draw the scenes the stopped run's
        # envs would have drawn next (the episodes under way then are not finished).
        restore_training_state(checkpoint.state, model, eval_env)
    elif checkpoint is not None:  # a checkpoint without state: new scenes, not the first ones
        sequence = np.random.SeedSequence([args.seed, checkpoint.files.steps])
        venv.seed(int(sequence.generate_state(1)[0]))
    elif source is not None:  # --init-from: seeded as a new run of --seed
        model.seed = args.seed
        model.set_random_seed(args.seed)

    evaluation = EvalCallback(
        eval_env,
        n_eval_episodes=args.eval_episodes,
        eval_freq=max(1, args.eval_freq // n_envs),
        best_model_save_path=str(out / "best_sb3"),
        log_path=str(out / "eval"),
        deterministic=True,
    )
    if checkpoint is not None:  # continue this run's evaluation curve and best-so-far
        _restore_evaluations(evaluation, out / "eval" / "evaluations.npz")
    callbacks = [
        evaluation,
        AtomicCheckpointCallback(
            ckpt_dir,
            args.checkpoint_freq,
            save_replay_buffer=off_policy,
            monitor_dir=monitor_dir,
            eval_env=eval_env,
            start_steps=None if checkpoint is None else checkpoint.files.steps,
        ),
    ]
    if args.progress_bar:  # SB3's bar, with the env steps/s
        callbacks.append(ThroughputProgressBar())
    # SB3 counts a continued learn() on top of the loaded step counter; --total-timesteps is
    # the total, so only the remainder is trained.
    start_steps = int(model.num_timesteps) if continued else 0
    remaining = max(0, settings.total_timesteps - start_steps)
    t0 = time.perf_counter()
    model.learn(
        total_timesteps=remaining if continued else settings.total_timesteps,
        callback=callbacks,
        reset_num_timesteps=not continued,
    )
    wall = time.perf_counter() - t0
    summary = {
        "algo": args.algo,
        "timesteps": int(model.num_timesteps),
        "trained_timesteps": int(model.num_timesteps) - start_steps,
        "wall_time_s": round(wall, 2),
        "steps_per_s": round((int(model.num_timesteps) - start_steps) / wall, 1),
    }
    final = save_policy(
        out / "final",
        model,
        venv,
        args.algo,
        {
            "args": asdict(args),
            "settings": asdict(settings),
            **{k: v for k, v in summary.items() if k != "algo"},
        },
    )
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    venv.close()
    eval_env.close()
    plot_training_curves(out, out / "training_curves.png")
    return final, model


# ---- resuming: the same run, its logs cut back to the checkpoint ------------------------------


def run_configuration(args: dict, settings: dict) -> dict:
    """What makes a run the run it is, as JSON data: the :data:`RUN_IDENTITY` flags (a key
    absent from an older ``args.json`` is the flag's default) and the settings but the step
    budget. A resume must match it; the budget, evaluation and checkpoint frequencies, the
    progress bar, the thread count and ``--hyperparams``' path (its contents are in the
    settings) may change."""
    defaults = {f.name: f.default for f in fields(Args)}
    config = {k: args.get(k, defaults[k]) for k in RUN_IDENTITY}
    config.update({k: v for k, v in settings.items() if k != "total_timesteps"})
    return json.loads(json.dumps(config))


def _check_same_run(out: Path, args: Args, settings: Settings) -> None:
    """Refuse ``--resume`` into a folder whose ``args.json`` / ``settings.json`` record another
    run (:func:`run_configuration`), naming each difference with both values. A folder
    without ``settings.json`` (older runs) is compared with the settings its flags give."""
    from jitgym.outputs import OutputFolderError

    recorded_args = _read_json_object(out / "args.json")
    if recorded_args is None:
        raise OutputFolderError(
            f"--resume: {out} holds no args.json, so it is not a train_rl.py run whose "
            "configuration can be checked; pass --overwrite to replace what it holds, or "
            "choose another --out"
        )
    recorded_settings = _read_json_object(out / "settings.json")
    if recorded_settings is None:
        known = {f.name for f in fields(Args)}
        try:
            rebuilt = resolve_settings(
                Args(**{k: v for k, v in recorded_args.items() if k in known})
            )
        except (ValueError, TypeError) as exc:
            raise OutputFolderError(
                f"--resume: the settings of {out / 'args.json'} cannot be rebuilt ({exc})"
            ) from None
        recorded_settings = asdict(rebuilt)
    recorded = run_configuration(recorded_args, recorded_settings)
    given = run_configuration(asdict(args), asdict(settings))
    differences = _differences(recorded, given)
    if differences:
        listed = "; ".join(f"{key}: recorded {a}, given {b}" for key, a, b in differences)
        raise OutputFolderError(
            f"--resume: {out} holds a run of another configuration (its args.json and "
            f"settings.json): {listed}. Resume it with the recorded values, or start this run "
            "in another --out (--overwrite replaces that run)"
        )


def _differences(recorded, given, prefix: str = "") -> list[tuple[str, str, str]]:
    """(dotted key, recorded value, given value) for every leaf where two JSON objects differ."""
    if isinstance(recorded, dict) and isinstance(given, dict):
        out = []
        for key in sorted(set(recorded) | set(given), key=str):
            a, b = recorded.get(key, _ABSENT), given.get(key, _ABSENT)
            out += _differences(a, b, f"{prefix}{key}.")
        return out
    if recorded == given:
        return []
    show = [("(absent)" if v is _ABSENT else repr(v)) for v in (recorded, given)]
    return [(prefix.rstrip("."), show[0], show[1])]


_ABSENT = object()


def _read_json_object(path: Path) -> dict | None:
    """A JSON object from ``path``; None when the file is absent.

    Raises:
        OutputFolderError: the file is not a JSON object.
    """
    from jitgym.outputs import OutputFolderError

    if not path.is_file():
        return None
    try:
        value = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise OutputFolderError(f"--resume: {path} cannot be read as JSON ({exc})") from None
    if not isinstance(value, dict):
        raise OutputFolderError(f"--resume: {path} must hold a JSON object")
    return value


def _cut_logs_back(out: Path, checkpoint, n_envs: int) -> None:
    """A resumed run's logs as they were at ``checkpoint``, so the episodes and evaluations
    the stopped run made after it are not kept beside the ones the resumed run makes: each
    monitor CSV keeps the episodes that had ended by then (the rows its state file counted;
    for a checkpoint without one, the rows whose lengths sum to at most the steps each env
    had taken, N / n_envs, or N for the batched file of all envs, where that is an upper
    bound), ``evaluations.npz`` the evaluations up to its step, the TensorBoard event files
    the events up to its step, and ``best_sb3/best_model.zip`` is removed when it was saved
    past it (the next evaluation better than the kept ones saves one again). Without a
    checkpoint the run starts over: the monitor CSVs, the evaluations, ``tb/`` and
    ``best_sb3/`` are removed."""
    import shutil

    from jitgym.rl import MONITOR_SUFFIX, monitor_rows_within, truncate_monitor

    monitors = sorted((out / "monitor").glob("*" + MONITOR_SUFFIX))
    evaluations = out / "eval" / "evaluations.npz"
    if checkpoint is None:
        for path in monitors:
            path.unlink()
        evaluations.unlink(missing_ok=True)
        shutil.rmtree(out / "best_sb3", ignore_errors=True)
        shutil.rmtree(out / "tb", ignore_errors=True)
        return
    steps = checkpoint.files.steps
    for path in monitors:
        if checkpoint.state is not None:
            rows = checkpoint.state.monitor_rows.get(path.name, 0)
        elif path.name == "batched" + MONITOR_SUFFIX:
            rows = monitor_rows_within(path, steps)
        else:
            rows = monitor_rows_within(path, steps / n_envs)
        truncate_monitor(path, rows)
    _cut_evaluations(evaluations, steps)
    for events in sorted((out / "tb").glob("**/events.out.tfevents.*")):
        cut_tensorboard_events(events, steps)
    best = out / "best_sb3" / "best_model.zip"
    if best.is_file() and _zip_timesteps(best) > steps:
        best.unlink()


def cut_tensorboard_events(path: Path, steps: int) -> int:
    """Keep the events of a TensorBoard event file logged at or before ``steps`` (the file's
    header, step 0, included), rewritten atomically when any is dropped; a record that does not
    parse (a killed writer's last one) ends the file. Returns the events dropped."""
    from tensorboard.compat.proto.event_pb2 import Event
    from tensorboard.summary.writer.record_writer import RecordWriter

    from jitgym.outputs import atomic_file

    kept, dropped = [], 0
    data = path.read_bytes()
    offset = 0
    while offset + 12 <= len(data):  # a record: length (8), its crc (4), data, data crc (4)
        length = int.from_bytes(data[offset : offset + 8], "little")
        end = offset + 12 + length + 4
        if end > len(data):
            dropped += 1
            break
        payload = data[offset + 12 : offset + 12 + length]
        try:
            event = Event.FromString(payload)
        except Exception:  # noqa: BLE001 - protobuf's DecodeError: a torn record
            dropped += 1
            break
        if event.step <= steps:
            kept.append(payload)
        else:
            dropped += 1
        offset = end
    if dropped:
        with atomic_file(path) as tmp, open(tmp, "wb") as handle:
            writer = RecordWriter(handle)
            for payload in kept:
                writer.write(payload)
            writer.flush()
    return dropped


def _zip_timesteps(model_zip: Path) -> int:
    """The step count an SB3 ``.zip`` was saved at, from its ``data`` JSON (nothing
    unpickled); -1 when the file does not tell."""
    from jitgym.errors import JitGymUserError
    from jitgym.policies.sb3 import sb3_zip_data

    try:
        return int(sb3_zip_data(model_zip).get("num_timesteps", -1))
    except (JitGymUserError, TypeError, ValueError):
        return -1


def _cut_evaluations(path: Path, steps: int) -> None:
    """Keep the evaluations of ``evaluations.npz`` made at or before ``steps`` (rewritten
    atomically); an unreadable file (SB3 writes it in place) is removed with a warning."""
    import warnings

    import numpy as np

    from jitgym.outputs import atomic_file

    if not path.exists():
        return
    try:
        with np.load(path) as data:
            arrays = {key: data[key] for key in data.files}
        keep = arrays["timesteps"] <= steps
    except (OSError, ValueError, KeyError, EOFError) as exc:
        warnings.warn(f"--resume: {path} does not load ({exc}); the evaluation curve starts over",
                      stacklevel=2)  # fmt: skip
        path.unlink()
        return
    if keep.all():
        return
    with atomic_file(path) as tmp:
        np.savez(tmp, **{key: value[keep] for key, value in arrays.items()})


# ---- hyperparameters: flags > --hyperparams > defaults ---------------------------------------


def resolve_settings(args: Args) -> Settings:
    """The run's settings from ``args``: a flag that is given wins over the ``--hyperparams``
    file, which wins over :data:`DEFAULTS`. ``--algo-kwargs`` and the named flags
    (``--n-steps``, ``--batch-size``, ``--learning-rate``, ``--gamma``) are both flags: one
    argument given by both is refused.

    Raises:
        ValueError: an unknown algorithm, an unknown or ill-typed key, a JSON flag that is not
            an object, or a number out of range (each message names the value and what is
            accepted).
    """
    from jitgym.policies.sb3 import algorithm_classes
    from jitgym.rl import algorithm_arguments, parse_python_literal, read_hyperparams, torch_class

    if args.algo not in ALGOS:
        raise ValueError(f"--algo must be one of {', '.join(ALGOS)}, got {args.algo!r}")
    algo_cls = algorithm_classes()[args.algo]
    accepted = algorithm_arguments(algo_cls)
    source = f"--hyperparams {args.hyperparams}"
    yml = read_hyperparams(args.hyperparams, args.env_id) if args.hyperparams else {}
    unknown = sorted(str(k) for k in set(yml) - set(RUN_KEYS) - accepted)
    if unknown:
        raise ValueError(
            f"{source}: unknown keys {unknown} for {args.algo}; accepted: "
            f"{', '.join(RUN_KEYS)} and {algo_cls.__name__}'s arguments "
            f"({', '.join(sorted(accepted))})"
        )
    cli = _json_object("--algo-kwargs", args.algo_kwargs) if args.algo_kwargs else {}
    unknown = sorted(set(cli) - accepted)
    if unknown:
        raise ValueError(
            f"--algo-kwargs: {unknown} are not arguments of {algo_cls.__name__}; accepted: "
            f"{', '.join(sorted(accepted))}"
        )

    # ---- the algorithm's arguments: defaults, then the file, then the flags -----------------
    algo_kwargs: dict[str, Any] = {k: v for k, v in DEFAULTS.items() if k in accepted}
    if args.algo in ON_POLICY:
        algo_kwargs["n_steps"] = ON_POLICY_N_STEPS
    algo_kwargs.update({k: v for k, v in yml.items() if k in accepted})
    for name in ("n_steps", "batch_size", "learning_rate", "gamma"):
        value = getattr(args, name)
        flag = "--" + name.replace("_", "-")
        if value is None:
            continue
        if name not in accepted:
            raise ValueError(f"{flag} {value}: {args.algo} has no {name} argument")
        if name in cli:
            raise ValueError(f"{name} is given twice, by {flag} and by --algo-kwargs")
        algo_kwargs[name] = value
    algo_kwargs.update(cli)
    if isinstance(algo_kwargs.get("policy_kwargs"), str):
        algo_kwargs["policy_kwargs"] = parse_python_literal(
            algo_kwargs["policy_kwargs"], "policy_kwargs"
        )
    if not isinstance(algo_kwargs.get("policy_kwargs", {}), dict):
        raise ValueError(f"policy_kwargs must be a mapping, got {algo_kwargs['policy_kwargs']!r}")
    for name in ("activation_fn", "optimizer_class"):
        value = algo_kwargs.get("policy_kwargs", {}).get(name)
        if isinstance(value, str):
            torch_class(value, f"policy_kwargs {name}")  # checks it
    for name in ("n_steps", "batch_size"):
        if name in algo_kwargs:
            _positive_int(name, algo_kwargs[name])
    for name in ("learning_rate", "clip_range"):
        if name in algo_kwargs:
            _schedule(name, algo_kwargs[name])  # checks it
    if "gamma" in algo_kwargs:
        gamma = algo_kwargs["gamma"]
        if isinstance(gamma, bool) or not isinstance(gamma, (int, float)) or not 0 <= gamma <= 1:
            raise ValueError(f"gamma must be a number in [0, 1], got {gamma!r}")

    # ---- the run's own keys --------------------------------------------------------------------
    def pick(name: str, yaml_key: str) -> int:
        flag = "--" + name.replace("_", "-")
        if getattr(args, name) is not None:
            return _positive_int(flag, getattr(args, name))
        if yaml_key in yml:
            return _positive_int(f"{source}: {yaml_key}", yml[yaml_key])
        return DEFAULTS[name]

    total = pick("total_timesteps", "n_timesteps")
    n_envs = pick("n_envs", "n_envs")
    frame_stack = pick("frame_stack", "frame_stack")
    policy = yml.get("policy", "MlpLstmPolicy" if args.algo == "recurrentppo" else "MlpPolicy")
    if not isinstance(policy, str) or policy not in algo_cls.policy_aliases:
        raise ValueError(
            f"{source}: policy must be one of {sorted(algo_cls.policy_aliases)} for "
            f"{args.algo}, got {policy!r}"
        )
    gamma = algo_kwargs.get("gamma", DEFAULTS["gamma"])
    normalize = _normalize(yml.get("normalize", True), source, gamma, parse_python_literal)
    noise = None
    if "noise_type" in yml or "noise_std" in yml:
        noise = _noise(yml, source, "action_noise" in _all_arguments(algo_cls), args.algo)
    env_kwargs = _env_kwargs(args, yml.get("env_kwargs", {}), source)
    return Settings(total, n_envs, frame_stack, policy, normalize, env_kwargs, algo_kwargs, noise)


def _env_kwargs(args: Args, from_yaml, source: str) -> dict:
    """The env's kwargs: scenario and perception from their flags, then the YAML's
    ``env_kwargs``, then ``--env-kwargs``. The perception options go to the backend as given;
    a tracker backend gets one torch thread per env process unless told."""
    if not isinstance(from_yaml, dict):
        raise ValueError(f"{source}: env_kwargs must be a mapping, got {from_yaml!r}")
    given = _json_object("--env-kwargs", args.env_kwargs) if args.env_kwargs else {}
    for where, kwargs in ((f"{source}: env_kwargs", from_yaml), ("--env-kwargs", given)):
        owned = sorted(set(kwargs) & set(FLAG_OWNED_ENV_KWARGS))
        if owned:
            raise ValueError(
                f"{where}: {owned} have their own flags (--scenario, --perception, "
                "--perception-kwargs); give them there"
            )
    env_kwargs: dict = {"scenario": args.scenario, "perception": args.perception}
    env_kwargs.update(from_yaml)
    env_kwargs.update(given)
    perception_kwargs = (
        _json_object("--perception-kwargs", args.perception_kwargs)
        if args.perception_kwargs
        else {}
    )
    if args.perception in TRACKERS:
        # One torch thread per env process running a tracker: 2 envs × 2 threads on 2 cores
        # ran at 2.5 env steps/s in all (measured), far below one env's 22.
        perception_kwargs.setdefault("threads", 1)
    if perception_kwargs:
        env_kwargs["perception_kwargs"] = perception_kwargs
    return env_kwargs


def _normalize(value, source: str, gamma: float, parse) -> dict | None:
    """The YAML's ``normalize`` (true, false, or VecNormalize's arguments as a mapping or the
    zoo's string of one) as ``VecNormalize``'s arguments, or None for false."""
    if isinstance(value, str):
        value = parse(value, f"{source}: normalize")
    if value is False:
        return None
    if value is True:
        value = {}
    if not isinstance(value, dict):
        raise ValueError(f"{source}: normalize must be true, false or a mapping, got {value!r}")
    unknown = sorted(set(value) - set(NORMALIZE_KEYS))
    if unknown:
        raise ValueError(
            f"{source}: normalize has unknown keys {unknown}; accepted: {', '.join(NORMALIZE_KEYS)}"
        )
    return {**NORMALIZE, "gamma": gamma, **value}


def _noise(yml: dict, source: str, takes_noise: bool, algo: str) -> dict:
    """The zoo's ``noise_type`` (normal, ornstein-uhlenbeck) and ``noise_std`` (> 0)."""
    kinds = ("normal", "ornstein-uhlenbeck")
    if not takes_noise:
        raise ValueError(f"{source}: noise_type / noise_std: {algo} takes no action noise")
    kind, std = yml.get("noise_type"), yml.get("noise_std")
    if kind not in kinds:
        raise ValueError(f"{source}: noise_type must be one of {', '.join(kinds)}, got {kind!r}")
    if isinstance(std, bool) or not isinstance(std, (int, float)) or not std > 0:
        raise ValueError(f"{source}: noise_std must be a number > 0, got {std!r}")
    return {"noise_type": kind, "noise_std": float(std)}


def _all_arguments(cls: type) -> set[str]:
    import inspect

    return set(inspect.signature(cls.__init__).parameters)


def _algo_objects(settings: Settings, action_space) -> dict:
    """The algorithm's constructor arguments from the settings' JSON: schedules, torch classes
    in ``policy_kwargs``, the action noise."""
    import numpy as np

    from jitgym.rl import torch_class

    kwargs = dict(settings.algo_kwargs)
    for name in ("learning_rate", "clip_range"):
        if name in kwargs:
            kwargs[name] = _schedule(name, kwargs[name])
    policy_kwargs = dict(kwargs.get("policy_kwargs", {}))
    for name in ("activation_fn", "optimizer_class"):
        if isinstance(policy_kwargs.get(name), str):
            policy_kwargs[name] = torch_class(policy_kwargs[name], f"policy_kwargs {name}")
    if "policy_kwargs" in kwargs:
        kwargs["policy_kwargs"] = policy_kwargs
    if settings.noise is not None:
        from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

        n = action_space.shape[0]
        cls = (
            NormalActionNoise
            if settings.noise["noise_type"] == "normal"
            else OrnsteinUhlenbeckActionNoise
        )
        kwargs["action_noise"] = cls(np.zeros(n), settings.noise["noise_std"] * np.ones(n))
    return kwargs


def _schedule(name: str, value):
    """A number > 0, or the zoo's ``"lin_<x>"``: falling linearly from x to 0 over training."""
    from stable_baselines3.common.utils import LinearSchedule

    if isinstance(value, str) and value.startswith("lin_"):
        try:
            start = float(value[4:])
        except ValueError:
            start = math.nan
        if start > 0:
            return LinearSchedule(start, 0.0, 1.0)
    elif not isinstance(value, bool) and isinstance(value, (int, float)) and value > 0:
        return value
    raise ValueError(f"{name} must be a number > 0 or 'lin_<number>', got {value!r}")


def _positive_int(name: str, value) -> int:
    """``value`` as an int ≥ 1 (an integral float such as YAML's 1e6 included)."""
    ok = not isinstance(value, bool) and (
        isinstance(value, int) or (isinstance(value, float) and value.is_integer())
    )
    if not ok or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class InitPolicy:
    """A saved policy folder (the safe format) a run starts from: its weights, its observation
    statistics and the steps it was trained for."""

    folder: Path
    policy: object  # the SB3FollowPolicy
    steps: int

    def load_into(self, model, norm) -> None:
        """Copy the weights into ``model``'s policy (the same architecture, or a ``ValueError``
        naming the folder), the observation statistics into ``norm`` (counted as the steps
        trained) and the step count into ``model``."""
        source = self.policy.policy.state_dict()
        target = model.policy.state_dict()
        shapes = {k: tuple(v.shape) for k, v in source.items()}
        if shapes != {k: tuple(v.shape) for k, v in target.items()}:
            raise ValueError(
                f"--init-from {self.folder}: its network differs from this run's (policy class "
                "and policy_kwargs must match the folder's policy.json)"
            )
        model.policy.load_state_dict(source)
        stats = self.policy.normalizer
        if norm is not None and stats is not None:
            norm.obs_rms.mean = stats.mean.copy()
            norm.obs_rms.var = stats.var.copy()
            norm.obs_rms.count = float(self.steps)
        model.num_timesteps = self.steps


def _policy_folder(folder: Path, args: Args, settings: Settings) -> InitPolicy:
    """The saved policy in ``folder`` for ``--init-from``: the safe format (nothing unpickled),
    of this run's algorithm and frame stack, with observation statistics when the run
    normalises."""
    from jitgym.policies.sb3 import FORMAT, SB3FollowPolicy

    meta_path = folder / "policy.json"
    if not meta_path.is_file():
        raise ValueError(f"--init-from {folder}: a folder needs a policy.json (a saved policy)")
    meta = json.loads(meta_path.read_text(encoding="utf-8"))
    if meta.get("format") != FORMAT:
        raise ValueError(f"--init-from {folder}: policy.json is not the {FORMAT!r} format")
    if meta.get("algo") != args.algo:
        raise ValueError(
            f"--init-from {folder} holds a {meta.get('algo')!r} policy, not --algo {args.algo}"
        )
    if int(meta.get("frame_stack", 1)) != settings.frame_stack:
        raise ValueError(
            f"--init-from {folder} stacks {meta.get('frame_stack', 1)} frames, this run "
            f"{settings.frame_stack}"
        )
    policy = SB3FollowPolicy.from_folder(folder)
    if settings.normalize is not None and policy.normalizer is None:
        raise ValueError(f"--init-from {folder} has no obs_norm.npz and this run normalises")
    steps = int(meta.get("timesteps", meta.get("args", {}).get("total_timesteps", 0)))
    return InitPolicy(folder, policy, steps)


def _checkpoint_pair(model_zip: Path, normalized: bool = True) -> tuple[Path, Path | None]:
    """``rl_model_<N>_steps.zip`` and the ``rl_model_vecnormalize_<N>_steps.pkl`` beside it
    (None for a run without ``VecNormalize``)."""
    parts = model_zip.stem.split("_")
    if not (model_zip.suffix == ".zip" and len(parts) == 4 and parts[2].isdigit()):
        raise ValueError(
            f"--init-from must be an rl_model_<N>_steps.zip checkpoint, got {model_zip}"
        )
    pkl = model_zip.with_name(f"rl_model_vecnormalize_{parts[2]}_steps.pkl")
    for path in (model_zip, pkl) if normalized else (model_zip,):
        if not path.exists():
            raise FileNotFoundError(f"checkpoint file {path} does not exist")
    return model_zip, pkl if normalized else None


def _json_object(flag: str, text: str) -> dict:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{flag} must be a JSON object, got {text!r} ({exc})") from None
    if not isinstance(value, dict):
        raise ValueError(f"{flag} must be a JSON object, got {text!r}")
    return value


def _restore_evaluations(callback, path: Path) -> None:
    """Load an earlier run's ``evaluations.npz`` into ``callback`` so SB3 appends to it (it
    rewrites the file at every evaluation) and keeps the best mean reward reached so far."""
    import numpy as np

    if not path.exists():
        return
    data = np.load(path)
    callback.evaluations_timesteps = [int(t) for t in data["timesteps"]]
    callback.evaluations_results = [list(r) for r in data["results"]]
    callback.evaluations_length = [list(n) for n in data["ep_lengths"]]
    if "successes" in data and len(data["successes"]):
        callback.evaluations_successes = [list(s) for s in data["successes"]]
    if len(data["results"]):
        callback.best_mean_reward = float(np.max(np.mean(data["results"], axis=1)))


if __name__ == "__main__":
    import sys

    if "--sweep" in sys.argv[1:]:  # a Ray Tune sweep of runs of this script (docs/scaling.md)
        from jitgym.scaling.sweep import main as sweep_main

        raise SystemExit(sweep_main(sys.argv[1:], script=__file__))
    from jitgym.rl import dataclass_parser

    ns = dataclass_parser(Args, __doc__).parse_args()
    try:
        folder, _ = main(Args(**vars(ns)))
    except ValueError as exc:  # a user error (JitGymUserError is one): one line, status 2
        import sys

        print(f"train_rl.py: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    summary = json.loads((folder.parent / "summary.json").read_text())
    print(json.dumps({"final": str(folder), "steps_per_s": summary["steps_per_s"]}))
