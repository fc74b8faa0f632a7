"""Run the planner's many tiny BLAS calls single-threaded.

scipy's L-BFGS-B calls OpenBLAS on matrices of a few dozen entries thousands of times per
replan. With OpenBLAS's default thread pool (one thread per core) and other processes on the
2 cores, every such call waits for spinning worker threads: on this machine the optimisation ran
≈20× slower (≈0.4 ms instead of ≈0.02 ms per ``setulb`` call) than with one thread.

:func:`single_threaded_blas` sets the OpenBLAS thread count to 1 for its block and restores it
after, through ``openblas_set_num_threads_local`` of the OpenBLAS copies bundled with numpy and
scipy (the same mechanism ``threadpoolctl`` uses). Where that symbol or ``/proc/self/maps`` is not
available it does nothing.
"""

from __future__ import annotations

import ctypes
import functools
from collections.abc import Iterator
from contextlib import contextmanager


@functools.cache
def _openblas_setters() -> tuple[ctypes._CFuncPtr, ...]:
    try:
        with open("/proc/self/maps", encoding="utf-8") as maps:
            paths = sorted({line.split()[-1] for line in maps if "openblas" in line.lower()})
    except OSError:
        return ()
    setters = []
    for path in paths:
        try:
            library = ctypes.CDLL(path)
            setter = library.openblas_set_num_threads_local
        except (OSError, AttributeError):
            continue
        setter.argtypes = [ctypes.c_int]
        setter.restype = ctypes.c_int
        setters.append(setter)
    return tuple(setters)


@contextmanager
def single_threaded_blas() -> Iterator[None]:
    """Context in which the loaded OpenBLAS libraries use one thread."""
    setters = _openblas_setters()
    previous = [setter(1) for setter in setters]
    try:
        yield
    finally:
        for setter, count in zip(setters, previous, strict=True):
            setter(count)
