"""Trained RLlib policies behind ``reset()`` / ``predict(obs) -> action``.

An RLlib checkpoint of the new API stack (``Algorithm.save_to_path``, what
:func:`jitgym.rllib.train_ppo` writes) holds the trained network as an ``RLModule`` under
``learner_group/learner/rl_module/<module id>/``. :class:`RLlibFollowPolicy` loads that module
only (``RLModule.from_checkpoint``: no algorithm, no env runners, no Ray instance) and acts
deterministically, as RLlib's env runners do with ``explore=False``: the module's
``forward_inference``, the mode of its action distribution (a Gaussian's mean), clipped to
``[-1, 1]``. For the follow env's ``Box(-1, 1, (4,))`` action space that is the action RLlib
would send (with ``normalize_actions`` it unsquashes ``clip(a, -1, 1)``, which is the same
vector for these bounds; without it the env clips the raw one).

What can be loaded (:func:`rllib_checkpoint_in` finds it):

- an algorithm checkpoint folder (it holds ``rllib_checkpoint.json``), or a folder holding one
  as ``checkpoint/`` (the ``out`` of :func:`jitgym.rllib.train_ppo`); its single-agent module
  (``default_policy``, or the only one) is flown. Its env runner's connector pipelines are
  checked first: a pipeline that changes observations or actions (``MeanStdFilter``, frame
  stacking, a custom connector) is refused by name, since the module alone would not see
  what it saw in training;
- an ``RLModule`` folder (``RLModule.save_to_path``; its ``metadata.json`` names a state
  file): it sees the env's raw observations.

Recurrent (stateful) modules are refused. Every checkpoint file is a cloudpickle (the module's
class and constructor arguments, its weights), so loading needs ``trust=True``
(``--trust-files``), and warns (:func:`~jitgym.policies.trust.require_trust`).
RLlib comes with the ``ray`` extra (``pip install -e '.[ray]'``); nothing here imports it
before a checkpoint is loaded.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from jitgym.errors import JitGymUserError
from jitgym.policies.trust import require_trust

__all__ = [
    "CHECKPOINT_DIR",
    "TRUST_KIND",
    "RLlibFollowPolicy",
    "import_rllib",
    "rllib_checkpoint_in",
]

CHECKPOINT_DIR = "checkpoint"
"""The algorithm checkpoint's folder under :func:`jitgym.rllib.train_ppo`'s ``out``."""
TRUST_KIND = "an RLlib checkpoint folder"
"""How :func:`~jitgym.policies.trust.require_trust` names what an RLlib checkpoint is."""
INSTALL_HINT = "pip install -e '.[ray]'"
ALGORITHM_MARKER = "rllib_checkpoint.json"
MODULES_PATH = ("learner_group", "learner", "rl_module")
"""Where an algorithm checkpoint keeps its modules, one folder per module id."""
DEFAULT_MODULE_ID = "default_policy"

# Connector pieces that only move data between the env, the episodes and the module (batching,
# tensors, the action column, the time rank, the vector env's list): anything else in a
# checkpoint's pipelines changes what the module sees or sends, and is refused.
_PLUMBING_CONNECTORS = {
    "env_to_module_connector": {
        "AddObservationsFromEpisodesToBatch",
        "AddTimeDimToBatchAndZeroPad",
        "AddStatesFromEpisodesToBatch",
        "AgentToModuleMapping",
        "BatchIndividualItems",
        "NumpyToTensor",
    },
    "module_to_env_connector": {
        "GetActions",
        "TensorToNumpy",
        "UnBatchToIndividualItems",
        "ModuleToAgentUnmapping",
        "RemoveSingleTsTimeRankFromBatch",
        "NormalizeAndClipActions",
        "ListifyDataForVectorEnv",
    },
}


def import_rllib():
    """RLlib's ``RLModule`` class, or :class:`JitGymUserError` naming the install command (the
    ``ray`` extra holds RLlib's run-time dependencies: ``dm_tree``, ``lz4``, ``ormsgpack``)."""
    try:
        from ray.rllib.core.rl_module.rl_module import RLModule
    except ImportError as exc:
        raise JitGymUserError(
            f"RLlib policies need RLlib, which does not import here ({exc}): {INSTALL_HINT}"
        ) from None
    return RLModule


