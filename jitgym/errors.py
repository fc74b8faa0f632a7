"""The project's exception for a user's mistake.

:class:`JitGymUserError` is a ``ValueError``: code that catches ``ValueError`` for bad input
keeps working. The ``jitgym`` command line (:func:`jitgym.cli.main`) prints any
``ValueError`` (this one included), ``FileNotFoundError``, ``NotADirectoryError``,
``IsADirectoryError``, ``PermissionError`` or ``ImportError`` a command raises as one line
``jitgym <command>: error: <message>`` on stderr and exits with status 2; ``--debug`` shows the
traceback. Raise this type where the cause is what the user asked for (a refused output folder,
a value out of range) so that the message reads as an answer to them.
"""

from __future__ import annotations

__all__ = ["JitGymUserError"]


class JitGymUserError(ValueError):
    """A request the project refuses, with a message naming the value and what to do."""
