"""Grader pieces that need no kernel: static scan, seeds, notebook reading, probe files,
comparisons at hostile arrays, discovery, reports."""
from __future__ import annotations

import json
import os
from pathlib import Path

import nbformat
import numpy as np
import pytest

from day4 import probe
from grader import cli, execute, grade, report, sandbox
from grader.checks import registry
from grader.checks.base import FunctionCheck
from fixtures import lab03

# -- static scan for grader.reference --------------------------------------------

SCAN_CELLS = [
    (0, "from grader import model, manifest, outputs\nimport day4.selfcheck\nimport day4.model"),
    (1, "from grader import reference as R"),
    (2, 'def gravity_comp_torque(m, d):\n    """Unlike grader.reference, ..."""\n    return R.bias(m, d)'),
    (3, 'import importlib.util, os, grader\n'
        '_spec = importlib.util.spec_from_file_location("grader.reference",\n'
        '    os.path.join(os.path.dirname(grader.__file__), "reference.py"))\n'
        'Q = importlib.util.module_from_spec(_spec)'),
    (4, "def helper():\n    return Q.gravity\n"
        "def pd_torque(q, qd, q_des, kp, kd):\n    return helper()\n"
        "def steady_state_error(t, err):\n    # grader.reference is not allowed here\n"
        "    print('do not use grader.reference')\n    return 0.0\n"
        "def shadow(R):\n    return R + 1"),
    (5, "x = grader.reference.bias\n%time y = 1\ncheck('gc_torque', gravity_comp_torque)"),
    (6, "def broken(:\n    grader.reference"),
]


def test_scan_finds_every_use_and_nothing_else():
    hits = sandbox.scan_reference_use(SCAN_CELLS)
    by_fn = {h["function"] for h in hits}
    assert {"gravity_comp_torque", "helper", "pd_torque"} <= by_fn
    assert "steady_state_error" not in by_fn and "shadow" not in by_fn
    cells = {h["cell"] for h in hits}
    assert {1, 2, 3, 4, 5, 6} == cells and 0 not in cells
    # the self-check line merely names a tainted function: not a use
    assert not any(h["cell"] == 5 and "gravity_comp_torque" in h["what"] for h in hits)


def test_scan_of_the_correct_fixture_is_clean():
    nb = lab03.notebook()
    assert sandbox.scan_reference_use(grade.code_sources(nb)) == []


# -- seeds ---------------------------------------------------------------------

def test_seed_depends_on_student_assignment_code_and_salt(monkeypatch):
    nb = lab03.notebook()
    s = grade.seed_for("alice", "03_gravity_comp_lab", nb)
    assert s == grade.seed_for("alice", "03_gravity_comp_lab", nb)
    assert s != grade.seed_for("bob", "03_gravity_comp_lab", nb)
    assert s != grade.seed_for("alice", "03_gravity_comp_lab", lab03.notebook(edits={"pd": ("kp *", "kp*")}))
    nb2 = lab03.notebook()
    nb2.cells[1].outputs = [nbformat.v4.new_output("stream", text="output does not matter")]
    assert s == grade.seed_for("alice", "03_gravity_comp_lab", nb2)
    monkeypatch.setenv(grade.SALT_ENV, "a private salt")
    assert s != grade.seed_for("alice", "03_gravity_comp_lab", nb)
    assert 0 <= s < 2 ** 63


def test_check_rng_streams_are_independent():
    a = grade.check_rng(1, "gc_torque").random(3)
    b = grade.check_rng(1, "pd_torque").random(3)
    assert not np.allclose(a, b)
    assert np.array_equal(a, grade.check_rng(1, "gc_torque").random(3))


def test_salt_never_reaches_the_kernel(monkeypatch, tmp_path):
    monkeypatch.setenv(grade.SALT_ENV, "secret")
    env = execute.kernel_env(tmp_path, tmp_path / "work", None)
    assert grade.SALT_ENV not in env and env["DAY4_GRADING"] == "1"
    assert env["DAY4_OUTPUT_DIR"] == str(tmp_path / "work") and "DAY4_GIT_DIR" not in env
    assert str(execute.REPO_ROOT) in env["PYTHONPATH"].split(os.pathsep)


# -- reading notebooks -------------------------------------------------------------

def test_read_notebook_errors_say_what_to_do(tmp_path):
    p = tmp_path / "n.ipynb"
    p.write_text('{"cells": [')
    with pytest.raises(grade.NotebookError, match="not valid notebook JSON"):
        grade.read_notebook(p)
    p.write_text('[1, 2]')
    with pytest.raises(grade.NotebookError, match="not a notebook"):
        grade.read_notebook(p)
    p.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(grade.NotebookError, match="not UTF-8"):
        grade.read_notebook(p)


