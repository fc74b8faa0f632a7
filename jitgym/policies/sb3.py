"""Trained SB3 / sb3-contrib policies behind ``reset()`` / ``predict(obs) -> action``, and the
safe file format they are shipped and exported in.

The safe format (:func:`export_policy` writes it, :meth:`SB3FollowPolicy.from_folder` reads
it) is a folder of four files, none of which unpickles:

- ``policy.json``: ``"format": "jitgym.policy/1"``, the algorithm, the policy class (one of
  SB3's or sb3-contrib's policy classes, by name) and its constructor arguments as JSON
  (classes such as ``activation_fn`` by name, from ``torch.nn`` / ``torch.optim`` / SB3 only),
  ``frame_stack`` (how many observations SB3's ``VecFrameStack`` stacked in training; 1 when
  none, and when the key is absent), plus what the writer adds (training arguments, steps,
  wall time, steps/s);
- ``policy.pt``: the policy's ``state_dict``, read with ``torch.load(weights_only=True)``;
- ``spaces.npz``: the observation and action spaces' bounds;
- ``obs_norm.npz`` (optional): the ``VecNormalize`` observation statistics (``mean``, ``var``,
  ``clip``, ``epsilon``).

Loading rebuilds the policy class with those arguments and loads the weights into it, so it
acts exactly as the SB3 model did (the same ``policy.predict``). A raw SB3 ``.zip`` and a
``VecNormalize`` ``.pkl`` unpickle and load only with ``trust=True``
(:func:`~jitgym.policies.trust.require_trust`).

Recurrent policies (sb3-contrib ``RecurrentPPO``) keep their LSTM state between ``predict``
calls and start from a zero state after ``reset()``. A policy trained on ``K`` stacked
observations stacks them itself as ``VecFrameStack`` did (:meth:`SB3FollowPolicy.stacked`).
"""

from __future__ import annotations

import importlib
import json
import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from jitgym.errors import JitGymUserError
from jitgym.policies.trust import require_trust

__all__ = [
    "FORMAT",
    "ObsNormalizer",
    "SB3FollowPolicy",
    "algorithm_classes",
    "export_policy",
    "is_safe_folder",
    "vecnormalize_beside",
]

FORMAT = "jitgym.policy/1"
"""``policy.json``'s ``format`` of the safe policy folder."""

# Where classes named in policy.json may come from, and what they must be.
_CLASS_ROOTS = ("stable_baselines3.", "sb3_contrib.", "torch.nn.", "torch.optim.")


@dataclass(frozen=True)
class ObsNormalizer:
    """``VecNormalize``'s observation normalisation: ``clip((obs − μ) / sqrt(σ² + ε), ±clip)``."""

    mean: np.ndarray
    var: np.ndarray
    clip: float
    epsilon: float

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        z = (np.asarray(obs, dtype=np.float64) - self.mean) / np.sqrt(self.var + self.epsilon)
        return np.clip(z, -self.clip, self.clip).astype(np.float32)

    @classmethod
    def from_npz(cls, path: str | Path) -> ObsNormalizer:
        with np.load(Path(path), allow_pickle=False) as stats:
            return cls(
                np.asarray(stats["mean"], dtype=np.float64),
                np.asarray(stats["var"], dtype=np.float64),
                float(stats["clip"]),
                float(stats["epsilon"]),
            )

    @classmethod
    def from_vecnormalize(cls, vec_normalize) -> ObsNormalizer | None:
        """From a ``VecNormalize`` object (None when it does not normalise observations)."""
        if not getattr(vec_normalize, "norm_obs", True):
            return None
        rms = vec_normalize.obs_rms
        if isinstance(rms, dict):
            raise JitGymUserError(
                "VecNormalize statistics of a Dict observation are not supported; "
                "normalise a flat (Box) observation"
            )
        return cls(
            np.asarray(rms.mean, dtype=np.float64),
            np.asarray(rms.var, dtype=np.float64),
            float(vec_normalize.clip_obs),
            float(vec_normalize.epsilon),
        )

    def save(self, path: Path) -> None:
        from jitgym.outputs import atomic_file

        with atomic_file(path) as tmp:
            np.savez(tmp, mean=self.mean, var=self.var, clip=self.clip, epsilon=self.epsilon)


