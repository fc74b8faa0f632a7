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
