"""The Gradescope autograder zip (``python -m grader gradescope OUT.zip --assignment NAME``),
run in a temporary tree laid out like ``/autograder`` ($DAY4_AUTOGRADER_ROOT), its
``results.json`` validated field by field against Gradescope's autograder specification.

What ``setup.sh`` does on Gradescope (``tools/bootstrap.py``: the pins from PyPI into
``source/.venv``, then ``pip install -e source``) is stood in for without a download:
``source/.venv`` is a venv whose site-packages are hard links to this repository venv's
(same pins; the repository's own editable install removed), and ``pip install --no-deps -e
source`` installs the zip's ``grader`` and ``day4``. So the grader, the grading kernel and its
sandbox all use the zip's code, as on Gradescope. Hard links are never written through:
everything pip or Python writes there is a new file."""
from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import nbformat
import pytest

from grader import gradescope
from grader.checks import registry

REPO = Path(__file__).resolve().parent.parent
ASSIGNMENT = "01_mj_rne"               # the cheapest assignment to grade for real
SOLUTION = REPO / "solutions" / f"{ASSIGNMENT}.ipynb"
RELEASE = REPO / "notebooks" / f"{ASSIGNMENT}.ipynb"
OTHER = REPO / "solutions" / "04_computed_torque.ipynb"
VISIBILITY = {"hidden", "after_due_date", "after_published", "visible"}