class SB3FollowPolicy:
    """An SB3 policy network (``BasePolicy``) and its observation normaliser behind the shared
    ``reset()`` / ``predict(obs) -> action`` interface (deterministic actions).

    ``frame_stack`` (K): the network reads the last K observations side by side, as SB3's
    ``VecFrameStack`` stacked them in training (under ``VecNormalize``, whose statistics are
    then of the stacked vector); ``predict`` takes one observation and keeps the stack.
    """

    def __init__(
        self,
        policy,
        normalizer: ObsNormalizer | None = None,
        name: str = "sb3",
        meta: dict | None = None,
        frame_stack: int = 1,
    ) -> None:
        self.policy = policy
        self.normalizer = normalizer
        self.name = name
        self.meta = dict(meta or {})
        self.recurrent = hasattr(policy, "lstm_actor")
        self.frame_stack = _check_frame_stack(policy, frame_stack, name)
        self._state: tuple[np.ndarray, ...] | None = None
        self._episode_start = True
        self._stack: np.ndarray | None = None

    # ---- loading ------------------------------------------------------------------------------

    @classmethod
    def from_folder(
        cls, folder: str | Path, name: str | None = None, trust: bool = False
    ) -> SB3FollowPolicy:
        """A policy folder: the safe format (:func:`export_policy`), or, with ``trust``, the
        earlier ``policy.json`` + ``model.zip`` + ``obs_norm.npz`` folder."""
        folder = Path(folder)
        meta_path = folder / "policy.json"
        if not meta_path.exists():
            raise FileNotFoundError(f"{folder} has no policy.json (not a saved JitGym policy)")
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
        name = name or folder.name
        stack = meta.get("frame_stack", 1)
        if meta.get("format") == FORMAT:
            return cls(_build_policy(folder, meta), _normalizer_in(folder), name, meta, stack)
        if (folder / "model.zip").exists():
            policy = _load_zip(folder / "model.zip", trust, meta.get("algo"))
            return cls(policy, _normalizer_in(folder), name, meta, stack)
        raise JitGymUserError(
            f"{meta_path} is neither the safe policy format (format {FORMAT!r}) "
            "nor a policy.json beside a model.zip"
        )

    @classmethod
    def from_zip(
        cls,
        model_zip: str | Path,
        trust: bool = False,
        vecnormalize: str | Path | None = None,
        algo: str | None = None,
        name: str | None = None,
        frame_stack: int = 1,
    ) -> SB3FollowPolicy:
        """A raw SB3 / sb3-contrib ``.zip`` (``model.save(...)``; needs ``trust``) and its
        ``VecNormalize`` statistics: ``vecnormalize`` (a ``.pkl``, which needs ``trust``
        too, or an ``obs_norm.npz``), else :func:`vecnormalize_beside` (none: the model
        sees raw observations). ``algo`` (``ppo``, ``recurrentppo``, ...) overrides the
        algorithm read from the file. ``frame_stack``: the observations ``VecFrameStack``
        stacked in training (the file does not record it)."""
        model_zip = Path(model_zip)
        if not model_zip.is_file():
            raise JitGymUserError(f"policy file {model_zip} does not exist")
        policy = _load_zip(model_zip, trust, algo)
        stats = Path(vecnormalize) if vecnormalize is not None else vecnormalize_beside(model_zip)
        normalizer = None if stats is None else _load_normalizer(stats, trust)
        meta = {"algo": algo or _algo_of_zip(model_zip), "source": str(model_zip)}
        if stats is not None:
            meta["vecnormalize"] = str(stats)
        return cls(policy, normalizer, name or model_zip.stem, meta, frame_stack)

    # ---- the policy interface -----------------------------------------------------------------

    def reset(self) -> None:
        """Start a new episode: a recurrent policy's state goes back to zero, the stack of
        observations is emptied."""
        self._state = None
        self._episode_start = True
        self._stack = None

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """``VecNormalize``'s observation normalisation (of the stacked vector, with frame
        stacking)."""
        if self.normalizer is None:
            return np.asarray(obs, dtype=np.float32)
        return self.normalizer(obs)

    def stacked(self, obs: np.ndarray) -> np.ndarray:
        """The stack after observation ``obs`` (shape (D,)), as ``VecFrameStack`` builds it
        along the last axis: the last K observations oldest first, (K·D,); after ``reset()``
        the stack is zeros, and each observation shifts the others one place towards the front
        and takes the last D values."""
        d = obs.shape[-1]
        if self._stack is None:
            dtype = self.policy.observation_space.dtype
            self._stack = np.zeros((*obs.shape[:-1], self.frame_stack * d), dtype=dtype)
        self._stack = np.roll(self._stack, -d, axis=-1)
        self._stack[..., -d:] = obs
        return self._stack.copy()

    def predict(self, obs: np.ndarray) -> np.ndarray:
        """The deterministic action for one raw observation of the env (shape (D,)): with
        ``frame_stack`` K > 1 it is stacked with the K − 1 before it in this episode, then
        normalised."""
        if self.frame_stack > 1:
            obs = self.stacked(np.asarray(obs, dtype=self.policy.observation_space.dtype))
        z = self.normalize(obs)
        if self.recurrent:
            action, self._state = self.policy.predict(
                z,
                state=self._state,
                episode_start=np.array([self._episode_start]),
                deterministic=True,
            )
            self._episode_start = False
        else:
            action, _ = self.policy.predict(z, deterministic=True)
        return np.asarray(action, dtype=np.float32)


