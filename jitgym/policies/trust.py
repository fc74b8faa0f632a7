"""Files that unpickle: refused unless trusted, and a warning naming each one that is loaded.

SB3's ``.zip`` files hold cloudpickled objects (the policy class, the spaces, schedules),
``VecNormalize`` statistics are ``pickle`` files and an RLlib checkpoint is a folder of
cloudpickle files: loading any of them runs whatever code the file was made to run. The
project's own policy files (:mod:`jitgym.policies.sb3`'s safe format) do not unpickle; a raw
``.zip``, a ``.pkl`` or an RLlib checkpoint is loaded only with an explicit ``trust=True`` (the
command lines' ``--trust-files``), and then with an :class:`UnsafeFileWarning` that names the
file.
"""

from __future__ import annotations

import warnings
from pathlib import Path

from jitgym.errors import JitGymUserError

__all__ = ["UnsafeFileWarning", "UntrustedFileError", "require_trust"]


class UnsafeFileWarning(UserWarning):
    """A file that unpickles is being loaded because the caller trusted it."""


class UntrustedFileError(JitGymUserError):
    """A file that would unpickle was given without ``trust=True`` / ``--trust-files``."""


def require_trust(
    path: str | Path,
    trust: bool,
    flag: str = "trust=True (--trust-files)",
    kind: str | None = None,
) -> None:
    """Refuse ``path`` (an SB3 ``.zip``, a ``.pkl``, or what ``kind`` names, e.g. an RLlib
    checkpoint folder) unless ``trust``; warn when trusted.

    Raises:
        UntrustedFileError: ``trust`` is false. Nothing of the file has been read.
    """
    path = Path(path)
    if kind is None:
        kind = "a pickle (.pkl)" if path.suffix.lower() == ".pkl" else "a raw SB3 .zip"
    if not trust:
        raise UntrustedFileError(
            f"{path} is {kind}: loading it unpickles, which runs any code the file holds; "
            f"pass {flag} only for a file you trust, or load a policy exported with "
            "jitgym.policies.export_policy (weights, JSON and .npz: nothing unpickled)"
        )
    warnings.warn(
        f"unpickling {path} ({kind}, trusted by the caller): it can run code",
        UnsafeFileWarning,
        stacklevel=3,
    )
