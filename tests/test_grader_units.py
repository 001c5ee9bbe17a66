"""Grader pieces that need no kernel: static scan, secret and seeds, notebook reading and its
caps, the validation of probe records and arrays, files read without symlinks, comparisons
at hostile arrays, discovery, reports."""
from __future__ import annotations

import json
import os
from pathlib import Path

import nbformat
import numpy as np
import pytest

from day4 import probe
from grader import cli, grade, plan, read, report
from grader import evidence as ev
from grader.sandbox import policy, scan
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
    hits = scan.scan_reference_use(SCAN_CELLS)
    by_fn = {h["function"] for h in hits}
    assert {"gravity_comp_torque", "helper", "pd_torque"} <= by_fn
    assert "steady_state_error" not in by_fn and "shadow" not in by_fn
    cells = {h["cell"] for h in hits}
    assert {1, 2, 3, 4, 5, 6} == cells and 0 not in cells
    # the self-check line merely names a tainted function: not a use
    assert not any(h["cell"] == 5 and "gravity_comp_torque" in h["what"] for h in hits)


def test_scan_of_the_correct_fixture_is_clean():
    nb = lab03.notebook()
    assert scan.scan_reference_use(grade.code_sources(nb)) == []


# -- seeds ---------------------------------------------------------------------

def test_seed_depends_on_secret_student_assignment_and_the_whole_file():
    raw = nbformat.writes(lab03.notebook()).encode()
    s = plan.seed_for(b"k" * 16, "alice", "03_gravity_comp_lab", raw)
    assert s == plan.seed_for(b"k" * 16, "alice", "03_gravity_comp_lab", raw)
    assert s != plan.seed_for(b"k" * 16, "bob", "03_gravity_comp_lab", raw)
    assert s != plan.seed_for(b"j" * 16, "alice", "03_gravity_comp_lab", raw)
    assert s != plan.seed_for(b"k" * 16, "alice", "04_computed_torque", raw)
    # any byte of the file counts: answers stashed in metadata change the cases too
    assert s != plan.seed_for(b"k" * 16, "alice", "03_gravity_comp_lab", raw.replace(b"{", b"{ ", 1))
    assert 0 <= s < 2 ** 63


def test_secret_file_then_environment_then_a_fresh_nonce(monkeypatch, tmp_path):
    monkeypatch.delenv(plan.SECRET_ENV, raising=False)
    monkeypatch.delenv(plan.SECRET_FILE_ENV, raising=False)
    nonce = plan.load_secret()
    assert "nonce" in nonce.source and len(nonce.value) == 32
    assert nonce.value != b"day4-2026"       # the old public salt is no input any more
    monkeypatch.setenv(plan.SECRET_ENV, "from the environment")
    assert plan.load_secret().value == b"from the environment"
    f = tmp_path / "secret"
    f.write_text("a" * 40 + "\n")
    assert plan.load_secret(f).value == b"a" * 40
    f.write_text("short")
    with pytest.raises(ValueError, match="at least 16"):
        plan.load_secret(f)
    # no salt in the repository's manifest
    from day4 import manifest

    assert "seed_salt" not in manifest.load().get("grading", {})


def test_check_rng_streams_are_independent():
    a = plan.check_rng(1, "gc_torque").random(3)
    b = plan.check_rng(1, "pd_torque").random(3)
    assert not np.allclose(a, b)
    assert np.array_equal(a, plan.check_rng(1, "gc_torque").random(3))


def test_hidden_cases_are_compact_and_their_payloads_come_from_the_grid():
    """Every case goes to the kernel as the source of one cell: it stays small, and hidden
    payload masses reuse a handful of compiled (and cached) models."""
    from day4 import manifest
    from grader.checks.base import HIDDEN_PAYLOADS

    defaults = (0.0, manifest.lab().payload_mass)      # the public, default cases
    seen = set()
    for seed in range(40):
        for name in ("03_gravity_comp_lab", "04_computed_torque"):
            cases = plan.cases_for(registry.get(name), seed)
            assert len(json.dumps(cases)) < 40_000, name
            for case in (c for cs in cases.values() for c in cs):
                mass = case.get("payload_mass", 0.0)
                if mass not in defaults:
                    assert mass in HIDDEN_PAYLOADS, (name, mass)
                    seen.add(mass)
    assert seen == set(HIDDEN_PAYLOADS)