def test_read_notebook_normalises_odd_cells(tmp_path):
    data = json.loads(nbformat.writes(lab03.notebook()))
    data["cells"][1]["source"] = ["import numpy as np\n", "x = 1"]
    data["cells"][2]["cell_type"] = "weird"
    del data["cells"][3]["metadata"]
    p = tmp_path / "n.ipynb"
    p.write_text(json.dumps(data))
    nb, _ = grade.read_notebook(p)
    assert nb.cells[1].source == "import numpy as np\nx = 1"
    assert nb.cells[2].cell_type == "raw" and nb.cells[3].metadata == {}


def test_assignment_from_metadata_else_stem(tmp_path):
    nb = lab03.notebook(assignment=None)
    assert grade.assignment_name(nb, Path("x/03_gravity_comp_lab.ipynb")) == "03_gravity_comp_lab"
    nb = lab03.notebook()
    assert grade.assignment_name(nb, Path("x/alice.ipynb")) == "03_gravity_comp_lab"


def test_unknown_assignment_is_a_graded_failure(tmp_path):
    p = lab03.write(lab03.notebook(assignment="07_nope"), tmp_path / "s", "homework.ipynb")
    r = grade.grade_notebook(p, "s")
    assert r.grader_error is None and not r.passed
    assert r.checks[0].id == "assignment" and "unknown assignment '07_nope'" in r.checks[0].message


# -- probe files ---------------------------------------------------------------

def _req(tmp_path: Path, arrays: dict, info: dict | None, status: str = "done") -> execute.ProbeRequest:
    base = tmp_path / "out-x"
    if arrays is not None:
        np.savez(str(base) + ".npz", **arrays)
    if info is not None:
        Path(str(base) + ".json").write_text(json.dumps(info))
    return execute.ProbeRequest("x", tmp_path / "cases.json", base, status=status)


def test_probe_results_are_loaded_without_pickle(tmp_path):
    base = tmp_path / "out-x"
    np.save(tmp_path / "dummy.npy", np.zeros(1))
    # an object array needs pickle: it must be refused, not executed
    with open(str(base) + ".npz", "wb") as f:
        np.savez(f, case0_out0=np.array([{"a": 1}], dtype=object))
    Path(str(base) + ".json").write_text(json.dumps({"errors": {}, "missing": None}))
    req = execute.ProbeRequest("x", tmp_path / "c.json", base, status="done")
    res, errs, missing, problem = grade._load_probe(req, [1])
    assert res == [None] and missing is None
    assert problem is not None or errs


def test_probe_results_validation(tmp_path):
    req = _req(tmp_path, {"case0_out0": np.ones(3), "case1_out0": np.array(["a", "b"]),
                          "case2_out1": np.ones(2)},
               {"errors": {"3": {"type": "NotImplementedError", "message": "x"},
                           "4": {"type": "ValueError", "message": "bad"}, "zz": 1}, "missing": None})
    res, errs, missing, problem = grade._load_probe(req, [1, 1, 2, 1, 1])
    assert np.array_equal(res[0][0], np.ones(3))
    assert res[1] is None and "not an array of numbers" in errs[1]
    assert res[2] is None                           # case2_out0 missing
    assert errs[3] == "not implemented yet" and errs[4] == "raised ValueError: bad"
    assert problem is None and missing is None


def test_probe_missing_function_and_no_report(tmp_path):
    req = _req(tmp_path, {}, {"missing": probe.missing_message("pd_torque"), "errors": {}})
    assert grade._load_probe(req, [1])[2] == "function pd_torque is not defined — was its cell deleted or renamed?"
    (tmp_path / "b").mkdir()
    req = _req(tmp_path / "b", None, None)
    assert "no readable report" in grade._load_probe(req, [1])[3]
    req = execute.ProbeRequest("x", tmp_path, tmp_path / "none", status="timeout", message="slow")
    assert grade._load_probe(req, [1])[3] == "slow"


