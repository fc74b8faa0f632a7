"""Helpers of the reliability tests: the CLI run in this process or as a child process."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from jitgym.cli import main


def cli_lines(capsys, argv: list[str]) -> tuple[int, list[str]]:
    """Run ``jitgym argv`` in this process: (exit status, stderr lines without the banner
    pybullet prints on import)."""
    code = main(argv)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if not line.startswith("pybullet build time")]
    return code, [line for line in lines if line.strip()]


def child_env() -> dict[str, str]:
    env = dict(os.environ, OMP_NUM_THREADS="1", MPLBACKEND="Agg")
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[2])
    return env


def start_cli(argv: list[str], **kwargs) -> subprocess.Popen:
    """``python -m jitgym.cli argv`` as a child process (output discarded unless redirected)."""
    kwargs.setdefault("stdout", subprocess.DEVNULL)
    kwargs.setdefault("stderr", subprocess.DEVNULL)
    return subprocess.Popen([sys.executable, "-m", "jitgym.cli", *argv], env=child_env(), **kwargs)


def tree(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` by relative path, with its bytes."""
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


@pytest.fixture
def cli(capsys):
    return lambda argv: cli_lines(capsys, argv)