def test_steady_state_cases_are_signals_with_samples_on_the_window_edges():
    from day4.exercises.a03 import ss_inputs

    chk = next(c for c in registry.get("03_gravity_comp_lab").checks if c.id == "steady_error")
    for hidden, rng in ((True, np.random.default_rng(3)), (False, np.random.default_rng(0))):
        for i, case in enumerate(chk.cases(rng, hidden)):
            t, err = ss_inputs(case)
            assert err.shape == (case["n"], 7) and np.all(np.isfinite(err))
            lo, hi = case["window"]
            assert lo in t and hi in t and hi - lo == pytest.approx(1.0)
            assert (lo, hi) == (4.0, 5.0) or i > 0
            # joints differ, and signs mix: the joint and signed-mean slips change the result
            assert len({round(float(np.mean(np.abs(err[:, j]))), 6) for j in range(7)}) == 7
            assert (err < 0).any() and (err > 0).any()
    explicit = {"t": [0.0, 0.1], "err": [[1.0] * 7, [2.0] * 7]}
    t, err = ss_inputs(explicit)
    assert t.tolist() == [0.0, 0.1] and err.shape == (2, 7)


def test_secret_never_reaches_the_kernel(monkeypatch, tmp_path):
    monkeypatch.setenv(plan.SECRET_ENV, "s3cr3t-0f-th3-1nstructor")
    monkeypatch.setenv("DAY4_TEST_TOKEN", "tok")
    layout = policy.Layout(tmp_path)
    env = policy.kernel_env(layout, git_sha=None)
    assert plan.SECRET_ENV not in env and "DAY4_TEST_TOKEN" not in env
    assert "s3cr3t" not in json.dumps(env)
    assert env["DAY4_OUTPUT_DIR"] == str(layout.work) and env["HOME"] == str(layout.state)
    assert "PYTHONPATH" not in env and env["DAY4_GIT_SHA"] == "nogit"


def test_the_kernel_sees_the_runtime_not_the_grader():
    import day4
    import grader

    ro = policy.readonly_binds()
    runtime = os.path.realpath(Path(day4.__file__).parent)
    assert runtime in ro
    repo = os.path.realpath(Path(grader.__file__).parent.parent)
    for hidden in ("grader", "solutions", "tests", "figures", "metrics", "src"):
        p = os.path.join(repo, hidden)
        assert not any(p == r or p.startswith(r.rstrip("/") + "/") for r in ro), p
    assert repo not in ro and os.path.realpath(Path.home()) not in ro


# -- reading notebooks -------------------------------------------------------------

def _parse(text: str | bytes):
    raw = text.encode() if isinstance(text, str) else text
    return read.parse(raw, "n.ipynb")


@pytest.mark.parametrize("text, words", [
    ('{"cells": [', "not valid notebook JSON"),
    ("[1, 2]", "not a notebook (a list"),
    (b"\xff\xfe\x00garbage", "not UTF-8"),
    ('{"nbformat": "four", "cells": []}', '"nbformat" is "four"'),
    ('{"nbformat": 7, "cells": []}', "nbformat 7"),
    ('{"nbformat": 4, "cells": {}}', "no list of cells"),
    ("[" * 100_000 + "]" * 100_000, "deeper than"),
    ('{"nbformat": 4, "cells": [' + "[" * 70 + "]" * 70 + "]}", "deeper than"),
])
def test_read_refuses_malformed_files_with_a_reason(text, words):
    with pytest.raises(read.NotebookError, match=words.replace("(", r"\(").replace("[", r"\[")):
        _parse(text)