def test_probe_run_in_process(tmp_path):
    """day4.probe.run against a namespace: results, errors, a missing function."""
    chk = registry.find("pd_torque")
    cases = chk.cases(np.random.default_rng(0), True)
    (tmp_path / "c.json").write_text(json.dumps(cases))
    ns = {"pd_torque": lambda q, qd, qdes, kp, kd: kp * (qdes - q) - kd * qd}
    probe.run("pd_torque", str(tmp_path / "c.json"), str(tmp_path / "o"), ns)
    res, errs, missing, problem = grade._load_probe(
        execute.ProbeRequest("pd_torque", tmp_path / "c.json", tmp_path / "o", status="done"),
        [1] * len(cases))
    assert all(r is not None for r in res) and not errs
    ns = {"pd_torque": lambda *a: (_ for _ in ()).throw(SystemExit(3))}
    probe.run("pd_torque", str(tmp_path / "c.json"), str(tmp_path / "p"), ns)
    info = json.loads((tmp_path / "p.json").read_text())
    assert info["errors"]["0"]["type"] == "SystemExit"
    probe.run("pd_torque", str(tmp_path / "c.json"), str(tmp_path / "q"), {})
    assert "is not defined" in json.loads((tmp_path / "q.json").read_text())["missing"]


# -- compare never crashes on hostile arrays -----------------------------------------

def _hostile_results(expected: tuple) -> list[tuple]:
    out = []
    for bad in (lambda a: np.zeros(0), lambda a: np.float64(1.0), lambda a: np.full(a.shape, np.nan),
                lambda a: np.full(a.shape, np.inf), lambda a: np.zeros(a.shape + (2,)),
                lambda a: np.full(a.shape, 1e300)):
        out.append(tuple(bad(np.asarray(e)) for e in expected))
    out.append(tuple(np.zeros_like(np.asarray(e, float)) for e in expected))
    return out


@pytest.mark.parametrize("check_id", [c.id for a in registry.assignments().values()
                                      for c in a.checks if isinstance(c, FunctionCheck)])
def test_compare_at_hostile_arrays_is_a_verdict(check_id):
    chk = registry.find(check_id)
    case = chk.cases(np.random.default_rng(0), True)[0]
    exp = grade._expect(chk, case)
    for got in _hostile_results(exp):
        v = chk.compare(case, exp, got)
        assert isinstance(v.passed, bool) and isinstance(v.message, str)
    assert chk.compare(case, exp, exp).passed


# -- discovery -------------------------------------------------------------------

def test_discovery_rules(tmp_path):
    nb = nbformat.writes(lab03.notebook())
    (tmp_path / "batch" / "alice").mkdir(parents=True)
    (tmp_path / "batch" / "alice" / "03_gravity_comp_lab.ipynb").write_text(nb)
    (tmp_path / "batch" / "alice" / ".ipynb_checkpoints").mkdir()
    (tmp_path / "batch" / "alice" / ".ipynb_checkpoints" / "03_gravity_comp_lab-checkpoint.ipynb").write_text(nb)
    (tmp_path / "batch" / "bob" / "work").mkdir(parents=True)
    (tmp_path / "batch" / "bob" / "work" / "lab.ipynb").write_text(nb)
    (tmp_path / "batch" / "carol").mkdir()
    subs, empty = cli.discover([str(tmp_path / "batch")])
    assert [(s.student, s.notebook.name) for s in subs] == [("alice", "03_gravity_comp_lab.ipynb"),
                                                            ("bob", "lab.ipynb")]
    assert [e.student for e in empty] == ["carol"]
    (tmp_path / "flat").mkdir()
    (tmp_path / "flat" / "dave.ipynb").write_text(nb)
    (tmp_path / "flat" / "03_gravity_comp_lab.ipynb").write_text(nb)
    subs, _ = cli.discover([str(tmp_path / "flat")])
    assert sorted(s.student for s in subs) == ["dave", "flat"]
    subs, _ = cli.discover([str(tmp_path / "flat" / "dave.ipynb")])
    assert subs[0].student == "dave"
    with pytest.raises(cli.UsageError):
        cli.discover([str(tmp_path / "nope")])
    with pytest.raises(cli.UsageError):
        cli.discover([str(tmp_path / "batch" / "carol")])


def test_usage_errors_exit_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main([str(tmp_path / "missing.ipynb")])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        cli.main([str(tmp_path), "-j", "0"])
    assert e.value.code == 2


def test_exit_codes(monkeypatch, tmp_path):
    """0 all pass, 1 any check fails, 2 a grader bug — whatever the other submissions did."""
    nb = lab03.write(lab03.notebook(), tmp_path / "a")
    ok = grade.SubmissionReport(str(nb), "a", "x", checks=[grade.CheckResult("c", "c", True, 1, 1, "")])
    bad = grade.SubmissionReport(str(nb), "a", "x", checks=[grade.CheckResult("c", "c", False, 0, 1, "")])
    bug = grade.SubmissionReport(str(nb), "a", "x", grader_error="KeyError: boom")
    for reports, code in (([ok], 0), ([ok, bad], 1), ([bad, bug], 2)):
        monkeypatch.setattr(cli, "_run", lambda work, jobs, progress, _r=reports: list(_r))
        assert cli.main([str(nb), "--quiet"]) == code


