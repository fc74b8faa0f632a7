"""The JitGym envs in Ray's env registry, the one RLlib makes its envs from, and a small PPO
training example.

    import jitgym.rllib
    jitgym.rllib.register()
    config = PPOConfig().environment(
        "jitgym/FollowStraight-v1", env_config={"perception": "oracle", "max_episode_steps": 200}
    )

:func:`register` registers every ``jitgym/...`` Gymnasium id under the same name with
``ray.tune.registry.register_env``; RLlib's env runners then make the env with
``gymnasium.make(id, **env_config)``, so ``env_config`` takes what ``gymnasium.make`` takes for
that id (``FollowConfig``'s fields, ``max_episode_steps``). The env creator is a module-level
function, so env runners on other machines import it from this package.

:func:`train_ppo` trains RLlib's PPO (new API stack) on one id with ``num_env_runners`` env
runners and saves the algorithm checkpoint as ``OUT/checkpoint``, which
:func:`jitgym.policies.load_policy` flies (``trust=True``: the checkpoint is cloudpickle files;
:mod:`jitgym.policies.rllib_policy`).

RLlib comes with the ``ray`` extra (``pip install -e .[ray]``): its modules ship in the ``ray``
wheel, and the extra adds their run-time dependencies (``dm_tree``, ``lz4``, ``ormsgpack``)
rather than ``ray[rllib]``, which pins ``gymnasium`` to one older version (``ray[rllib]==2.61.0``
wants ``gymnasium==1.2.2``; ``docs/scaling.md``).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from jitgym.errors import JitGymUserError
from jitgym.outputs import OutputFolder, atomic_dir
from jitgym.policies.rllib_policy import CHECKPOINT_DIR, import_rllib
from jitgym.scaling import check_backend, import_ray, ray_connection

ID_PREFIX = "jitgym/"


def make_env(env_id: str, env_config: Mapping[str, Any] | None = None):
    """``gymnasium.make(env_id, **env_config)``: the env creator :func:`register` hands Ray
    (``env_config`` is RLlib's ``EnvContext``, a mapping; its worker fields are not kwargs)."""
    import gymnasium as gym

    import jitgym  # noqa: F401  (registers the ids in a fresh worker process)

    return gym.make(env_id, **dict(env_config or {}))


def env_ids() -> list[str]:
    """Every registered ``jitgym/...`` Gymnasium id, sorted."""
    import gymnasium as gym

    import jitgym  # noqa: F401

    return sorted(env_id for env_id in gym.registry if env_id.startswith(ID_PREFIX))


def register() -> list[str]:
    """Register every ``jitgym/...`` id with ``ray.tune.registry.register_env`` under the same
    name; returns the ids. Call it in the driver before building an RLlib algorithm.

    Raises:
        JitGymUserError: Ray is not installed (the message names ``pip install -e .[ray]``).
    """
    import_ray()
    from ray.tune.registry import register_env

    ids = env_ids()
    for env_id in ids:
        register_env(env_id, functools.partial(make_env, env_id))
    return ids


def _check_int(name: str, value: Any, minimum: int) -> None:
    if not (isinstance(value, int) and not isinstance(value, bool) and value >= minimum):
        raise JitGymUserError(f"{name} must be an int >= {minimum}, got {value!r}")


def train_ppo(
    env_id: str,
    env_config: Mapping[str, Any] | None = None,
    *,
    out: str | Path,
    iterations: int = 2,
    num_env_runners: int = 1,
    train_batch_size: int = 4000,
    minibatch_size: int = 128,
    num_epochs: int = 30,
    hidden_sizes: Sequence[int] = (256, 256),
    seed: int = 0,
    address: str | None = None,
    overwrite: bool = False,
) -> Path:
    """Train RLlib's PPO on ``env_id`` for ``iterations`` training iterations and save the
    algorithm checkpoint as ``out/checkpoint``; returns that folder. The batch sizes, epochs
    and network widths default to RLlib's PPO defaults; the other settings are RLlib's.

    Args:
        env_id: a ``jitgym/...`` id (:func:`env_ids`).
        env_config: ``gymnasium.make``'s keywords for the id (``perception``,
            ``max_episode_steps``, ``FollowConfig``'s fields); the env is made once here with
            them first, so a bad value is refused before Ray starts.
        out: the output folder (created; refused when it holds anything unless
            ``overwrite``).
        iterations: ``Algorithm.train()`` calls (>= 1).
        num_env_runners: RLlib env runners (Ray actors, one CPU each) sampling in parallel;
            0 samples in this process.
        train_batch_size: env steps per iteration (``train_batch_size_per_learner``; one
            learner, in this process).
        minibatch_size: steps per SGD minibatch (<= ``train_batch_size``).
        num_epochs: passes over each iteration's batch.
        hidden_sizes: the policy and value networks' hidden layer widths.
        seed: RLlib's seed (``config.debugging(seed=...)``).
        address: the Ray cluster (``host:port``, ``ray://host:port`` or ``auto``); None: the
            Ray connection this process holds, else a new local instance (or ``RAY_ADDRESS``'s
            cluster), shut down at the end.
        overwrite: clear ``out`` first.

    Raises:
        JitGymUserError: an unknown id, a bad number, an env config the env refuses, a
            malformed address, Ray or RLlib not installed, a non-empty ``out`` without
            ``overwrite``.
    """
    ids = env_ids()
    if env_id not in ids:
        raise JitGymUserError(f"env_id must be one of the jitgym ids {ids}, got {env_id!r}")
    if env_config is not None and not isinstance(env_config, Mapping):
        raise JitGymUserError(f"env_config must be a mapping of make's kwargs, got {env_config!r}")
    for name, value, minimum in (
        ("iterations", iterations, 1),
        ("num_env_runners", num_env_runners, 0),
        ("train_batch_size", train_batch_size, 1),
        ("minibatch_size", minibatch_size, 1),
        ("num_epochs", num_epochs, 1),
        ("seed", seed, 0),
    ):
        _check_int(name, value, minimum)
    if minibatch_size > train_batch_size:
        raise JitGymUserError(
            f"minibatch_size {minibatch_size} > train_batch_size {train_batch_size}"
        )
    hidden = list(hidden_sizes) if isinstance(hidden_sizes, Sequence) else None
    if not hidden or not all(isinstance(h, int) and h >= 1 for h in hidden):
        raise JitGymUserError(
            f"hidden_sizes must be a non-empty sequence of ints >= 1, got {hidden_sizes!r}"
        )
    check_backend("ray", address)  # Ray installed, the address well formed
    import_rllib()
    try:  # the env's own check of env_config, here rather than in an env runner
        make_env(env_id, env_config).close()
    except (TypeError, ValueError) as exc:
        shown = dict(env_config or {})
        raise JitGymUserError(f"env_config {shown!r} for {env_id}: {exc}") from None

    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    config = (
        PPOConfig()
        .environment(env_id, env_config=dict(env_config or {}))
        .env_runners(num_env_runners=num_env_runners)
        # One local learner: the module is trained, and its checkpoint written, in this
        # process (on a cluster, too: OUT is on this machine).
        .learners(num_learners=0)
        .training(
            train_batch_size_per_learner=train_batch_size,
            minibatch_size=minibatch_size,
            num_epochs=num_epochs,
        )
        .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=hidden))
        .debugging(seed=seed)
    )
    with (
        OutputFolder(out, overwrite=overwrite, resume_flag=None) as folder,
        ray_connection(address),
    ):
        register()
        algo = config.build_algo()
        try:
            for _ in range(iterations):
                algo.train()
            with atomic_dir(Path(folder) / CHECKPOINT_DIR) as partial:
                algo.save_to_path(partial)
        finally:
            algo.stop()
    return Path(out) / CHECKPOINT_DIR
