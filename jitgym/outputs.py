"""Writing outputs safely: whole files or nothing, one writer per folder, no silent reuse.

- :func:`atomic_file` / :func:`write_text_atomic`: a file is written under a temporary name
  beside its final one (``.<name>.partial-<pid><suffix>``) and renamed into place
  (``os.replace``) only once complete; on an exception the temporary file is removed. A reader
  therefore sees the old file, the whole new one, or none; a killed writer leaves at most a
  hidden ``.partial`` file, never a short final one. (The rename is atomic against a killed
  process; no ``fsync`` is made, so a power cut may still lose a recent file.)
- :func:`atomic_dir`: the same for a folder (``.<name>.partial``), e.g. one data-set sequence.
- :func:`imwrite`: ``cv2.imwrite`` whose ``False`` (full disk, missing folder, unknown
  extension) raises :class:`OutputWriteError` naming the file.
- :class:`OutputFolder`: one writer per output folder and no silent reuse of a non-empty one.
  It takes the folder's lock (:data:`LOCK_NAME`, see :class:`OutputLock`), then refuses a
  folder holding anything but the lock and partial entries unless ``overwrite`` (its entries
  are removed first) or ``resume`` (they are kept; the caller decides what is done).

Refusals are :class:`~jitgym.errors.JitGymUserError` (a ``ValueError``): the CLI prints them
as one line and exits with status 2.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import socket
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from jitgym.errors import JitGymUserError

__all__ = [
    "LOCK_NAME",
    "OutputFolder",
    "OutputFolderError",
    "OutputLock",
    "OutputWriteError",
    "atomic_dir",
    "atomic_file",
    "imwrite",
    "is_partial",
    "partial_dir",
    "write_text_atomic",
]

LOCK_NAME = ".jitgym.lock"
"""The lock file :class:`OutputLock` keeps in the folder it guards."""

_PARTIAL = ".partial"


class OutputFolderError(JitGymUserError):
    """An output folder refused: not empty (without ``--overwrite`` / ``--resume``), held by
    another writer, or not a folder."""


class OutputWriteError(OSError):
    """A write that reported failure (e.g. ``cv2.imwrite`` returned False); names the file."""


def is_partial(name: str) -> bool:
    """True for the temporary names :func:`atomic_file` and :func:`atomic_dir` write under."""
    return name.startswith(".") and _PARTIAL in name


def partial_dir(final: Path) -> Path:
    """The temporary folder :func:`atomic_dir` builds ``final`` in: ``.<name>.partial``."""
    return final.parent / f".{final.name}{_PARTIAL}"


@contextlib.contextmanager
def atomic_file(final: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``final`` (same suffix, so writers that pick a format by
    the extension still do); write it in the ``with`` body. On a normal exit it is renamed to
    ``final``, replacing any old file; on an exception it is removed and ``final`` is left as
    it was.

    Raises:
        OutputWriteError: the body did not create the temporary file.
    """
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.parent / f".{final.name}{_PARTIAL}-{os.getpid()}{final.suffix}"
    try:
        yield tmp
        if not tmp.is_file():
            raise OutputWriteError(f"nothing was written for {final}")
        os.replace(tmp, final)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def write_text_atomic(path: str | Path, text: str, encoding: str = "utf-8") -> None:
    """``Path(path).write_text(text)`` through :func:`atomic_file`."""
    with atomic_file(path) as tmp:
        tmp.write_text(text, encoding=encoding)


