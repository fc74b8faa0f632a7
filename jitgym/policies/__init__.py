"""Follow policies users compare: scripted pursuit, the planner baseline, trained SB3 and RLlib
policies, and any policy brought as a file or as Python code.

``load_policy(spec, env)`` returns an object with ``reset()`` and ``predict(obs) -> action``
(:class:`~jitgym.policies.base.FollowPolicy`); what ``spec`` may be is
:mod:`jitgym.policies.loader`'s. The ``planner`` policy needs the env (it reads
``env.unwrapped.sensor_data()`` every step). Trained policies are shipped and exported in a
format that loads without unpickling (:mod:`jitgym.policies.sb3`, :func:`export_policy`); raw
SB3 ``.zip`` and ``VecNormalize`` ``.pkl`` files and RLlib checkpoints
(:mod:`jitgym.policies.rllib_policy`) load only with ``trust=True``.
"""

from __future__ import annotations

from jitgym.policies.base import FollowPolicy
from jitgym.policies.loader import (
    ResolvedPolicy,
    check_policy,
    load_policy,
    policy_names,
    resolve_policy,
    shipped_dir,
)
from jitgym.policies.rllib_policy import RLlibFollowPolicy
from jitgym.policies.sb3 import ObsNormalizer, SB3FollowPolicy, export_policy
from jitgym.policies.trust import UnsafeFileWarning, UntrustedFileError

__all__ = [
    "FollowPolicy",
    "ObsNormalizer",
    "RLlibFollowPolicy",
    "ResolvedPolicy",
    "SB3FollowPolicy",
    "UnsafeFileWarning",
    "UntrustedFileError",
    "check_policy",
    "export_policy",
    "load_policy",
    "policy_names",
    "resolve_policy",
    "shipped_dir",
]
