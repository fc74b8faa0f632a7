"""jitgym/outputs.py: atomic files and folders, the lock file's holder, the folder check."""

from __future__ import annotations

import json
import os
import socket

import pytest

from jitgym.outputs import (
    LOCK_NAME,
    OutputFolder,
    OutputFolderError,
    OutputLock,
    atomic_dir,
    atomic_file,
    write_text_atomic,
)


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "rows.txt"
    write_text_atomic(target, "old\n")
    with pytest.raises(RuntimeError), atomic_file(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed")
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rows.txt"]


def test_a_folder_appears_only_when_complete(tmp_path):
    final = tmp_path / "seq"
    with pytest.raises(RuntimeError), atomic_dir(final) as tmp:
        (tmp / "a.txt").write_text("x")
        raise RuntimeError("killed")
    assert list(tmp_path.iterdir()) == []
    with atomic_dir(final) as tmp:
        (tmp / "a.txt").write_text("x")
        assert not final.exists()
    assert (final / "a.txt").read_text() == "x"


def test_the_lock_file_names_its_holder_and_refuses_a_second_writer(tmp_path):
    with OutputLock(tmp_path, command="jitgym dataset make --out x"):
        holder = json.loads((tmp_path / LOCK_NAME).read_text())
        assert holder["pid"] == os.getpid() and holder["host"] == socket.gethostname()
        assert holder["command"] == "jitgym dataset make --out x" and holder["started"]
        with pytest.raises(OutputFolderError, match=f"in use by pid {os.getpid()}"):
            OutputLock(tmp_path).acquire()
    assert not (tmp_path / LOCK_NAME).exists()
    OutputLock(tmp_path).acquire().release()  # free again


def test_the_folder_check(tmp_path, monkeypatch):
    (tmp_path / "old.csv").write_text("x")
    with pytest.raises(OutputFolderError, match="not empty .*old.csv.*--overwrite"):
        OutputFolder(tmp_path).__enter__()
    assert not (tmp_path / LOCK_NAME).exists()  # released on refusal
    with OutputFolder(tmp_path, overwrite=True):
        assert sorted(p.name for p in tmp_path.iterdir()) == [LOCK_NAME]
    with pytest.raises(OutputFolderError, match="exclude each other"):
        OutputFolder(tmp_path, overwrite=True, resume=True)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(OutputFolderError, match="working folder"):
        OutputFolder(".", overwrite=True).__enter__()
    with pytest.raises(OutputFolderError, match="working folder"):
        OutputFolder(tmp_path.parent, overwrite=True).__enter__()
