"""Independent tasks as Ray tasks: one function call per task, results back to this process.

The callers (``jitgym benchmark follow``, ``jitgym dataset make``, ``jitgym perception record``
with ``--backend ray``) keep their own per-task function and hand it here unchanged; it runs
in Ray worker processes, one CPU each, with one BLAS / OpenMP thread (the planner's many tiny
matrix calls are many times slower with a thread pool fighting over shared cores: a local
instance is started with ``OPENBLAS_NUM_THREADS`` / ``OMP_NUM_THREADS`` / ``MKL_NUM_THREADS``
at 1, and on a cluster Ray sets ``OMP_NUM_THREADS`` to a task's CPUs, which OpenBLAS and
torch read). Results
come back through Ray's object store and are written by this process, so workers on other
machines need no shared file system.

Where the tasks run (:func:`ray_connection`): the Ray connection this process already holds, if any;
else the cluster at ``address`` (``host:port`` of ``ray start --head``, ``ray://host:10001``
for Ray Client, ``auto`` for the cluster started on this machine); else, with no address,
the cluster ``RAY_ADDRESS`` names, or a new local Ray instance on this machine's CPUs that is
shut down when the tasks are done.

Faults: a task whose worker process dies (killed, out of memory, a lost node) is run again,
up to ``max_retries`` times, by Ray. A task that raises is not retried: the exception is
re-raised here (the per-task functions are deterministic, so a second run would raise again).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import logging
import os
import re
import shutil
import tarfile
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from jitgym.errors import JitGymUserError
from jitgym.outputs import atomic_dir

BACKENDS = ("local", "ray")
"""Where a command's tasks run: ``local`` (this machine's worker processes) or ``ray``."""
INSTALL_HINT = "pip install -e '.[ray]'"
DEFAULT_MAX_RETRIES = 3
"""Times Ray runs a task again after its worker process died."""
SINGLE_THREAD_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
_ADDRESS = re.compile(r"^(ray://)?[A-Za-z0-9_.\-\[\]:]+:\d{1,5}$")


def import_ray():
    """The ``ray`` module, or :class:`JitGymUserError` saying how to install it."""
    try:
        import ray
    except ImportError:
        raise JitGymUserError(
            f"backend 'ray' needs Ray, which is not installed here: {INSTALL_HINT} "
            "(the ray extra: Ray core and Tune)"
        ) from None
    return ray


def check_backend(backend: str, address: str | None = None) -> None:
    """Refuse an unknown backend, an ``address`` without the ``ray`` backend or one that is not
    ``host:port`` / ``ray://host:port`` / ``auto``, and the ``ray`` backend without Ray
    installed; before any task runs."""
    if backend not in BACKENDS:
        raise JitGymUserError(f"backend must be one of {list(BACKENDS)}, got {backend!r}")
    if address is not None:
        if backend != "ray":
            raise JitGymUserError(
                f"an address ({address!r}) is for backend 'ray' only, got backend {backend!r}"
            )
        if not (isinstance(address, str) and (address == "auto" or _ADDRESS.match(address))):
            raise JitGymUserError(
                f"Ray address must be host:port (ray start --head prints it), "
                f"ray://host:port (Ray Client) or auto, got {address!r}"
            )
    if backend == "ray":
        import_ray()


def add_backend_options(parser, tasks: str, local: str) -> None:
    """``--backend {local,ray}`` and ``--address ADDR`` on an ``argparse`` parser whose
    command runs independent ``tasks`` (e.g. ``episodes``); ``local`` says how the local
    backend runs them (e.g. ``--workers processes``)."""
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default="local",
        help=f"where the {tasks} run: local ({local}) or ray (one Ray task each, on a local "
        f"Ray instance or the cluster at --address; needs {INSTALL_HINT})",
    )
    parser.add_argument(
        "--address",
        default=None,
        help="with --backend ray: the cluster, host:port (printed by `ray start --head`), "
        "ray://host:port (Ray Client) or auto (default: a new local Ray instance, or the "
        "cluster RAY_ADDRESS names)",
    )


@contextlib.contextmanager
def ray_connection(address: str | None = None) -> Iterator[Any]:
    """Yield the ``ray`` module connected to a cluster (see the module docstring for which);
    a local instance started here is shut down on exit, a connection that was open stays open."""
    check_backend("ray", address)
    ray = import_ray()
    if ray.is_initialized():
        yield ray
        return
    if address is None and not os.environ.get("RAY_ADDRESS"):
        # A fresh instance on this machine (not one a `ray start` left running); its workers
        # inherit the environment its processes start with.
        with single_threaded_children():
            ray.init(address="local", include_dashboard=False, logging_level=logging.WARNING)
    else:
        try:
            ray.init(address=address, logging_level=logging.WARNING)
        except ConnectionError as error:
            raise JitGymUserError(
                f"no Ray cluster at {address or os.environ.get('RAY_ADDRESS')!r} ({error}); "
                "start one with `ray start --head` and pass the address it prints"
            ) from None
    try:
        yield ray
    finally:
        ray.shutdown()


def single_threaded_children() -> contextlib.AbstractContextManager[None]:
    """``os.environ`` with one BLAS / OpenMP thread (``SINGLE_THREAD_ENV``) for the block, so
    processes started inside it (local pool workers, a local Ray instance) inherit it."""
    return _environment(SINGLE_THREAD_ENV)


@contextlib.contextmanager
def _environment(values: dict[str, str]) -> Iterator[None]:
    """``os.environ`` updated with ``values`` for the block, restored after."""
    saved = {name: os.environ.get(name) for name in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def run_tasks(
    function: Callable[..., Any],
    arguments: Sequence[tuple],
    *,
    address: str | None = None,
    max_retries: int = DEFAULT_MAX_RETRIES,
    num_cpus: float = 1.0,
) -> Iterator[tuple[int, Any]]:
    """Run ``function(*arguments[k])`` for every ``k`` as one Ray task each; yield
    ``(k, result)`` in the order the tasks finish.

    ``function`` must be importable by name on the workers (a module-level function of an
    installed package) or picklable by value (a closure). Tasks left when the caller stops
    early or one fails are cancelled.

    Raises:
        JitGymUserError: Ray is not installed, or the address is malformed or unreachable.
        Exception: what a task raised (the original exception, not Ray's wrapper).
        ray.exceptions.WorkerCrashedError: a task's worker died ``max_retries + 1`` times.
    """
    if not (isinstance(max_retries, int) and max_retries >= 0):
        raise JitGymUserError(f"max_retries must be an int >= 0, got {max_retries!r}")
    if not (isinstance(num_cpus, (int, float)) and num_cpus > 0):
        raise JitGymUserError(f"num_cpus must be a number > 0, got {num_cpus!r}")
    if not arguments:
        return
    with ray_connection(address) as ray:
        remote = ray.remote(function).options(
            num_cpus=num_cpus, max_retries=max_retries, retry_exceptions=False
        )
        refs = [remote.remote(*args) for args in arguments]
        position = {ref: k for k, ref in enumerate(refs)}
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    yield position[ref], _result(ray, ref)
        finally:
            for ref in pending:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)


def _result(ray, ref) -> Any:
    """``ray.get(ref)``, with a task's own exception raised as itself."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as error:
        cause = getattr(error, "cause", None)
        if isinstance(cause, BaseException):
            raise cause from None
        raise


def _folder_task(make: Callable[[Any, int], Any], spec: Any, index: int, relative: str) -> bytes:
    """On a worker: ``make(spec, index)`` with ``spec.out`` a scratch folder; returns the folder
    it wrote (``relative`` under ``out``) as an uncompressed tar archive."""
    scratch = Path(tempfile.mkdtemp(prefix="jitgym-task-"))
    try:
        make(dataclasses.replace(spec, out=scratch), index)
        folder = scratch / relative
        buffer = io.BytesIO()
        with tarfile.open(fileobj=buffer, mode="w") as tar:
            for child in sorted(folder.iterdir()):
                tar.add(child, arcname=child.name)
        return buffer.getvalue()
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _unpack(archive: bytes, final: Path) -> None:
    """Unpack a :func:`_folder_task` archive as the folder ``final`` (built beside it and
    renamed when complete, like every output folder)."""
    with atomic_dir(final) as partial, tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        if hasattr(tarfile, "data_filter"):
            tar.extractall(partial, filter="data")
        else:  # Python without extraction filters: refuse paths that leave the folder
            for member in tar.getmembers():
                target = (partial / member.name).resolve()
                if not (member.isfile() or member.isdir()) or partial.resolve() not in (
                    target,
                    *target.parents,
                ):
                    raise OSError(f"refused archive member {member.name!r}")
            tar.extractall(partial)


def run_folder_tasks(
    make: Callable[[Any, int], Any],
    spec: Any,
    jobs: Sequence[tuple[int, str]],
    *,
    address: str | None = None,
    max_retries: int = DEFAULT_MAX_RETRIES,
) -> Iterator[int]:
    """Run ``make(spec, index)`` for every ``(index, relative)`` of ``jobs`` as a Ray task,
    where ``make`` writes one folder, ``spec.out / relative`` (``spec`` a dataclass with an
    ``out`` path). Each task writes into a scratch folder on its worker and sends the folder
    back; it is unpacked here under ``spec.out / relative``. Yields each job's position in
    ``jobs`` as its folder is complete."""
    for k, archive in run_tasks(
        _folder_task,
        [(make, spec, index, relative) for index, relative in jobs],
        address=address,
        max_retries=max_retries,
    ):
        _unpack(archive, Path(spec.out) / jobs[k][1])
        yield k