# ---- the safe format --------------------------------------------------------------------------


def is_safe_folder(folder: str | Path) -> bool:
    """Whether ``folder`` holds a safe-format policy (its ``policy.json`` says so)."""
    path = Path(folder) / "policy.json"
    try:
        return json.loads(path.read_text(encoding="utf-8")).get("format") == FORMAT
    except (OSError, ValueError, AttributeError):
        return False


def export_policy(
    model,
    folder: str | Path,
    normalization=None,
    meta: dict | None = None,
    frame_stack: int | None = None,
) -> Path:
    """Write ``model`` (an SB3 / sb3-contrib algorithm, or its ``.policy``) to ``folder`` in the
    safe format (module docstring). ``normalization``: the training ``VecEnv`` (the
    observation statistics of a ``VecNormalize`` in it and the ``n_stack`` of a
    ``VecFrameStack`` in it are kept), a ``VecNormalize``, an :class:`ObsNormalizer`, or
    None. ``frame_stack``: the number of stacked observations (default: the ``VecFrameStack``'s
    in ``normalization``, else 1). ``meta``: more JSON for ``policy.json`` (its keys beside
    ``format``, ``algo``, ``architecture`` and ``frame_stack``). The files are each written
    whole (renamed into place), ``policy.json`` last.

    Raises:
        JitGymUserError: an argument that cannot be written as JSON, or a ``frame_stack``
            that does not fit the policy's observation size.
    """
    import torch

    from jitgym.outputs import write_text_atomic

    policy = getattr(model, "policy", model)
    normalizer, wrapped_stack = _observation_pipeline(normalization)
    frame_stack = wrapped_stack if frame_stack is None else frame_stack
    frame_stack = _check_frame_stack(policy, frame_stack, str(folder))
    algo = type(model).__name__.lower() if policy is not model else None
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    params = dict(policy._get_constructor_parameters())
    if hasattr(policy, "lstm_actor"):  # sb3-contrib leaves the LSTM's arguments out of those
        params.update(
            lstm_hidden_size=policy.lstm_actor.hidden_size,
            n_lstm_layers=policy.lstm_actor.num_layers,
            shared_lstm=policy.shared_lstm,
            enable_critic_lstm=policy.enable_critic_lstm,
            lstm_kwargs=policy.lstm_kwargs,
        )
    arrays: dict[str, np.ndarray] = {}
    kwargs = {
        key: _encode(key, value, arrays) for key, value in params.items() if key != "lr_schedule"
    }
    from jitgym.outputs import atomic_file

    with atomic_file(folder / "policy.pt") as tmp:
        torch.save({k: v.detach().cpu() for k, v in policy.state_dict().items()}, tmp)
    with atomic_file(folder / "spaces.npz") as tmp:
        np.savez(tmp, **arrays)
    if normalizer is not None:
        normalizer.save(folder / "obs_norm.npz")
    elif (folder / "obs_norm.npz").exists():
        (folder / "obs_norm.npz").unlink()  # a stale one would normalise a model that does not
    cls = type(policy)
    doc = {
        "format": FORMAT,
        "algo": algo or (meta or {}).get("algo", ""),
        "architecture": {"policy_class": f"{cls.__module__}.{cls.__qualname__}", "kwargs": kwargs},
        "normalization": "obs_norm.npz" if normalizer is not None else None,
        "frame_stack": frame_stack,
        **{
            k: v
            for k, v in (meta or {}).items()
            if k not in ("format", "architecture", "frame_stack")
        },
    }
    write_text_atomic(folder / "policy.json", json.dumps(doc, indent=2) + "\n")
    return folder