def test_read_caps_code_before_parsing_it():
    big = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("x = 1\n" * 100_000)])
    with pytest.raises(read.NotebookError, match="characters"):
        _parse(nbformat.writes(big))


def test_read_refuses_a_symlinked_or_huge_file(tmp_path):
    real = tmp_path / "real.ipynb"
    real.write_text(nbformat.writes(lab03.notebook()))
    link = tmp_path / "03_gravity_comp_lab.ipynb"
    link.symlink_to(real)
    with pytest.raises(read.NotebookError, match="symbolic link"):
        read.read_bytes(link)
    with pytest.raises(read.NotebookError, match="MB"):
        read.read_bytes(real, limit=100)


def test_read_converts_nbformat_3():
    v3 = {"nbformat": 3, "nbformat_minor": 0, "metadata": {"name": ""}, "worksheets": [{"cells": [
        {"cell_type": "code", "input": "x = 1", "language": "python", "outputs": [], "metadata": {}},
        {"cell_type": "markdown", "source": "# hi", "metadata": {}}]}]}
    nb, text = _parse(json.dumps(v3))
    assert [c.cell_type for c in nb.cells] == ["code", "markdown"] and nb.cells[0].source == "x = 1"
    assert json.loads(text)["nbformat"] == 4


def test_read_notebook_normalises_odd_cells():
    data = json.loads(nbformat.writes(lab03.notebook()))
    data["cells"][1]["source"] = ["import numpy as np\n", "x = 1"]
    data["cells"][2]["cell_type"] = "weird"
    del data["cells"][3]["metadata"]
    data["cells"][4]["metadata"] = {"answers": [1, 2, 3], "tags": ["x"]}
    data["metadata"]["stash"] = "hidden answers"
    nb, text = _parse(json.dumps(data))
    assert nb.cells[1].source == "import numpy as np\nx = 1"
    assert nb.cells[2].cell_type == "raw" and nb.cells[3].metadata == {}
    assert nb.cells[4].metadata == {"tags": ["x"]}
    assert "hidden answers" not in text and "answers" not in text   # the kernel gets code, not stashes


def test_assignment_from_metadata_else_stem_and_conflicts():
    nb = lab03.notebook(assignment=None)
    assert read.assignment_named(nb, Path("x/03_gravity_comp_lab.ipynb")) == "03_gravity_comp_lab"
    nb = lab03.notebook()
    assert read.assignment_named(nb, Path("x/alice.ipynb")) == "03_gravity_comp_lab"
    known = set(registry.assignments())
    assert read.assignment_conflict(nb, Path("x/alice.ipynb"), "03_gravity_comp_lab", known) is None
    why = read.assignment_conflict(nb, Path("x/alice.ipynb"), "04_computed_torque", known)
    assert "submitted for '04_computed_torque'" in why
    nb = lab03.notebook(assignment=None)
    why = read.assignment_conflict(nb, Path("x/04_computed_torque.ipynb"), "03_gravity_comp_lab", known)
    assert "named 04_computed_torque.ipynb" in why


def test_unknown_assignment_is_a_graded_failure(tmp_path):
    p = lab03.write(lab03.notebook(assignment="07_nope"), tmp_path / "s", "homework.ipynb")
    r = grade.grade_notebook(p, "s")
    assert r.grader_error is None and not r.passed
    assert r.checks[0].id == "assignment" and "unknown assignment '07_nope'" in r.checks[0].message


# -- probe records and their arrays ------------------------------------------------

def _npz(**arrays) -> str:
    import base64
    import io

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return base64.b64encode(buf.getvalue()).decode()


