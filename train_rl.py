"""Train a follow policy on jitgym/Follow-v0 with stable-baselines3.

    python train_rl.py --algo ppo --scenario straight,turning,occlusion,cluttered \
        --total-timesteps 300000 --out runs/rl/ppo-oracle

Writes to ``--out``: ``final/`` (the safe policy format: policy.json, policy.pt, spaces.npz,
obs_norm.npz, nothing unpickled when loaded; load it, or the run folder, with
``jitgym.policies.load_policy("<folder>", env)``), ``checkpoints/`` (model + VecNormalize every
``checkpoint_freq`` steps, for ``--resume``: SB3 files that unpickle, so ``--resume`` and
``--init-from`` load them only with ``--trust-files``), ``best_sb3/`` (SB3's best-evaluation
model.zip; pair it with a checkpoint's VecNormalize), ``monitor/`` (episode CSVs), ``tb/``
(TensorBoard) and ``eval/evaluations.npz`` (the evaluation curve) and ``training_curves.png``
(evaluation and training returns and the training success rate against env steps).

Perception during training is a choice: ``oracle`` (no rendering, ≈ 150–200 env steps/s here)
or a frozen tracker (``jittrack``: renders and runs the network every step, far slower but what
the policy will meet). A policy trained with the oracle should be evaluated with the tracker in
the loop too (``jitgym benchmark follow --perception jittrack``).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path


@dataclass(frozen=True)
class Args:
    algo: str = "ppo"
    """ppo or sac"""
    env_id: str = "jitgym/Follow-v0"
    """Gymnasium id of the env (the jitgym: prefix is added for subprocess workers)"""
    scenario: str = "straight,turning,occlusion,cluttered"
    """scenario, or a comma-separated mix drawn per episode (the curriculum's mix)"""
    perception: str = "oracle"
    """perception backend during training: oracle (fast) or jittrack / motr-baseline (slow)"""
    perception_kwargs: str = ""
    """JSON object of perception options, e.g. '{"miss_rate": 0.3, "id_swap_prob": 0.2}' (a
    noisier oracle, closer to a trained tracker's failures); empty: the backend's defaults"""
    total_timesteps: int = 300_000
    """environment steps to train for (summed over all envs)"""
    n_envs: int = 2
    """parallel envs (SubprocVecEnv when > 1)"""
    vec_env: str = "subproc"
    """subproc, dummy (one process; what the tests use) or batched (the native batched env,
    N envs stepped as one batch in this process; perception oracle)"""
    seed: int = 0
    """seed of the envs, the networks and SB3"""
    eval_freq: int = 20_000
    """evaluate every this many steps (summed over envs)"""
    eval_episodes: int = 6
    """episodes per evaluation, on held-out seeds (10,000 and up)"""
    checkpoint_freq: int = 50_000
    """save model + VecNormalize every this many steps"""
    n_steps: int = 1024
    """PPO: steps per env per rollout"""
    batch_size: int = 256
    """minibatch size"""
    learning_rate: float = 3e-4
    """optimiser learning rate"""
    gamma: float = 0.98
    """discount factor"""
    out: str = "runs/rl/ppo-oracle"
    """output folder"""
    resume: bool = False
    """continue from the newest checkpoint in OUT/checkpoints"""
    init_from: str = ""
    """start from another run's checkpoint (rl_model_<N>_steps.zip, its VecNormalize .pkl
    beside it) and continue its step count: the next stage of a curriculum (ignored when
    --resume finds a checkpoint in OUT)"""
    trust_files: bool = False
    """let --resume / --init-from load SB3 checkpoints (.zip and VecNormalize .pkl unpickle,
    which runs any code a crafted file holds): for files you trust only"""
    progress_bar: bool = True
    """show SB3's progress bar"""
    threads: int = 1
    """torch threads in the learner process"""


def main(args: Args):
    """Train; returns (folder of the saved final policy, the SB3 model)."""
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

    from jitgym.rl import make_env_fn, plot_training_curves, save_policy

    if args.algo not in ("ppo", "sac"):
        raise ValueError(f"--algo must be ppo or sac, got {args.algo!r}")
    if args.vec_env not in ("subproc", "dummy", "batched"):
        raise ValueError(f"--vec-env must be subproc, dummy or batched, got {args.vec_env!r}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "args.json").write_text(json.dumps(asdict(args), indent=2))

    # ---- the checkpoint to continue from: SB3 files that unpickle, refused unless trusted ----
    ckpt_dir = out / "checkpoints"
    source = _newest_checkpoint(ckpt_dir) if args.resume else None
    resumed = source is not None
    if source is None and args.init_from:
        source = _checkpoint_pair(Path(args.init_from))
    if source is not None:
        from jitgym.policies.trust import require_trust

        flag = "--trust-files (train_rl.py " + ("--resume" if resumed else "--init-from") + ")"
        for path in source:
            require_trust(path, args.trust_files, flag)

    # ---- seeding: one labelled block --------------------------------------------------------
    set_random_seed(args.seed)
    torch.set_num_threads(args.threads)

    # ---- env stack: Monitor → (Subproc|Dummy)VecEnv → VecNormalize ---------------------------
    env_kwargs: dict = {"scenario": args.scenario, "perception": args.perception}
    perception_kwargs = (
        _json_object("--perception-kwargs", args.perception_kwargs)
        if args.perception_kwargs
        else {}
    )
    if args.perception != "oracle":
        # One torch thread per env process running a tracker: 2 envs × 2 threads on 2 cores
        # ran at 2.5 env steps/s in all (measured), far below one env's 22.
        perception_kwargs.setdefault("threads", 1)
    if perception_kwargs:
        env_kwargs["perception_kwargs"] = perception_kwargs
    fns = [
        make_env_fn(args.env_id, env_kwargs, args.seed, i, str(out / "monitor"), args.resume)
        for i in range(args.n_envs)
    ]
    if args.vec_env == "batched":
        from stable_baselines3.common.vec_env import VecMonitor

        from jitgym.envs.sb3_vec import FollowSB3VecEnv

        (out / "monitor").mkdir(parents=True, exist_ok=True)
        venv = VecMonitor(
            FollowSB3VecEnv(args.n_envs, **env_kwargs),
            str(out / "monitor" / "batched"),
            info_keywords=("success",),
        )
        venv.seed(args.seed)
    else:
        vec_cls = SubprocVecEnv if (args.vec_env == "subproc" and args.n_envs > 1) else DummyVecEnv
        venv = vec_cls(fns)
    eval_env = DummyVecEnv([make_env_fn(args.env_id, env_kwargs, 10_000 + args.seed, 0)])

    model = None
    if source is not None:
        venv = VecNormalize.load(str(source[1]), venv)
        model = (PPO if args.algo == "ppo" else SAC).load(source[0], env=venv, device="cpu")
    continued = model is not None
    if model is None:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=args.gamma)
        common = {
            "batch_size": args.batch_size,
            "learning_rate": args.learning_rate,
            "gamma": args.gamma,
            "seed": args.seed,
            "policy_kwargs": {"net_arch": [128, 128]},
            "tensorboard_log": str(out / "tb"),
            "device": "cpu",
            "verbose": 0,
        }
        if args.algo == "ppo":
            model = PPO("MlpPolicy", venv, n_steps=args.n_steps, **common)
        else:
            model = SAC("MlpPolicy", venv, **common)
    # Evaluation shares the training normaliser's statistics (not updated while evaluating).
    eval_env = VecNormalize(eval_env, training=False, norm_reward=False, clip_obs=10.0)
    eval_env.obs_rms = venv.obs_rms

    evaluation = EvalCallback(
        eval_env,
        n_eval_episodes=args.eval_episodes,
        eval_freq=max(1, args.eval_freq // args.n_envs),
        best_model_save_path=str(out / "best_sb3"),
        log_path=str(out / "eval"),
        deterministic=True,
    )
    if resumed:  # continue this run's evaluation curve and best-so-far
        _restore_evaluations(evaluation, out / "eval" / "evaluations.npz")
    callbacks = [
        evaluation,
        CheckpointCallback(
            save_freq=max(1, args.checkpoint_freq // args.n_envs),
            save_path=str(ckpt_dir),
            save_vecnormalize=True,
        ),
    ]
    # SB3 counts a continued learn() on top of the loaded step counter; --total-timesteps is
    # the total, so only the remainder is trained.
    remaining = max(0, args.total_timesteps - model.num_timesteps) if continued else None
    t0 = time.perf_counter()
    model.learn(
        total_timesteps=args.total_timesteps if remaining is None else remaining,
        callback=callbacks,
        progress_bar=args.progress_bar,
        reset_num_timesteps=not continued,
    )
    wall = time.perf_counter() - t0
    final = save_policy(
        out / "final",
        model,
        venv,
        args.algo,
        {
            "args": asdict(args),
            "wall_time_s": round(wall, 1),
            "timesteps": int(model.num_timesteps),
        },
    )
    venv.close()
    eval_env.close()
    plot_training_curves(out, out / "training_curves.png")
    return final, model


def _checkpoint_pair(model_zip: Path) -> tuple[Path, Path]:
    """``rl_model_<N>_steps.zip`` and the ``rl_model_vecnormalize_<N>_steps.pkl`` beside it."""
    parts = model_zip.stem.split("_")
    if not (model_zip.suffix == ".zip" and len(parts) == 4 and parts[2].isdigit()):
        raise ValueError(
            f"--init-from must be an rl_model_<N>_steps.zip checkpoint, got {model_zip}"
        )
    pkl = model_zip.with_name(f"rl_model_vecnormalize_{parts[2]}_steps.pkl")
    for path in (model_zip, pkl):
        if not path.exists():
            raise FileNotFoundError(f"checkpoint file {path} does not exist")
    return model_zip, pkl


def _newest_checkpoint(ckpt_dir: Path) -> tuple[Path, Path] | None:
    zips = sorted(ckpt_dir.glob("rl_model_*_steps.zip"), key=lambda p: int(p.stem.split("_")[2]))
    return _checkpoint_pair(zips[-1]) if zips else None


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
    from jitgym.rl import dataclass_parser

    ns = dataclass_parser(Args, __doc__).parse_args()
    try:
        folder, _ = main(Args(**vars(ns)))
    except ValueError as exc:  # a user error (JitGymUserError is one): one line, status 2
        import sys

        print(f"train_rl.py: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    print(json.dumps({"final": str(folder)}))