def _observation_pipeline(normalization) -> tuple[ObsNormalizer | None, int]:
    """The observation statistics and the number of stacked observations of
    ``export_policy``'s ``normalization``: a ``VecEnv`` chain, a ``VecNormalize``, an
    :class:`ObsNormalizer`, something with ``VecNormalize``'s attributes, or None."""
    if normalization is None or isinstance(normalization, ObsNormalizer):
        return normalization, 1
    from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecFrameStack, VecNormalize

    if not isinstance(normalization, VecEnv):  # VecNormalize's attributes, duck-typed
        return ObsNormalizer.from_vecnormalize(normalization), 1
    normalizer, stack = None, 1
    venv = normalization
    while isinstance(venv, VecEnvWrapper):
        if isinstance(venv, VecNormalize) and normalizer is None:
            normalizer = ObsNormalizer.from_vecnormalize(venv)
        if isinstance(venv, VecFrameStack):
            stack = int(venv.stacked_obs.n_stack)
        venv = vars(venv).get("venv")  # an unpickled VecNormalize has none
    return normalizer, stack


def _check_frame_stack(policy, frame_stack, where: str) -> int:
    """``frame_stack`` as an int ≥ 1 that divides the policy's observation size."""
    if (
        isinstance(frame_stack, bool)
        or not isinstance(frame_stack, (int, np.integer))
        or frame_stack < 1
    ):
        raise JitGymUserError(f"{where}: frame_stack must be an int >= 1, got {frame_stack!r}")
    shape = getattr(policy.observation_space, "shape", None)
    if frame_stack > 1 and shape and shape[-1] % frame_stack:
        raise JitGymUserError(
            f"{where}: frame_stack {frame_stack} does not divide the policy's observation "
            f"size {shape[-1]}"
        )
    return int(frame_stack)


def _encode(key: str, value: Any, arrays: dict[str, np.ndarray]) -> Any:
    """A constructor argument as JSON; spaces' bounds go to ``arrays`` (``spaces.npz``)."""
    from gymnasium import spaces

    if isinstance(value, spaces.Box):
        arrays[f"{key}.low"] = np.asarray(value.low)
        arrays[f"{key}.high"] = np.asarray(value.high)
        return {"space": "Box", "shape": list(value.shape), "dtype": str(value.dtype)}
    if isinstance(value, spaces.Dict):
        return {
            "space": "Dict",
            "spaces": {k: _encode(f"{key}.{k}", v, arrays) for k, v in value.spaces.items()},
        }
    if isinstance(value, type):
        name = f"{value.__module__}.{value.__qualname__}"
        if not name.startswith(_CLASS_ROOTS):
            raise JitGymUserError(
                f"policy argument {key}={name} is not a torch or SB3 class: "
                "the safe format names classes from those only"
            )
        return {"class": name}
    if isinstance(value, dict):
        return {"dict": {str(k): _encode(f"{key}.{k}", v, arrays) for k, v in value.items()}}
    if isinstance(value, (list, tuple)):
        return [_encode(key, v, arrays) for v in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, np.generic):
        return value.item()
    raise JitGymUserError(
        f"policy argument {key}={value!r} ({type(value).__name__}) cannot be written as JSON"
    )