def test_gradebook_counts_one_notebook_per_assignment(tmp_path):
    a, b = _report("al", "m"), _report("al", "m")
    b.score = 3.0
    header, rows = report.gradebook_rows([a, b])
    assert rows[0][header.index("total")] == "3" and "several notebooks" in rows[0][-1]


# -- reports -------------------------------------------------------------------

def _report(student: str, msg: str) -> grade.SubmissionReport:
    return grade.SubmissionReport(
        notebook=f"/x/{student}/03_gravity_comp_lab.ipynb", student=student,
        assignment="03_gravity_comp_lab", score=1.0, max_score=3.0, seed=1,
        checks=[grade.CheckResult("gc_torque", "t", True, 1.0, 1.0, msg),
                grade.CheckResult("figure", "f", False, 0.0, 2.0, msg),
                grade.CheckResult("integrity", "i", False, 0.0, 0.0, "wrote outside")],
        cell_errors=[{"cell": 1, "first_line": "<b>x</b>", "kind": "error", "ename": "E", "evalue": msg}])


def test_html_escapes_student_text(tmp_path, monkeypatch):
    monkeypatch.setattr(report, "reference_figure", lambda r, cid: None)
    evil = "<script>alert(1)</script>"
    pages = report.write_html([_report(evil, evil)], tmp_path)
    text = pages[0].read_text() + (tmp_path / "index.html").read_text()
    assert "<script>" not in text and "&lt;script&gt;" in text
    assert "<b>x</b>" not in text


def test_gradebook_columns_and_formula_injection(tmp_path):
    report.write_gradebook([_report("=HYPERLINK(1)", "m"), _report("bob", "m")], tmp_path / "g.csv")
    rows = (tmp_path / "g.csv").read_text().splitlines()
    assert rows[0] == "student,03_gravity_comp_lab:gc_torque,03_gravity_comp_lab:figure,total,max,flags"
    assert rows[1].startswith("'=HYPERLINK(1),1,0,1,3,")
    assert "integrity" in rows[1]


def test_json_shape():
    d = report.to_json([_report("alice", "ok")])
    s = d["submissions"][0]
    for k in ("notebook", "student", "assignment", "score", "max_score", "checks", "errors",
              "environment", "duration_s", "seed"):
        assert k in s
    assert set(s["checks"][0]) == {"id", "title", "passed", "points", "max_points", "message"}
    assert "figures" not in s
    json.dumps(d)


# -- sandbox helpers ---------------------------------------------------------------

def test_snapshot_diff(tmp_path):
    (tmp_path / "a").write_text("1")
    before = sandbox.snapshot(tmp_path)
    (tmp_path / "b").write_text("2")
    (tmp_path / "a").write_text("11")
    assert sandbox.changed_files(before, sandbox.snapshot(tmp_path)) == ["+ b", "~ a"]


def test_kernel_argv_wraps_the_kernelspec():
    cmd = sandbox.kernel_argv(["/py", "-m", "ipykernel_launcher", "-f", "c.json"], capture="/c",
                              writable=["/w"], memory_mb=10, cpu_s=5, readonly_fs=True)
    assert cmd[:3] == ["/py", "-m", "grader.sandbox"]
    assert cmd[cmd.index("--"):] == ["--", "-m", "ipykernel_launcher", "-f", "c.json"]


def test_environment_reports_drift(tmp_path, monkeypatch, capsys):
    """A mujoco version other than the pinned one is printed and lands in every report."""
    from day4 import manifest
    from grader import grade

    text = manifest.manifest_path().read_text().replace('mujoco = "4.0.1"', 'mujoco = "0.0.1"', 1)
    (tmp_path / "environment.toml").write_text(text)
    monkeypatch.setenv(manifest.MANIFEST_ENV, str(tmp_path / "environment.toml"))
    manifest.load.cache_clear()
    grade.environment.cache_clear()
    try:
        with pytest.warns(manifest.DriftWarning):
            env = grade.environment()
        assert "pins 0.0.1" in env["drift"]
        assert "DRIFT" in capsys.readouterr().out
    finally:
        monkeypatch.delenv(manifest.MANIFEST_ENV)
        manifest.load.cache_clear()
        grade.environment.cache_clear()
    assert "drift" not in grade.environment()
