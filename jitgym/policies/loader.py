"""``load_policy(spec, env)``: what a policy may be given as, and how each is loaded.

A ``spec`` is one of (checked in this order):

1. a **scripted name**: ``planner`` (the baseline; needs the env), ``pursuit``;
2. a **shipped name**: a folder of the repository's ``policies/`` (``ppo-follow``, ...),
   never a folder of the working directory: a name without a path separator is never a path;
3. a **path** (it holds ``/``, starts with ``.`` or ``~``, or ends in ``.zip``):
   - a policy folder in the safe format (``policy.json``, what :func:`export_policy` and
     ``train_rl.py`` write);
   - a ``train_rl.py`` run folder (its ``final/`` is loaded; a run without ``final/`` loads
     its newest checkpoint, a raw SB3 ``.zip``: trusted only, with the frame stacking of the
     run's ``settings.json``);
   - an SB3 / sb3-contrib ``.zip`` (``model.save(...)``), with its ``VecNormalize`` statistics
     from ``vecnormalize=`` or found beside it
     (:func:`~jitgym.policies.sb3.vecnormalize_beside`). It unpickles, so it loads only with
     ``trust=True`` (``--trust-files``) and warns, naming the file;
   - an RLlib checkpoint: an algorithm checkpoint folder, a folder holding one as
     ``checkpoint/`` (:func:`jitgym.rllib.train_ppo`'s), or an ``RLModule`` folder
     (:mod:`jitgym.policies.rllib_policy`). It unpickles: ``trust=True`` only, as a ``.zip``;
4. ``module:callable``: a function ``obs -> action``, or a class with ``predict(obs)`` (and
   optionally ``reset()``), constructed with the env when its constructor takes an argument.
   The module is imported as Python would, the working directory searched last.

Anything else raises :class:`~jitgym.errors.JitGymUserError` (a ``ValueError``) with one line
listing what is accepted.
"""

from __future__ import annotations

import importlib
import inspect
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from jitgym.errors import JitGymUserError
from jitgym.policies.trust import require_trust

__all__ = [
    "CallablePolicy",
    "ResolvedPolicy",
    "check_policy",
    "load_policy",
    "policy_names",
    "resolve_policy",
    "shipped_dir",
]

SCRIPTED = ("planner", "pursuit")
_MODULE_SPEC = re.compile(r"[A-Za-z_][\w.]*:[A-Za-z_][\w.]*")


def shipped_dir() -> Path:
    """The folder of the shipped policy artefacts: the repository's top-level ``policies/`` in a
    checkout (an editable install), ``<prefix>/share/jitgym/policies`` in an installed wheel."""
    checkout = Path(__file__).resolve().parents[2]
    if (checkout / "pyproject.toml").is_file() and (checkout / "policies").is_dir():
        return checkout / "policies"
    return Path(sys.prefix) / "share" / "jitgym" / "policies"


def _shipped() -> dict[str, Path]:
    root = shipped_dir()
    if not root.is_dir():
        return {}
    return {p.name: p for p in sorted(root.iterdir()) if (p / "policy.json").is_file()}


def policy_names() -> list[str]:
    """The scripted and baseline policies plus the policies shipped under ``policies/``."""
    return [*SCRIPTED, *_shipped()]


def _accepted() -> str:
    return (
        f"give a shipped name ({', '.join(policy_names())}), a path to a policy folder, a "
        "train_rl.py run folder or its final/, a path to an SB3 / sb3-contrib .zip or an "
        "RLlib checkpoint (with trust=True / --trust-files), or module:callable"
    )


@dataclass(frozen=True)
class ResolvedPolicy:
    """What a spec names: ``kind`` (``scripted``, ``folder``, ``zip``, ``rllib`` or
    ``callable``) and ``target`` (the name, the folder or file, or ``module:callable``)."""

    kind: str
    target: str
    needs_trust: bool = False
    """Loading it unpickles (a raw SB3 ``.zip``, an earlier model.zip policy folder, an RLlib
    checkpoint)."""


def _looks_like_path(spec: str) -> bool:
    return (
        "/" in spec
        or os.sep in spec
        or spec.startswith((".", "~"))
        or spec.lower().endswith((".zip", ".pkl"))
    )