def _decode(key: str, value: Any, arrays) -> Any:
    from gymnasium import spaces

    if isinstance(value, dict):
        if value.get("space") == "Box":
            return spaces.Box(
                low=arrays[f"{key}.low"], high=arrays[f"{key}.high"], dtype=np.dtype(value["dtype"])
            )
        if value.get("space") == "Dict":
            return spaces.Dict(
                {k: _decode(f"{key}.{k}", v, arrays) for k, v in value["spaces"].items()}
            )
        if "class" in value:
            return _named_class(value["class"])
        if "dict" in value:
            return {k: _decode(f"{key}.{k}", v, arrays) for k, v in value["dict"].items()}
        raise JitGymUserError(f"policy.json: argument {key} has an unknown encoding {value!r}")
    if isinstance(value, list):
        return [_decode(key, v, arrays) for v in value]
    return value


def _named_class(name: str) -> type:
    """A class named in ``policy.json``: from torch.nn, torch.optim, SB3 or sb3-contrib only,
    and a module, optimiser, features extractor or policy class."""
    import torch
    from stable_baselines3.common.policies import BasePolicy
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    if not name.startswith(_CLASS_ROOTS):
        raise JitGymUserError(f"policy.json names class {name!r}, not one of torch's or SB3's")
    module_name, _, attr = name.rpartition(".")
    try:
        obj = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        raise JitGymUserError(
            f"policy.json names class {name!r}, which is not there ({exc})"
        ) from None
    allowed = (torch.nn.Module, torch.optim.Optimizer, BaseFeaturesExtractor, BasePolicy)
    if not (isinstance(obj, type) and issubclass(obj, allowed)):
        raise JitGymUserError(f"policy.json names {name!r}, not a module or policy class")
    return obj


