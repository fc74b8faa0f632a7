"""Perception backends: what turns a frame into tracks, behind one interface and a name registry.

A backend is reset with a seed at every episode start and then called once per control step with
a :class:`~jitgym.types.Frame`. It returns :class:`~jitgym.types.Track` objects (id, box, score);
ids belong to the backend instance.

This module is the registry: it maps names to factories and imports a backend's module only
when that backend is made; the backends import nothing from it.

Registered names: ``oracle`` (ground truth with configurable misses, box noise and identity
swaps; needs no rendered image), ``jittrack`` and ``motr-baseline`` (the frozen trackers,
which need the RGB frame), ``jittrack-pem`` and ``motr-baseline-pem`` (their fitted
perception-error models, image-free) and ``pem`` (a user's fitted model:
``perception_kwargs={"path": FILE}``).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Protocol

from jitgym.types import Frame, Track


class PerceptionBackend(Protocol):
    needs_image: bool

    def reset(self, seed: int) -> None: ...

    def update(self, frame: Frame) -> list[Track]: ...


_REGISTRY: dict[str, Callable[..., PerceptionBackend]] = {}


def register_backend(name: str, factory: Callable[..., PerceptionBackend]) -> None:
    _REGISTRY[name] = factory


def backend_names() -> list[str]:
    _load_builtin()
    return sorted(_REGISTRY)


def make_backend(name: str, **kwargs) -> PerceptionBackend:
    """Construct backend ``name`` with its keyword arguments. Names a backend does not take
    (its ``accepted_kwargs`` when it has them, else its signature) raise ValueError."""
    _load_builtin()
    if name not in _REGISTRY:
        raise ValueError(f"unknown perception backend {name!r}; valid: {sorted(_REGISTRY)}")
    factory = _REGISTRY[name]
    accepted = getattr(factory, "accepted_kwargs", None) or _keyword_names(factory)
    unknown = sorted(set(kwargs) - accepted) if accepted is not None else []
    if unknown:
        raise ValueError(
            f"perception backend {name!r} takes no perception_kwargs {unknown}; it accepts "
            f"{sorted(accepted)}"
        )
    return factory(**kwargs)


def _keyword_names(fn: Callable[..., object]) -> set[str] | None:
    """Keyword parameters of ``fn`` (None when it takes ``**kwargs``, i.e. anything)."""
    params = inspect.signature(fn).parameters.values()
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params):
        return None
    kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    return {p.name for p in params if p.kind in kinds and p.name != "self"}


def _load_builtin() -> None:
    if "oracle" not in _REGISTRY:
        from jitgym.perception.oracle import OracleBackend

        register_backend("oracle", OracleBackend)
    for name in ("jittrack", "motr-baseline"):
        if name not in _REGISTRY:
            register_backend(name, _tracker_factory(name))
    if "pem" not in _REGISTRY:
        from jitgym.perception.pem.backend import SHIPPED_PEMS, PemBackend, shipped_pem_factory

        register_backend("pem", PemBackend)
        for name in SHIPPED_PEMS:
            register_backend(f"{name}-pem", shipped_pem_factory(name))


def _tracker_factory(name: str) -> Callable[..., PerceptionBackend]:
    def factory(
        threads: int | None = None, backend: str = "auto", rule: str = "shipped"
    ) -> PerceptionBackend:
        from jitgym.perception.tracker_backend import TrackerBackend

        return TrackerBackend(name, threads=threads, backend=backend, rule=rule)

    return factory