def resolve_policy(spec: str) -> ResolvedPolicy:
    """What ``spec`` names (module docstring), without loading it.

    Raises:
        JitGymUserError: ``spec`` is none of the accepted forms, or a path to nothing loadable.
    """
    from jitgym.policies.rllib_policy import rllib_checkpoint_in
    from jitgym.policies.sb3 import is_safe_folder

    if not isinstance(spec, str) or not spec:
        raise JitGymUserError(f"unknown policy {spec!r}: {_accepted()}")
    if spec in SCRIPTED:
        return ResolvedPolicy("scripted", spec)
    shipped = _shipped()
    if spec in shipped:
        folder = shipped[spec]
        return ResolvedPolicy("folder", str(folder), needs_trust=not is_safe_folder(folder))
    if _looks_like_path(spec):
        path = Path(spec).expanduser()
        if path.is_file() and path.suffix.lower() == ".zip":
            return ResolvedPolicy("zip", str(path), needs_trust=True)
        if path.is_file() and path.suffix.lower() == ".pkl":
            raise JitGymUserError(
                f"{spec} is a .pkl (VecNormalize statistics), not a policy: give the model's "
                ".zip (the statistics are found beside it)"
            )
        if path.is_dir():
            for folder in (path, path / "final"):
                if (folder / "policy.json").is_file():
                    return ResolvedPolicy(
                        "folder", str(folder), needs_trust=not is_safe_folder(folder)
                    )
            newest = _newest_checkpoint(path / "checkpoints")
            if newest is not None:
                return ResolvedPolicy("zip", str(newest), needs_trust=True)
            rllib = rllib_checkpoint_in(path)
            if rllib is not None:
                return ResolvedPolicy("rllib", str(rllib), needs_trust=True)
            raise JitGymUserError(
                f"policy folder {spec} holds no policy.json, no final/, no checkpoints/ and no "
                f"RLlib checkpoint: {_accepted()}"
            )
        raise JitGymUserError(f"unknown policy {spec!r}: no such file or folder; {_accepted()}")
    if _MODULE_SPEC.fullmatch(spec):
        return ResolvedPolicy("callable", spec)
    here = Path(spec).exists()
    hint = f" (to load ./{spec} from this folder, give it as a path: ./{spec})" if here else ""
    raise JitGymUserError(f"unknown policy {spec!r}{hint}: {_accepted()}")


def check_policy(spec: str, trust: bool = False) -> ResolvedPolicy:
    """:func:`resolve_policy`, refusing (before any loading) a spec that would unpickle
    unless ``trust``, and importing a ``module:callable``'s module to check it is there."""
    resolved = resolve_policy(spec)
    if resolved.needs_trust and not trust:
        target = Path(resolved.target)
        if resolved.kind == "rllib":
            from jitgym.policies.rllib_policy import TRUST_KIND

            require_trust(target, trust, kind=TRUST_KIND)
        else:
            require_trust(target / "model.zip" if target.is_dir() else target, trust)
    if resolved.kind == "rllib":
        from jitgym.policies.rllib_policy import import_rllib

        import_rllib()  # RLlib missing: one line naming the install command, before any episode
    if resolved.kind == "callable":
        _import_callable(resolved.target)
    return resolved


def load_policy(
    spec: str,
    env=None,
    *,
    trust: bool = False,
    vecnormalize: str | Path | None = None,
    algo: str | None = None,
    frame_stack: int | None = None,
    **kwargs: Any,
):
    """The policy ``spec`` names (module docstring), configured for ``env``: an object with
    ``reset()`` and ``predict(obs) -> action`` (and ``name``).

    Args:
        spec: a scripted or shipped name, a path, or ``module:callable``.
        env: the env the policy flies (``planner`` needs it; classes given as
            ``module:callable`` get it when their constructor takes an argument).
        trust: allow loading files that unpickle (a raw SB3 ``.zip``, a ``VecNormalize``
            ``.pkl``, an RLlib checkpoint); each is named in an
            :class:`~jitgym.policies.trust.UnsafeFileWarning`.
        vecnormalize: a raw ``.zip``'s normalisation statistics (``.pkl`` or ``.npz``),
            when they are not beside it under a usual name.
        algo: a raw ``.zip``'s algorithm (``ppo``, ``sac``, ``recurrentppo``, ...) when the
            file does not tell.
        frame_stack: a raw ``.zip``'s number of observations ``VecFrameStack`` stacked in
            training (default: the ``settings.json`` of the ``train_rl.py`` run whose
            ``checkpoints/`` holds it, else 1). Policy folders record their own.
        kwargs: the scripted policies' options (``PursuitPolicy`` / ``PlannerPolicy``).

    Raises:
        JitGymUserError: an unknown spec (one line listing what is accepted), a file that
            would unpickle without ``trust``, or a broken policy folder.
    """
    resolved = check_policy(spec, trust)
    if resolved.kind == "scripted":
        return _scripted(spec, env, **kwargs)
    from jitgym.policies.sb3 import SB3FollowPolicy

    label = Path(spec).name if _looks_like_path(spec) else spec
    if resolved.kind == "folder":
        return SB3FollowPolicy.from_folder(resolved.target, name=label, trust=trust)
    if resolved.kind == "zip":
        target = Path(resolved.target)
        return SB3FollowPolicy.from_zip(
            target, trust=trust, vecnormalize=vecnormalize, algo=algo, name=label,
            frame_stack=_run_frame_stack(target) if frame_stack is None else frame_stack,
        )  # fmt: skip
    if resolved.kind == "rllib":
        from jitgym.policies.rllib_policy import RLlibFollowPolicy

        return RLlibFollowPolicy.from_checkpoint(resolved.target, trust=trust, env=env, name=label)
    return _from_callable(resolved.target, env)


