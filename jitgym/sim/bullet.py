"""PyBullet clients without PyBullet's C-level chatter on standard output.

Every ``connect`` makes PyBullet's C code write ``argv[0]=`` to file descriptor 1, past
Python's ``sys.stdout``, into progress bars and ``--json`` output. :func:`direct_client` points
descriptor 1 at ``/dev/null`` for the duration of the connect only.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator

import pybullet as pb
from pybullet_utils.bullet_client import BulletClient


@contextlib.contextmanager
def _quiet_stdout_fd() -> Iterator[None]:
    """Descriptor 1 to ``/dev/null`` inside the block (Python's buffered output is flushed
    first, so nothing printed before it is lost)."""
    with contextlib.suppress(Exception):
        sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def direct_client() -> BulletClient:
    """A new DIRECT (headless) PyBullet client, connected without writing to standard output."""
    with _quiet_stdout_fd():
        return BulletClient(connection_mode=pb.DIRECT)