@pytest.fixture(scope="module")
def autograder_zip(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("gs") / "autograder.zip"
    proc = subprocess.run([sys.executable, "-m", "grader", "gradescope", str(out), "--assignment", ASSIGNMENT],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return out


def test_zip_layout_and_a_fresh_secret(autograder_zip, tmp_path):
    with zipfile.ZipFile(autograder_zip) as z:
        names = set(z.namelist())
        modes = {i.filename: (i.external_attr >> 16) & 0o777 for i in z.infolist()}
        secret = z.read(gradescope.SECRET).strip()
        cfg = json.loads(z.read(gradescope.CONFIG))
        setup = z.read("setup.sh").decode()
    for f in ("setup.sh", "run_autograder", "environment.toml", "pyproject.toml", "tools/bootstrap.py",
              "grader/__init__.py", "grader/grade.py", "grader/reference.py", "day4/__init__.py"):
        assert f in names, f
    assert modes["setup.sh"] & stat.S_IXUSR and modes["run_autograder"] & stat.S_IXUSR
    assert not any("__pycache__" in n or n.endswith(".pyc") for n in names)
    assert cfg["assignment"] == ASSIGNMENT and cfg["max_score"] == registry.get(ASSIGNMENT).max_score
    assert cfg["sandbox"] is True
    gradescope.build(tmp_path / "nosb.zip", ASSIGNMENT, sandbox=False)
    with zipfile.ZipFile(tmp_path / "nosb.zip") as z:
        assert json.loads(z.read(gradescope.CONFIG))["sandbox"] is False
    assert len(secret) == 64 and int(secret, 16) >= 0
    # never in the repository, and a new one on every build
    assert not any(secret in p.read_bytes() for p in REPO.rglob("*")
                   if p.is_file() and ".git" not in p.parts and ".venv" not in p.parts
                   and p.stat().st_size < 5_000_000)
    again = tmp_path / "again.zip"
    gradescope.build(again, ASSIGNMENT)
    with zipfile.ZipFile(again) as z:
        assert z.read(gradescope.SECRET).strip() != secret
    assert "tools/bootstrap.py" in setup and "apt-get install" in setup   # pins from PyPI, python if missing
    with pytest.raises(KeyError):
        gradescope.build(tmp_path / "x.zip", "99_nothing")


@pytest.fixture(scope="module")
def source(autograder_zip, tmp_path_factory) -> Path:
    """/autograder/source: the zip unpacked, and what setup.sh would install (see above)."""
    src = tmp_path_factory.mktemp("ag") / "autograder" / "source"
    src.mkdir(parents=True)
    with zipfile.ZipFile(autograder_zip) as z:
        z.extractall(src)
        for i in z.infolist():
            os.chmod(src / i.filename, (i.external_attr >> 16) & 0o777 or 0o644)
    venv = src / ".venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    site = Path(sysconfig.get_paths()["purelib"])
    fresh = next((venv / "lib").glob("python3*/site-packages"))
    shutil.rmtree(fresh)
    subprocess.run(["cp", "-al", str(site), str(fresh)], check=True)
    for p in list(fresh.glob("__editable__*day4_dynamics*")) + list(fresh.glob("day4_dynamics-*.dist-info")):
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    subprocess.run([sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), "install", "-q",
                    "--no-deps", "--no-build-isolation", "--disable-pip-version-check", "--no-input",
                    "-e", str(src)], check=True, capture_output=True)
    where = subprocess.run([str(venv / "bin" / "python"), "-c", "import day4, grader; print(day4.__file__); "
                            "print(grader.__file__)"], cwd="/", capture_output=True, text=True, check=True)
    assert where.stdout.split() == [str(src / "day4" / "__init__.py"), str(src / "grader" / "__init__.py")]
    return src


def _autograder(source: Path, tmp: Path, submission: dict[str, bytes]) -> dict:
    """Lay out /autograder like Gradescope does, put the submission in place, run run_autograder."""
    root = source.parent          # one tree for every case (the venv's paths are absolute)
    for d in ("submission", "results"):
        shutil.rmtree(root / d, ignore_errors=True)
        (root / d).mkdir()
    shutil.copy(root / "source" / "run_autograder", root / "run_autograder")
    for name, data in submission.items():
        (root / "submission" / name).write_bytes(data)
    (root / "submission_metadata.json").write_text(json.dumps({"users": [{"email": "s1@example.edu"}]}))
    env = {k: v for k, v in os.environ.items() if not k.startswith(("DAY4_", "PYTHONPATH"))}
    env.update(DAY4_AUTOGRADER_ROOT=str(root))
    proc = subprocess.run([str(root / "run_autograder")], cwd=root, env=env, capture_output=True,
                          text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    path = root / "results" / "results.json"
    assert path.is_file(), proc.stdout + proc.stderr
    data = json.loads(path.read_text())
    validate(data)
    return data


def validate(data: dict) -> None:
    """Every field against Gradescope's autograder specification (results.json)."""
    assert set(data) <= {"score", "execution_time", "output", "visibility", "stdout_visibility",
                         "extra_data", "tests", "leaderboard", "output_format"}
    assert isinstance(data["score"], (int, float)) and data["score"] >= 0
    assert isinstance(data["execution_time"], int) and data["execution_time"] >= 0
    assert isinstance(data["output"], str) and data["output"]
    assert data["visibility"] in VISIBILITY and data["stdout_visibility"] in VISIBILITY
    assert isinstance(data["tests"], list)
    for t in data["tests"]:
        assert set(t) <= {"score", "max_score", "status", "name", "name_format", "number", "output",
                          "output_format", "tags", "visibility", "extra_data"}
        assert isinstance(t["name"], str) and t["name"]
        assert isinstance(t["number"], str)
        assert isinstance(t["score"], (int, float)) and isinstance(t["max_score"], (int, float))
        assert 0 <= t["score"] <= t["max_score"] or t["max_score"] == 0 == t["score"]
        assert t["status"] in ("passed", "failed")
        assert isinstance(t["output"], str)
        assert t["visibility"] in VISIBILITY
    assert abs(sum(t["score"] for t in data["tests"]) - data["score"]) < 1e-9


@pytest.mark.slow
def test_solution_scores_full_marks(source, tmp_path):
    data = _autograder(source, tmp_path, {SOLUTION.name: SOLUTION.read_bytes()})
    a = registry.get(ASSIGNMENT)
    assert data["score"] == a.max_score
    assert [t["name"].split(" — ")[0] for t in data["tests"]] == [c.id for c in a.checks]
    assert all(t["status"] == "passed" and t["score"] == t["max_score"] for t in data["tests"])
    assert any("hidden" in t["output"] for t in data["tests"])   # graded at hidden inputs too


@pytest.mark.slow
def test_release_scores_zero_and_agrees_with_the_cli(source, tmp_path):
    data = _autograder(source, tmp_path, {"my-work.ipynb": RELEASE.read_bytes()})
    assert data["score"] == 0
    assert all(t["status"] == "failed" and "not implemented yet" in t["output"] for t in data["tests"])
    # the CLI's --gradescope writes the same tests for the same notebook
    out = tmp_path / "cli.json"
    nb = tmp_path / "s1" / RELEASE.name
    nb.parent.mkdir()
    shutil.copy(RELEASE, nb)
    proc = subprocess.run([sys.executable, "-m", "grader", str(nb), "--assignment", ASSIGNMENT,
                           "--gradescope", str(out), "-q"], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    cli = json.loads(out.read_text())
    validate(cli)
    strip = lambda d: [(t["name"], t["score"], t["max_score"], t["status"]) for t in d["tests"]]
    assert strip(cli) == strip(data)


@pytest.mark.slow
def test_broken_and_misnamed_notebooks_fail_with_a_reason(source, tmp_path):
    broken = _autograder(source, tmp_path / "broken", {SOLUTION.name: b"{ not json"})
    assert broken["score"] == 0 and broken["tests"]
    assert all(t["status"] == "failed" for t in broken["tests"])
    assert "not valid notebook JSON" in broken["output"]
    assert all("not valid notebook JSON" in t["output"] for t in broken["tests"])
    # a finished 04 saved under 01's file name: the assignment is where it was submitted
    nb = nbformat.read(OTHER, as_version=4)
    assert nb.metadata["day4"]["assignment"] == "04_computed_torque"
    other = _autograder(source, tmp_path / "other", {SOLUTION.name: OTHER.read_bytes()})
    assert other["score"] == 0
    assert [t["name"].split(" — ")[0] for t in other["tests"]] == [c.id for c in registry.get(ASSIGNMENT).checks]
    assert all("'04_computed_torque' (its metadata says so)" in t["output"] for t in other["tests"])
    nothing = _autograder(source, tmp_path / "nothing", {"notes.txt": b"hello"})
    assert nothing["score"] == 0 and "no notebook" in nothing["output"]