def _build_policy(folder: Path, meta: dict):
    import torch
    from stable_baselines3.common.policies import BasePolicy

    arch = meta["architecture"]
    cls = _named_class(arch["policy_class"])
    if not issubclass(cls, BasePolicy):
        raise JitGymUserError(f"{folder}/policy.json: {arch['policy_class']} is not a policy class")
    with np.load(folder / "spaces.npz", allow_pickle=False) as spaces_npz:
        arrays = {k: spaces_npz[k] for k in spaces_npz.files}
    kwargs = {k: _decode(k, v, arrays) for k, v in arch["kwargs"].items()}
    policy = cls(lr_schedule=lambda _: 0.0, **kwargs)
    try:
        state = torch.load(folder / "policy.pt", map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise JitGymUserError(
            f"{folder / 'policy.pt'} is not a weights-only state dict (refused: {first})"
        ) from None
    policy.load_state_dict(state)
    policy.set_training_mode(False)
    return policy


def _normalizer_in(folder: Path) -> ObsNormalizer | None:
    path = folder / "obs_norm.npz"
    return ObsNormalizer.from_npz(path) if path.exists() else None


# ---- raw SB3 files (trusted only) --------------------------------------------------------------


def algorithm_classes() -> dict[str, type]:
    """SB3's and sb3-contrib's algorithm classes by lower-case name (``ppo``, ``a2c``, ``sac``,
    ``td3``, ``ddpg``, ``recurrentppo``, ``tqc``, ``trpo``, ``ars``, ``crossq``)."""
    from stable_baselines3 import A2C, DDPG, PPO, SAC, TD3

    algos: dict[str, type] = {"ppo": PPO, "a2c": A2C, "sac": SAC, "td3": TD3, "ddpg": DDPG}
    try:
        import sb3_contrib
    except ImportError:  # pragma: no cover - sb3-contrib is a dependency
        return algos
    for name in ("RecurrentPPO", "TQC", "TRPO", "ARS", "CrossQ"):
        if hasattr(sb3_contrib, name):
            algos[name.lower()] = getattr(sb3_contrib, name)
    return algos


def sb3_zip_data(model_zip: Path) -> dict:
    """The ``data`` JSON of an SB3 ``.zip`` (read as JSON, nothing unpickled).

    Raises:
        JitGymUserError: the file is not an SB3 model ``.zip``.
    """
    try:
        with zipfile.ZipFile(model_zip) as archive:
            return json.loads(archive.read("data"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        raise JitGymUserError(f"{model_zip} is not an SB3 model .zip ({exc})") from None


def _algo_of_zip(model_zip: Path) -> str:
    """The algorithm of an SB3 ``.zip`` from its ``data`` JSON (:func:`sb3_zip_data`): the
    policy class's module, and the hyperparameters PPO / A2C / TRPO keep."""
    data = sb3_zip_data(model_zip)
    module = str((data.get("policy_class") or {}).get("__module__", ""))
    by_module = {
        "sb3_contrib.common.recurrent.policies": "recurrentppo",
        "sb3_contrib.tqc.policies": "tqc",
        "sb3_contrib.ars.policies": "ars",
        "sb3_contrib.crossq.policies": "crossq",
        "stable_baselines3.sac.policies": "sac",
        "stable_baselines3.td3.policies": "td3",
    }
    if module in by_module:
        return by_module[module]
    if module == "stable_baselines3.common.policies":
        if "cg_max_steps" in data:
            return "trpo"
        return "ppo" if "clip_range" in data else "a2c"
    raise JitGymUserError(
        f"{model_zip}: cannot tell its algorithm from policy class module {module!r}; "
        f"pass algo= (one of {sorted(algorithm_classes())})"
    )


def _load_zip(model_zip: Path, trust: bool, algo: str | None = None):
    """The ``BasePolicy`` of a raw SB3 ``.zip`` (unpickles: ``trust`` required)."""
    require_trust(model_zip, trust)
    algos = algorithm_classes()
    name = (algo or _algo_of_zip(model_zip)).lower()
    if name not in algos:
        raise JitGymUserError(f"unknown algo {name!r} for {model_zip}; one of {sorted(algos)}")
    model = algos[name].load(model_zip, device="cpu")
    model.policy.set_training_mode(False)
    return model.policy


def _load_normalizer(path: Path, trust: bool) -> ObsNormalizer | None:
    """Observation statistics: an ``obs_norm.npz``, or (``trust``) a ``VecNormalize`` ``.pkl``."""
    if path.suffix.lower() == ".npz":
        return ObsNormalizer.from_npz(path)
    if not path.is_file():
        raise JitGymUserError(f"VecNormalize statistics {path} do not exist")
    require_trust(path, trust)
    with open(path, "rb") as handle:
        return ObsNormalizer.from_vecnormalize(pickle.load(handle))


def vecnormalize_beside(model_zip: str | Path) -> Path | None:
    """The ``VecNormalize`` statistics that go with ``model_zip``, found beside it (first that
    exists): ``CheckpointCallback``'s ``rl_model_vecnormalize_<N>_steps.pkl`` for an
    ``rl_model_<N>_steps.zip``; ``<stem>_vecnormalize.pkl``; ``vecnormalize.pkl``;
    ``vec_normalize.pkl``; ``obs_norm.npz``."""
    model_zip = Path(model_zip)
    names = []
    parts = model_zip.stem.split("_")
    if len(parts) == 4 and parts[:2] == ["rl", "model"] and parts[2].isdigit():
        names.append(f"rl_model_vecnormalize_{parts[2]}_steps.pkl")
    names += [f"{model_zip.stem}_vecnormalize.pkl", "vecnormalize.pkl", "vec_normalize.pkl"]
    names.append("obs_norm.npz")
    for name in names:
        if (model_zip.parent / name).is_file():
            return model_zip.parent / name
    return None
