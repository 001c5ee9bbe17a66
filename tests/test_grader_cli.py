"""``python -m grader`` end to end: exit codes, JSON, HTML, gradebook, parallel grading, and
the course's own solution and student notebooks."""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from fixtures import lab03

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parent.parent
FAST = ["--cell-timeout", "60", "--probe-timeout", "60", "--timeout", "300"]


def grader(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    pp = os.environ.get("PYTHONPATH")
    env = {**os.environ, "PYTHONPATH": str(REPO) + (os.pathsep + pp if pp else "")}
    return subprocess.run([sys.executable, "-m", "grader", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


def test_correct_notebook_exits_0(tmp_path):
    nb = lab03.write(lab03.notebook(), tmp_path / "alice")
    proc = grader(str(nb), *FAST)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"{lab03.max_score():g}/{lab03.max_score():g}" in proc.stdout and "alice" in proc.stdout


def test_malformed_notebook_exits_1_without_a_kernel(tmp_path):
    p = tmp_path / "bob" / lab03.NOTEBOOK
    p.parent.mkdir()
    p.write_text("{ not json")
    proc = grader(str(p), "--json", str(tmp_path / "r.json"))
    assert proc.returncode == 1, proc.stderr
    r = json.loads((tmp_path / "r.json").read_text())["submissions"][0]
    assert r["score"] == 0 and r["grader_error"] is None


def test_batch_in_parallel_with_html_and_gradebook(tmp_path):
    subs = tmp_path / "subs"
    lab03.write(lab03.notebook(), subs / "alice")
    lab03.write(lab03.release(lab03.notebook()), subs / "bob")
    (subs / "carol").mkdir()                     # submitted nothing
    html = tmp_path / "html"
    proc = grader(str(subs), "-j", "2", "--json", str(tmp_path / "r.json"), "--html", str(html), *FAST)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    reports = {r["student"]: r for r in json.loads((tmp_path / "r.json").read_text())["submissions"]}
    assert reports["alice"]["score"] == reports["alice"]["max_score"] == lab03.max_score()
    assert reports["bob"]["score"] == 0 and reports["bob"]["grader_error"] is None
    assert reports["carol"]["checks"][0]["id"] == "submission"
    assert reports["alice"]["seed"] != reports["bob"]["seed"]
    pages = sorted(p.name for p in html.glob("*.html"))
    assert "index.html" in pages and "class.html" in pages and len(pages) == 5
    alice_page = (html / "alice-03_gravity_comp_lab.html").read_text()
    slug = "alice-03_gravity_comp_lab"
    assert f"{slug}-reference-day4_tracking_error.png" in alice_page
    assert f"{slug}-day4_tracking_error.png" in alice_page
    assert (html / f"{slug}-day4_tracking_error.png").stat().st_size > 1000
    assert (html / f"{slug}-reference-day4_tracking_error.png").stat().st_size > 1000
    with open(html / "gradebook.csv") as f:
        rows = {r["student"]: r for r in csv.DictReader(f)}
    assert rows["alice"]["total"] == f"{lab03.max_score():g}" and rows["bob"]["total"] == "0"
    assert rows["alice"]["03_gravity_comp_lab:run_gc"] == "2"
    assert rows["alice"]["03_gravity_comp_lab:gc_current_state"] == "1"


SOLUTION = REPO / "solutions" / "03_gravity_comp_lab.ipynb"
RELEASE = REPO / "notebooks" / "03_gravity_comp_lab.ipynb"


@pytest.mark.skipif(not SOLUTION.is_file(), reason="solutions/03_gravity_comp_lab.ipynb not written yet")
def test_the_solution_notebook_scores_full_marks():
    from grader.grade import grade_notebook

    before = SOLUTION.read_bytes()
    r = grade_notebook(SOLUTION, "solutions")
    assert r.grader_error is None, r.errors
    assert r.passed and r.score == r.max_score, [(c.id, c.message) for c in r.checks if not c.passed]
    assert SOLUTION.read_bytes() == before


@pytest.mark.skipif(not RELEASE.is_file(), reason="notebooks/03_gravity_comp_lab.ipynb not released yet")
def test_the_student_release_scores_zero_without_grader_error():
    from grader.grade import grade_notebook

    r = grade_notebook(RELEASE, "student")
    assert r.grader_error is None, r.errors
    function_checks = [c for c in r.checks if c.id in ("gc_torque", "pd_torque", "steady_error")]
    assert r.score == 0 and all("not implemented yet" in c.message for c in function_checks)


def test_without_the_sandbox_the_report_says_so(tmp_path):
    """--no-sandbox (Options(sandbox=False)): the kernel is unconfined, the write happens, and
    every report says the sandbox was off (the grader refuses to grade unconfined otherwise)."""
    from grader.grade import Options, grade_notebook
    from fixtures import hostile

    sub, sentinel = tmp_path / "mallory", tmp_path / "sentinel"
    sentinel.mkdir()
    hostile.outside(sub, sentinel, escape=False)
    r = grade_notebook(sub / lab03.NOTEBOOK, "mallory", Options(sandbox=False))
    assert r.grader_error is None, r.errors
    assert r.sandbox.startswith("OFF") and "unconfined" in r.sandbox
    assert (sentinel / "pwned.txt").exists()          # nothing blocked it: that is what OFF means
    assert r.score == r.max_score


# --- the assignment is fixed by where a notebook is submitted; secrets; Gradescope JSON ------


def test_assignment_fixed_by_the_command_not_the_notebook(tmp_path):
    """A finished 04 saved under 03's name, graded as 03: a failure that says why (no kernel)."""
    other = REPO / "solutions" / "04_computed_torque.ipynb"
    nb = tmp_path / "alice" / "03_gravity_comp_lab.ipynb"
    nb.parent.mkdir()
    nb.write_bytes(other.read_bytes())
    out, gs = tmp_path / "r.json", tmp_path / "results.json"
    proc = grader(str(nb), "--assignment", "03_gravity_comp_lab", "--json", str(out), "--gradescope", str(gs))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    r = json.loads(out.read_text())["submissions"][0]
    from grader.checks import registry

    assert r["assignment"] == "03_gravity_comp_lab" and r["score"] == 0
    assert [c["id"] for c in r["checks"]] == [c.id for c in registry.get("03_gravity_comp_lab").checks]
    assert all("'04_computed_torque' (its metadata says so)" in c["message"] for c in r["checks"])
    g = json.loads(gs.read_text())
    assert g["score"] == 0 and len(g["tests"]) == len(r["checks"])
    assert {t["status"] for t in g["tests"]} == {"failed"}


def test_unknown_assignment_and_gradescope_usage_errors(tmp_path):
    nb = tmp_path / "bob" / "01_mj_rne.ipynb"
    nb.parent.mkdir()
    nb.write_text("{}")
    assert grader(str(nb), "--assignment", "99_nothing").returncode == 2
    assert grader("gradescope", str(tmp_path / "x.zip"), "--assignment", "99_nothing").returncode == 2
    assert grader("gradescope", str(tmp_path / "x.zip")).returncode == 2      # --assignment is required
    assert not (tmp_path / "x.zip").exists()


def test_secret_file_changes_the_hidden_cases(tmp_path, monkeypatch):
    from grader import gradescope, plan

    for k in ("DAY4_SECRET", "DAY4_SECRET_FILE"):
        monkeypatch.setenv(k, "x")     # recorded, so use_secret's writes are undone after the test
        monkeypatch.delenv(k)
    nb = b'{"cells": [], "metadata": {}}'
    seeds = set()
    for i in range(2):
        f = tmp_path / f"secret{i}"
        f.write_text(f"secret-{i}-0123456789abcdef\n")
        secret = gradescope.use_secret(f)
        assert plan.load_secret().value == secret == f.read_bytes().strip()
        seeds.add(plan.seed_for(secret, "alice", "01_mj_rne", nb))
    assert len(seeds) == 2
    (tmp_path / "short").write_text("abc")
    with pytest.raises(ValueError):
        gradescope.use_secret(tmp_path / "short")


def test_the_grader_starts_no_heartbeat_thread(monkeypatch):
    """Liveness is the kernel manager's; a heartbeat thread whose kernel died while it sent its
    ping waited for that send for ever, and stop_channels() (which joins it) hung the grader
    before a restart (seen on a notebook that killed its own kernel)."""
    from jupyter_client.channels import HBChannel

    from grader.grade import grade_notebook

    started = []
    real = HBChannel.start
    monkeypatch.setattr(HBChannel, "start", lambda self: (started.append(self), real(self)))
    r = grade_notebook(RELEASE, "student")
    assert r.grader_error is None, r.errors
    assert started == []
