"""day4.outputs: the three rules that decide where a run writes figures and metrics."""
from __future__ import annotations

from pathlib import Path

import pytest

from day4 import outputs


@pytest.fixture
def course(tmp_path: Path) -> Path:
    """A course checkout: environment.toml at the root, solutions/, src/, notebooks/."""
    root = tmp_path / "course"
    for sub in ("solutions", "src", "notebooks"):
        (root / sub).mkdir(parents=True)
    (root / "environment.toml").write_text("[python]\n")
    return root


def test_rule1_env_var_wins_everywhere(monkeypatch, course, tmp_path):
    out = tmp_path / "elsewhere"
    monkeypatch.setenv(outputs.OUTPUT_ENV, str(out))
    for cwd in (course / "solutions", course / "notebooks", course):
        monkeypatch.chdir(cwd)
        assert outputs.root() == out
    assert outputs.figure_path("f.png") == out / "figures" / "f.png"
    assert (out / "figures").is_dir()                # folder created, file not
    assert outputs.metrics_path() == out / "metrics" / "metrics.csv"
    assert (out / "metrics").is_dir() and not (out / "metrics" / "metrics.csv").exists()


@pytest.mark.parametrize("folder", outputs.REFERENCE_FOLDERS)
def test_rule2_reference_folders_write_to_the_repo_root(monkeypatch, course, folder):
    monkeypatch.delenv(outputs.OUTPUT_ENV, raising=False)
    monkeypatch.chdir(course / folder)
    assert outputs.root() == course.resolve()
    assert outputs.figure_path("day4.png") == course.resolve() / "figures" / "day4.png"
    assert outputs.metrics_path() == course.resolve() / "metrics" / "metrics.csv"


def test_rule2_needs_the_manifest_beside_it(monkeypatch, tmp_path):
    """A folder merely *named* solutions/ elsewhere is not the course's: it writes in place."""
    stray = tmp_path / "other" / "solutions"
    stray.mkdir(parents=True)
    monkeypatch.delenv(outputs.OUTPUT_ENV, raising=False)
    monkeypatch.chdir(stray)
    assert outputs.root() == stray.resolve()


def test_rule3_students_write_beside_their_notebook(monkeypatch, course):
    monkeypatch.delenv(outputs.OUTPUT_ENV, raising=False)
    monkeypatch.chdir(course / "notebooks")
    nb = (course / "notebooks").resolve()
    assert outputs.root() == nb
    assert outputs.figure_path("day4.png") == nb / "figures" / "day4.png"
    assert outputs.metrics_path() == nb / "metrics" / "metrics.csv"
    assert not (course / "figures").exists()       # the reference outputs are never touched


def test_explicit_cwd_argument(monkeypatch, course):
    monkeypatch.delenv(outputs.OUTPUT_ENV, raising=False)
    assert outputs.root(course / "src") == course.resolve()
    assert outputs.root(course / "notebooks") == (course / "notebooks").resolve()