def test_npz_is_read_without_pickle_and_within_caps():
    import base64
    import io

    assert ev.decode_npz(_npz(a=np.ones(3)))["a"].tolist() == [1, 1, 1]
    with pytest.raises(ev.BadEvidence, match="not an array of numbers"):
        ev.decode_npz(_npz(a=np.array([{"x": 1}], dtype=object)))
    with pytest.raises(ev.BadEvidence, match="not an array of numbers"):
        ev.decode_npz(_npz(a=np.array(["a", "b"])))
    buf = io.BytesIO()
    np.savez_compressed(buf, a=np.zeros(10_000_000))       # 80 MB that deflates to ~80 kB
    with pytest.raises(ev.BadEvidence, match="compressed"):
        ev.decode_npz(base64.b64encode(buf.getvalue()).decode())
    with pytest.raises(ev.BadEvidence, match="over"):
        ev.decode_npz(_npz(a=np.zeros(1000)), max_bytes=1000)
    for junk in ("not base64!", base64.b64encode(b"PK\x03\x04garbage").decode(), 42):
        with pytest.raises(ev.BadEvidence):
            ev.decode_npz(junk)


def test_npz_header_that_lies_about_its_shape_is_refused():
    import base64
    import io
    import zipfile

    arr = io.BytesIO()
    np.lib.format.write_array(arr, np.zeros(4))
    header_forged = arr.getvalue().replace(b"'shape': (4,)", b"'shape': (9999999,)")
    z = io.BytesIO()
    with zipfile.ZipFile(z, "w", zipfile.ZIP_STORED) as zf:
        zf.writestr("a.npy", header_forged)
    with pytest.raises(ev.BadEvidence):
        ev.decode_npz(base64.b64encode(z.getvalue()).decode())


def test_probe_record_validation():
    rec = {"kind": "probe", "check": "x", "missing": None, "npz": _npz(
        case0_out0=np.ones(3), case2_out1=np.ones(2)),
        "errors": {"3": {"type": "NotImplementedError", "message": "x"},
                   "4": {"type": "ValueError", "message": "bad"}, "zz": 1}}
    res = ev.probe_result("x", [1, 1, 2, 1, 1], rec)
    assert res.status == "done" and np.array_equal(res.results[0][0], np.ones(3))
    assert res.results[1] is None and res.results[2] is None     # case2_out0 missing
    assert res.errors[3] == "not implemented yet" and res.errors[4] == "raised ValueError: bad"
    bad = ev.probe_result("x", [1], {"npz": "@@@"})
    assert bad.status == "bad" and "could not be accepted" in bad.message
    gone = ev.probe_result("x", [1], {"missing": probe.missing_message("pd_torque")})
    assert gone.missing == "function pd_torque is not defined — was its cell deleted or renamed?"


def test_probe_in_process():
    """day4.probe.call_check against a namespace: results, errors, a missing function."""
    chk = registry.find("pd_torque")
    cases = chk.cases(np.random.default_rng(0), True)
    ns = {"pd_torque": lambda q, qd, qdes, kp, kd: kp * (qdes - q) - kd * qd}
    res = ev.probe_result("pd_torque", [1] * len(cases), probe.call_check("pd_torque", cases, ns))
    assert all(r is not None for r in res.results) and not res.errors
    ns = {"pd_torque": lambda *a: (_ for _ in ()).throw(SystemExit(3))}
    rec = probe.call_check("pd_torque", cases, ns)
    assert rec["errors"]["0"]["type"] == "SystemExit"
    assert "is not defined" in probe.call_check("pd_torque", cases, {})["missing"]
    src = probe.cell_source({"pd_torque": cases})
    assert src.startswith("__import__('day4.probe')") and "\n" not in src


