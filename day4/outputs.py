"""Where a run writes its figure and metrics rows.

* ``$DAY4_OUTPUT_DIR`` when set (the grader and the tests redirect every run there);
* the repository root when running from ``solutions/`` or ``src/`` (the reference
  outputs: ``figures/``, ``metrics/metrics.csv``);
* otherwise the current folder: a student's notebook in ``notebooks/`` writes
  ``notebooks/figures/`` and ``notebooks/metrics/metrics.csv`` and never overwrites
  the reference files.
"""
from __future__ import annotations

import os
from pathlib import Path

OUTPUT_ENV = "DAY4_OUTPUT_DIR"
REFERENCE_FOLDERS = ("solutions", "src")


def root(cwd: Path | None = None) -> Path:
    env = os.environ.get(OUTPUT_ENV)
    if env:
        return Path(env)
    cwd = (cwd or Path.cwd()).resolve()
    if cwd.name in REFERENCE_FOLDERS and (cwd.parent / "environment.toml").is_file():
        return cwd.parent
    return cwd


def figure_path(name: str) -> Path:
    """``<root>/figures/<name>``, folder created."""
    p = root() / "figures" / name
    p.parent.mkdir(parents=True, exist_ok=True)
    return p


def metrics_path() -> Path:
    """``<root>/metrics/metrics.csv`` (folder created; the file is created by the writer)."""
    p = root() / "metrics" / "metrics.csv"
    p.parent.mkdir(parents=True, exist_ok=True)
    return p
