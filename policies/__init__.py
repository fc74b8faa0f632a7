"""Follow policies users compare: scripted pursuit, the planner baseline, trained SB3 policies.

``load_policy(name, env)`` returns an object with ``reset()`` and ``predict(obs) -> action``.
"""

from __future__ import annotations


def policy_names() -> list[str]:
    return ["pursuit"]


def load_policy(name: str, env=None, **kwargs):
    """Policy ``name`` configured for ``env`` (its observation layout and action limits)."""
    if name == "pursuit":
        from policies.pursuit import PursuitPolicy

        return PursuitPolicy.for_env(env, **kwargs) if env is not None else PursuitPolicy(**kwargs)
    raise ValueError(f"unknown policy {name!r}; valid: {policy_names()}")