def test_savefig_records_are_validated():
    from day4.evidence import encode_arrays, series_key

    npz = encode_arrays({series_key(0, 0, "x"): [0, 1], series_key(0, 0, "y"): [1, 2]})
    good = {"path": "/w/figures/f.png", "sha256": "a" * 64, "npz": npz, "axes": [
        {"xscale": "linear", "yscale": "log", "lines": [{"gid": "g", "label": "l"}]}]}
    r = ev.savefig_record(good)
    assert r["axes"][0]["lines"][0]["y"].tolist() == [1.0, 2.0]
    for bad in ({**good, "path": 3}, {**good, "sha256": "short"}, {**good, "axes": "x"},
                {**good, "axes": [{"lines": [1]}]}, {**good, "axes": [{}] * 100},
                {**good, "npz": "not base64 !"}, {**good, "npz": 3}):
        assert ev.savefig_record(bad) is None
    # a 2-D "line", an over-long one and a missing one are dropped; the record stays
    junk = encode_arrays({series_key(0, 0, "x"): np.zeros((2, 2)),
                          series_key(0, 0, "y"): np.zeros(ev.MAX_POINTS + 1)})
    line = ev.savefig_record({**good, "npz": junk})["axes"][0]["lines"][0]
    assert line["x"] is None and line["y"] is None
    assert ev.savefig_record({**good, "npz": ""})["axes"][0]["lines"][0]["x"] is None


def test_work_files_are_read_without_following_symlinks(tmp_path):
    work = tmp_path / "work"
    (work / "figures").mkdir(parents=True)
    secret = tmp_path / "id_rsa"
    secret.write_text("PRIVATE KEY")
    (work / "figures" / "ok.png").write_bytes(b"png")
    (work / "figures" / "link.png").symlink_to(secret)
    (work / "metrics").symlink_to(tmp_path)
    os.mkfifo(work / "figures" / "fifo.png")
    assert ev.read_work_file(work, "figures/ok.png", 100).data == b"png"
    assert "symlink" in ev.read_work_file(work, "figures/link.png", 100)
    assert "symlink" in ev.read_work_file(work, "metrics/id_rsa", 100)
    assert "not a regular file" in ev.read_work_file(work, "figures/fifo.png", 100)
    assert "limit" in ev.read_work_file(work, "figures/ok.png", 2)
    assert ev.read_work_file(work, "figures/none.png", 100) == "missing"
    assert "plain relative" in ev.read_work_file(work, "../id_rsa", 100)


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
    exp = plan.expect(chk, case)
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
    assert rows[0] == ("student,03_gravity_comp_lab:total,03_gravity_comp_lab:gc_torque,"
                       "03_gravity_comp_lab:figure,total,max,flags")
    assert rows[1].startswith("'=HYPERLINK(1),1,1,0,1,3,")
    assert "integrity" in rows[1]


def test_json_shape():
    d = report.to_json([_report("alice", "ok")])
    s = d["submissions"][0]
    for k in ("notebook", "student", "assignment", "score", "max_score", "checks", "errors",
              "environment", "duration_s", "seed"):
        assert k in s
    assert set(s["checks"][0]) == {"id", "title", "passed", "points", "max_points", "message",
                                   "mistake", "mistake_label", "note"}
    assert "figures" not in s
    json.dumps(d)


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


def _json_depth_by_character(text: str, limit: int) -> int:
    """The plain definition json_depth must agree with: walk every character."""
    depth = best = 0
    in_str = esc = False
    for ch in text:
        if in_str:
            if esc:
                esc = False
            elif ch == "\\":
                esc = True
            elif ch == '"':
                in_str = False
        elif ch == '"':
            in_str = True
        elif ch in "[{":
            depth += 1
            best = max(best, depth)
            if best > limit:
                return best
        elif ch in "]}":
            depth -= 1
    return best


def test_json_depth_agrees_with_the_character_walk():
    """Strings (escaped quotes, a trailing backslash, one left open) hide their brackets."""
    import random

    from grader import read

    rng = random.Random(4)
    texts = [''.join(rng.choice('[]{}"\\a\n') for _ in range(rng.randint(0, 16))) for _ in range(20_000)]
    texts += ['["a[[", {"b": "c\\"[[["}]', '"open [[[', '[[["x\\', ']]][[', "[" * 100 + "]" * 100,
              (Path(__file__).resolve().parents[1] / "solutions" / "03_gravity_comp_lab.ipynb").read_text(encoding="utf-8")]
    for text in texts:
        for limit in (3, read.MAX_DEPTH):
            assert read.json_depth(text, limit) == _json_depth_by_character(text, limit), (text[:60], limit)
