"""Keep freed heap memory in the process instead of handing it back to the OS at once.

A tracker step allocates and frees a few dozen tensors of 0.1-2 MB (attention logits and
weights, feature maps). glibc's ``malloc`` serves blocks that size with fresh ``mmap`` pages or
trims the heap top after every free, so each step pays page faults and kernel zeroing on
memory it has just given back: about a fifth of a 2-thread step on the development machine
(19 → 15 ms per frame). Raising ``M_MMAP_THRESHOLD`` and ``M_TRIM_THRESHOLD`` with
``mallopt`` lets the heap keep and reuse those blocks (the effect PyTorch's performance guide
gets from jemalloc or tcmalloc); the peak resident memory does not change.

This is a process-wide setting, made once by :func:`~jitgym.tracking.shipped.load_tracker`.
Set ``JITGYM_MALLOC_TUNING=0`` to leave the allocator alone. Only glibc has ``mallopt``; on
other C libraries this does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_ENV = "JITGYM_MALLOC_TUNING"
_done: bool | None = None


def keep_freed_memory(trim_mb: int = 64, mmap_mb: int = 16) -> bool:
    """Set glibc's trim threshold to ``trim_mb`` and mmap threshold to ``mmap_mb`` MiB, once
    per process. Returns whether the process runs with the setting (False when glibc is absent,
    ``mallopt`` refused, or ``JITGYM_MALLOC_TUNING=0``)."""
    global _done
    if _done is not None:
        return _done
    if not (1 <= mmap_mb <= 32 and mmap_mb <= trim_mb <= 4096):
        raise ValueError(
            f"need 1 ≤ mmap_mb ≤ 32 (glibc's largest mmap threshold) and mmap_mb ≤ trim_mb ≤ "
            f"4096; got mmap_mb={mmap_mb}, trim_mb={trim_mb}"
        )
    _done = False
    if os.environ.get(_ENV, "1").strip() == "0":
        return _done
    name = ctypes.util.find_library("c")
    try:
        mallopt = ctypes.CDLL(name).mallopt if name else None
    except (OSError, AttributeError):
        mallopt = None
    if mallopt is None:
        return _done
    ok_trim = mallopt(_M_TRIM_THRESHOLD, trim_mb << 20)
    ok_mmap = mallopt(_M_MMAP_THRESHOLD, mmap_mb << 20)
    _done = bool(ok_trim and ok_mmap)
    return _done
