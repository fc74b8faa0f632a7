import importlib.util
import os
import sys
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def train_rl():
    """The repository's ``train_rl.py`` as a module (it is a script, not a package module)."""
    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("train_rl", root / "train_rl.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["train_rl"] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def train_rl_cli():
    """``run(*args)``: ``python train_rl.py *args`` as a child process (one OpenMP thread);
    returns the finished process and its stderr lines without blank ones and pybullet's
    import banner."""
    import subprocess

    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(root))

    def run(*args: str):
        done = subprocess.run(
            [sys.executable, str(root / "train_rl.py"), *args],
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
        )
        err = [
            line
            for line in done.stderr.splitlines()
            if line.strip() and not line.startswith("pybullet build time")
        ]
        return done, err

    return run