def _is_module_folder(folder: Path) -> bool:
    """``folder`` is an RLModule (or MultiRLModule) checkpoint: a ``metadata.json`` naming a
    state file and a constructor file, both present."""
    try:
        meta = json.loads((folder / "metadata.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    if not (isinstance(meta, dict) and isinstance(meta.get("state_file"), str)):
        return False
    states = [folder / f"{meta['state_file']}.{ext}" for ext in ("pkl", "msgpack", "msgpck")]
    ctor = folder / str(meta.get("class_and_ctor_args_file", "class_and_ctor_args.pkl"))
    return ctor.is_file() and any(p.is_file() for p in states)


def rllib_checkpoint_in(folder: str | Path) -> Path | None:
    """The RLlib checkpoint ``folder`` names: itself (an algorithm checkpoint or an RLModule
    folder), its ``checkpoint/`` (an algorithm checkpoint), else None. Reads JSON only."""
    folder = Path(folder)
    if (folder / ALGORITHM_MARKER).is_file() or _is_module_folder(folder):
        return folder
    if (folder / CHECKPOINT_DIR / ALGORITHM_MARKER).is_file():
        return folder / CHECKPOINT_DIR
    return None


def _module_folder(checkpoint: Path) -> Path:
    """The single-agent module's folder of ``checkpoint`` (an algorithm checkpoint, a
    MultiRLModule folder or an RLModule folder)."""
    folder = checkpoint
    if (checkpoint / ALGORITHM_MARKER).is_file():
        folder = checkpoint.joinpath(*MODULES_PATH)
        if not _is_module_folder(folder):
            raise JitGymUserError(
                f"RLlib checkpoint {checkpoint} has no modules under {'/'.join(MODULES_PATH)} "
                "(an algorithm checkpoint of RLlib's new API stack holds them there)"
            )
    modules = sorted(p.name for p in folder.iterdir() if p.is_dir() and _is_module_folder(p))
    if not modules:
        return folder  # an RLModule folder
    if DEFAULT_MODULE_ID in modules:
        return folder / DEFAULT_MODULE_ID
    if len(modules) == 1:
        return folder / modules[0]
    raise JitGymUserError(
        f"RLlib checkpoint {checkpoint} holds modules {modules} and none is "
        f"{DEFAULT_MODULE_ID!r}: the follow env has one agent; give one module's folder, "
        f"{folder}/<module id>"
    )


def _changing_connectors(checkpoint: Path) -> list[str]:
    """The connectors of an algorithm checkpoint's env-runner pipelines that are not plumbing
    (:data:`_PLUMBING_CONNECTORS`), as ``pipeline: class`` (unpickles the pipelines' files)."""
    import ray.cloudpickle as pickle

    found = []
    for pipeline, plumbing in _PLUMBING_CONNECTORS.items():
        path = checkpoint / "env_runner" / pipeline / "class_and_ctor_args.pkl"
        if not path.is_file():
            continue
        with path.open("rb") as f:
            ctor = pickle.load(f)
        try:
            pieces = ctor["ctor_args_and_kwargs"][1].get("connectors") or []
            names = [piece[0].__name__ for piece in pieces]
        except (KeyError, IndexError, TypeError, AttributeError) as exc:
            raise JitGymUserError(
                f"{path} is not an RLlib connector pipeline this loader reads ({exc!r})"
            ) from None
        found += [f"{pipeline}: {name}" for name in names if name not in plumbing]
    return found


class RLlibFollowPolicy:
    """An RLlib ``RLModule`` behind the shared ``reset()`` / ``predict(obs) -> action``
    interface (deterministic actions, float32 in ``[-1, 1]``; module docstring)."""

    def __init__(self, module, name: str = "rllib", meta: dict | None = None) -> None:
        import torch
        from gymnasium import spaces

        self.module = module
        self.name = name
        self.meta = dict(meta or {})
        action_space = module.action_space
        if not (
            isinstance(action_space, spaces.Box)
            and action_space.shape == (4,)
            and np.all(action_space.low == -1.0)
            and np.all(action_space.high == 1.0)
        ):
            raise JitGymUserError(
                f"RLlib policy {name!r} acts in {action_space}, not the follow env's "
                "Box(-1.0, 1.0, (4,), float32)"
            )
        if module.is_stateful():
            raise JitGymUserError(
                f"RLlib policy {name!r} is a recurrent (stateful) module; the RLlib adapter "
                "flies feed-forward modules only"
            )
        self.observation_shape = tuple(module.observation_space.shape)
        self._torch = torch
        if hasattr(module, "eval"):
            module.eval()

    @classmethod
    def from_checkpoint(
        cls, path: str | Path, *, trust: bool = False, env=None, name: str | None = None
    ) -> RLlibFollowPolicy:
        """The module of the RLlib checkpoint at ``path`` (module docstring: what ``path``
        may be). ``env``, when given, must have the module's observation shape.

        Raises:
            UntrustedFileError: ``trust`` is false (nothing of the checkpoint is read).
            JitGymUserError: not an RLlib checkpoint, RLlib not installed, pipelines that
                change observations or actions, a module for another action space, a
                recurrent module, or one for another observation shape than ``env``'s.
        """
        path = Path(path)
        checkpoint = rllib_checkpoint_in(path)
        if checkpoint is None:
            raise JitGymUserError(
                f"{path} is not an RLlib checkpoint: no {ALGORITHM_MARKER} (an algorithm "
                "checkpoint), no RLModule metadata.json and no "
                f"{CHECKPOINT_DIR}/{ALGORITHM_MARKER}"
            )
        require_trust(checkpoint, trust, kind=TRUST_KIND)
        rl_module = import_rllib()
        if (checkpoint / ALGORITHM_MARKER).is_file():
            changing = _changing_connectors(checkpoint)
            if changing:
                raise JitGymUserError(
                    f"RLlib checkpoint {checkpoint} transforms observations or actions in its "
                    f"env runner ({', '.join(changing)}); the adapter feeds the module the "
                    "env's raw observation and sends its action as it is, so it would not act "
                    "as in training: train without them, or give the module's folder to fly it "
                    "on raw observations"
                )
        folder = _module_folder(checkpoint)
        module = rl_module.from_checkpoint(folder)
        policy = cls(module, name or path.name, {"source": str(folder)})
        if env is not None and tuple(env.observation_space.shape) != policy.observation_shape:
            raise JitGymUserError(
                f"RLlib policy {policy.name!r} reads observations of shape "
                f"{policy.observation_shape}, the env gives {env.observation_space.shape} "
                "(another lidar_sectors or observation layout than in training?)"
            )
        return policy

    def reset(self) -> None:
        """Start a new episode (a feed-forward module keeps nothing between steps)."""

    def predict(self, obs: np.ndarray) -> np.ndarray:
        """The deterministic action for one observation: ``(4,)`` float32 in ``[-1, 1]``."""
        from ray.rllib.core.columns import Columns

        torch = self._torch
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape != self.observation_shape:
            raise ValueError(
                f"observation of shape {obs.shape}; policy {self.name!r} takes "
                f"{self.observation_shape}"
            )
        with torch.no_grad():
            out: dict[str, Any] = self.module.forward_inference(
                {Columns.OBS: torch.from_numpy(obs)[None]}
            )
            if Columns.ACTIONS in out:
                action = out[Columns.ACTIONS]
            else:
                dist_cls = self.module.get_inference_action_dist_cls()
                dist = dist_cls.from_logits(out[Columns.ACTION_DIST_INPUTS])
                action = dist.to_deterministic().sample()
        return np.clip(np.asarray(action[0], dtype=np.float32), -1.0, 1.0)
