"""Shared test set-up: the repository importable, and no test writes into the working tree."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

try:  # installed by `make venv` (pip install -e .); a bare checkout needs the path
    import grader  # noqa: F401
except ImportError:
    sys.path.insert(0, str(REPO))

# Before any test imports pyplot: never open a window, never need a display.
os.environ["MPLBACKEND"] = "Agg"


@pytest.fixture(autouse=True)
def _isolated_outputs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every figure and metrics row a test produces goes to its own ``tmp_path``."""
    monkeypatch.setenv("DAY4_OUTPUT_DIR", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")


@pytest.fixture
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="module")
def m():
    """The nominal Panda (servos off), one per test module: a module may change it."""
    from day4 import model

    return model.load_model()


@pytest.fixture(scope="module")
def q_home():
    """The seed's Q_HOME with the fingers closed, shape (nv,)."""
    import numpy as np

    from day4 import manifest

    return np.r_[manifest.lab().q_home, 0.0, 0.0]