@contextlib.contextmanager
def atomic_dir(final: str | Path) -> Iterator[Path]:
    """Yield an empty temporary folder beside ``final`` (:func:`partial_dir`; a leftover one
    from a killed writer is removed first); fill it in the ``with`` body. On a normal exit it
    is renamed to ``final``; on an exception it is removed.

    Raises:
        OutputFolderError: ``final`` exists (a folder is never replaced: the caller removes an
            old one first, under its :class:`OutputFolder`).
    """
    final = Path(final)
    if final.exists():
        raise OutputFolderError(f"{final} exists already; it is not replaced")
    tmp = partial_dir(final)
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        yield tmp
        os.rename(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def imwrite(path: str | Path, image, params: list[int] | tuple[int, ...] = ()) -> None:
    """``cv2.imwrite`` that raises instead of returning False.

    Raises:
        OutputWriteError: the image was not written; the message names the file.
    """
    import cv2

    try:
        ok = cv2.imwrite(str(path), image, list(params))
    except cv2.error as error:
        raise OutputWriteError(f"could not write image {path}: {error}") from error
    if not ok:
        raise OutputWriteError(
            f"could not write image {path} (cv2.imwrite returned False: full disk, missing "
            "folder or unknown extension)"
        )


def _process_start(pid: int) -> str | None:
    """The start time of ``pid`` in clock ticks (``/proc/<pid>/stat`` field 22), if readable."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rpartition(")")[2].split()[19]


_ORPHAN_WAIT_S = 5.0


def _alive(info: dict | None) -> bool:
    """Whether the holder a lock file names may still run (True when it cannot be told: no
    or unreadable file, another host)."""
    if not info or info.get("host") != socket.gethostname():
        return True
    try:
        pid = int(info["pid"])
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (KeyError, TypeError, ValueError, PermissionError, OverflowError):
        return True
    start = info.get("pid_start")
    return start is None or _process_start(pid) in (None, start)


class OutputLock:
    """One writer per folder: an exclusive ``flock`` on ``<folder>/.jitgym.lock``.

    The file holds one JSON object naming the holder: ``pid``, ``host``, ``command`` (the
    command line), ``started`` (UTC, ISO 8601) and ``pid_start`` (the process start time from
    ``/proc``, which tells a reused pid apart). The kernel drops the ``flock`` when its
    process ends, however it ends, so a lock file left by a killed writer is stale: the next
    writer takes the lock over and rewrites the file. A lock held by a live process is refused
    with :class:`OutputFolderError` naming the holder. On release the file is removed.

    The lock is held by the open file, so processes forked while it is held (worker pools)
    hold it too until they end; when the named holder has ended but its workers still hold
    the lock, :meth:`acquire` waits up to 5 s for them to end before refusing. It guards
    writers that use it; it is not a lock against other programs.
    """

    def __init__(self, folder: str | Path, command: str | None = None) -> None:
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self.command = command if command is not None else " ".join(sys.argv)
        self._fd: int | None = None

    def holder(self) -> dict | None:
        """The holder the lock file names, or None when it is absent or unreadable."""
        try:
            info = json.loads(self.path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        return info if isinstance(info, dict) else None

    def acquire(self) -> OutputLock:
        if self._fd is not None:
            raise RuntimeError(f"{self.path} is held by this object already")
        if self.folder.exists() and not self.folder.is_dir():
            raise OutputFolderError(f"output {self.folder} exists and is not a folder")
        self.folder.mkdir(parents=True, exist_ok=True)
        deadline = time.monotonic() + _ORPHAN_WAIT_S
        attempts = 0
        while True:
            attempts += 1
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                # Held, though the named holder has ended: its forked workers still hold the
                # open file and are ending with it (they die with their parent). Wait a little.
                if not _alive(self.holder()) and time.monotonic() < deadline:
                    time.sleep(0.05)
                    continue
                raise OutputFolderError(self._held_message()) from None
            # The file may have been removed (a holder releasing) between open and flock:
            # then this lock is on an orphan; try again on the new file.
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
            if attempts > 100:
                raise OutputFolderError(f"could not take the lock {self.path} (it kept changing)")
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "command": self.command,
            "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "pid_start": _process_start(os.getpid()),
        }
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        self._fd = fd
        return self

    def _held_message(self) -> str:
        info = self.holder()
        if info is None:
            who = "another process"
        else:
            who = f"pid {info.get('pid')} on {info.get('host')} ({info.get('command')!r}, since "
            who += f"{info.get('started')})"
        return (
            f"output folder {self.folder} is in use by {who}; wait for it to finish or stop it "
            f"(lock file {self.path})"
        )

    def release(self) -> None:
        if self._fd is None:
            return
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> OutputLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def _entries(folder: Path) -> list[Path]:
    """The folder's entries that count as content: all but the lock and partial entries."""
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.name != LOCK_NAME and not is_partial(p.name))


def _check_clearable(folder: Path) -> None:
    """Refuse to clear the file system root, the home folder, or the working folder or one of
    its parents (``--out .`` with ``--overwrite`` must not remove the work in it)."""
    resolved = folder.resolve()
    cwd = Path.cwd().resolve()
    if resolved == Path(resolved.anchor) or resolved == Path.home().resolve():
        raise OutputFolderError(f"refusing to clear {folder}: choose a folder of its own")
    if resolved == cwd or resolved in cwd.parents:
        raise OutputFolderError(
            f"refusing to clear {folder}: it holds the working folder; choose a folder of its own"
        )


class OutputFolder:
    """An output folder for one writer: lock, then check (or clear) the contents.

    ``with OutputFolder(path, overwrite=..., resume=...) as folder:`` creates ``path`` if
    needed, takes its :class:`OutputLock` and then:

    - neither flag: refuses a folder with content (anything but the lock file and partial
      entries) with :class:`OutputFolderError` naming it and the two flags;
    - ``overwrite``: removes every entry (content, partial entries) first (with
      ``defer_clear``, when the caller calls :meth:`clear`);
    - ``resume``: keeps the entries; :attr:`resumed` is True when there were any, and the
      caller checks they belong to the same run and skips what is complete.

    Leftover partial entries (from a killed writer) never make a folder count as non-empty;
    the caller rebuilds them. ``overwrite`` and ``resume`` together are refused.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        overwrite: bool = False,
        resume: bool = False,
        command: str | None = None,
        resume_flag: str | None = "--resume",
        defer_clear: bool = False,
    ) -> None:
        if overwrite and resume:
            raise OutputFolderError("--overwrite and --resume exclude each other; give one")
        self.path = Path(path)
        self.overwrite = overwrite
        self.resume = resume
        self.resume_flag = resume_flag
        self.defer_clear = defer_clear
        self.resumed = False
        self.lock = OutputLock(self.path, command)

    def __enter__(self) -> Path:
        if self.overwrite:
            _check_clearable(self.path)
        self.lock.acquire()
        try:
            content = _entries(self.path)
            if content and not (self.overwrite or self.resume):
                shown = ", ".join(p.name for p in content[:3])
                shown += ", ..." if len(content) > 3 else ""
                ways = "--overwrite to clear it first"
                if self.resume_flag:
                    ways += f" or {self.resume_flag} to continue the run that wrote it"
                raise OutputFolderError(
                    f"output folder {self.path} is not empty ({len(content)} entries: {shown}); "
                    f"pass {ways}"
                )
            if self.overwrite and not self.defer_clear:
                self.clear()
            self.resumed = self.resume and bool(content)
        except BaseException:
            self.lock.release()
            raise
        return self.path

    def clear(self) -> None:
        """Remove every entry but the lock (``overwrite``; with ``defer_clear`` the caller
        calls this once its results are ready, so a failed run leaves the old ones)."""
        if not self.overwrite:
            raise RuntimeError("clear() is for an OutputFolder opened with overwrite")
        for entry in self.path.iterdir():
            if entry.name == LOCK_NAME:
                continue
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()

    def __exit__(self, *exc) -> None:
        self.lock.release()