def _scripted(name: str, env, **kwargs: Any):
    if name == "pursuit":
        from jitgym.policies.pursuit import PursuitPolicy

        return PursuitPolicy.for_env(env, **kwargs) if env is not None else PursuitPolicy(**kwargs)
    if env is None:
        raise JitGymUserError(
            "policy 'planner' reads the env's sensor accessor every step: "
            "pass the env, load_policy('planner', env)"
        )
    from jitgym.policies.planner import PlannerPolicy

    return PlannerPolicy.for_env(env, **kwargs)


def _run_frame_stack(model_zip: Path) -> int:
    """The ``frame_stack`` of the ``train_rl.py`` run whose ``checkpoints/`` holds
    ``model_zip`` (its ``settings.json``), else 1."""
    import json

    settings = model_zip.parent.parent / "settings.json"
    if model_zip.parent.name != "checkpoints" or not settings.is_file():
        return 1
    try:
        return json.loads(settings.read_text(encoding="utf-8")).get("frame_stack", 1)
    except (OSError, ValueError, AttributeError) as exc:
        raise JitGymUserError(f"{settings} is not a train_rl.py settings file ({exc})") from None


def _newest_checkpoint(ckpt_dir: Path) -> Path | None:
    """The newest ``rl_model_<N>_steps.zip`` of a ``train_rl.py`` checkpoints folder."""
    if not ckpt_dir.is_dir():
        return None
    zips = [p for p in ckpt_dir.glob("rl_model_*_steps.zip") if p.stem.split("_")[2].isdigit()]
    return max(zips, key=lambda p: int(p.stem.split("_")[2])) if zips else None


# ---- module:callable -------------------------------------------------------------------------


def _import_callable(target: str):
    module_name, _, attr = target.partition(":")
    added = False
    cwd = os.getcwd()
    try:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name.split(".")[0] or cwd in sys.path:
                raise JitGymUserError(
                    f"policy {target!r}: cannot import {module_name} ({exc})"
                ) from None
            sys.path.append(cwd)  # as `python -m` would find it: the working directory
            added = True
            try:
                module = importlib.import_module(module_name)
            except ModuleNotFoundError as exc2:
                raise JitGymUserError(
                    f"policy {target!r}: no module {module_name} ({exc2}); {_accepted()}"
                ) from None
    finally:
        if added:
            sys.path.remove(cwd)
    obj: Any = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise JitGymUserError(f"policy {target!r}: {module_name} has no {attr}")
        obj = getattr(obj, part)
    if not callable(obj) and not hasattr(obj, "predict"):
        raise JitGymUserError(f"policy {target!r} is neither callable nor has predict(obs)")
    return obj


def _takes_an_argument(cls: type) -> bool:
    try:
        parameters = inspect.signature(cls).parameters.values()
    except (TypeError, ValueError):
        return False
    return any(
        p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD, p.VAR_POSITIONAL) for p in parameters
    )


class CallablePolicy:
    """A function ``obs -> action``, or an object with ``predict(obs)`` (and ``reset()``),
    behind the shared interface; a ``predict`` that returns SB3's ``(action, state)`` is
    taken at its action."""

    def __init__(self, target, name: str) -> None:
        self.target = target
        self.name = name
        self._predict = getattr(target, "predict", target)

    def reset(self) -> None:
        reset = getattr(self.target, "reset", None)
        if callable(reset):
            reset()

    def predict(self, obs: np.ndarray) -> np.ndarray:
        action = self._predict(obs)
        if isinstance(action, tuple):
            action = action[0]
        return np.asarray(action, dtype=np.float32)


def _from_callable(target: str, env) -> CallablePolicy:
    obj = _import_callable(target)
    if isinstance(obj, type):
        obj = obj(env) if env is not None and _takes_an_argument(obj) else obj()
        if not callable(getattr(obj, "predict", None)):
            raise JitGymUserError(f"policy {target!r}: its instances have no predict(obs)")
    return CallablePolicy(obj, target)
