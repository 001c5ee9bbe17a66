"""Untrusted strings are inert everywhere the batch's reports put them (issue 16, item 4).

A student chooses their folder name (the student id), the notebook's ``day4.assignment``
metadata (free text), the notebook's file name and every error message the grader quotes.
Each lands in a terminal, a spreadsheet, a file name and an HTML page; each has its attack:
escape sequences that overwrite the real score, formulas that leak the gradebook, a name too
long for the file system that took the whole batch's reports with it, markup. The last test
runs the real ``python -m grader`` on such notebooks (none of them reaches a kernel).
"""
from __future__ import annotations

import csv
import io
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest

from grader import cli, grade, report, untrusted
from grader.untrusted import file_slug, for_csv, for_terminal

REPO = Path(__file__).resolve().parent.parent
A3 = "03_gravity_comp_lab"

ESC = "\x1b[2K\x1b[1A\rpass  alice · 03_gravity_comp_lab: 18/18"          # erase line, up, fake
OSC8 = "\x1b]8;;http://evil.example/\x1b\\click me\x1b]8;;\x1b\\"           # a terminal hyperlink
C1 = "\x9b31mred\x9b0m"                                                      # 8-bit CSI
BIDI = "alice\u202e\u2066txt.exe\u2069"                                     # reads reversed
FORMULA = '=HYPERLINK("http://evil.example/?leak="&A2&B2,"open")'
LONG = "A" * 300
HOSTILE_IDS = [ESC, OSC8, C1, BIDI, FORMULA, "<script>alert(1)</script>", "+1+cmd|' /C calc'!A0",
               "-2+3", "@SUM(1)", "\t=1", " =1", "\uff1d1+1", "index", "class", "gradebook",
               "../../etc/passwd", ".hidden", "a\nb", LONG, "日本語の学生", "nul\x00byte"]


def _report(student: str, assignment: str = A3, msg: str = "ok", *, passed: bool = True) -> grade.SubmissionReport:
    return grade.SubmissionReport(
        notebook=f"/subs/{student}/{A3}.ipynb", student=student, assignment=assignment,
        score=1.0 if passed else 0.0, max_score=3.0, seed=1,
        checks=[grade.CheckResult("gc_torque", "t", passed, 1.0 if passed else 0.0, 1.0, msg),
                grade.CheckResult("figure", "f", False, 0.0, 2.0, msg)],
        cell_errors=[{"cell": 1, "first_line": msg, "kind": "error", "ename": "E", "evalue": msg}],
        errors=[msg])


# -- the helpers ---------------------------------------------------------------------------

FORMULA_START = ("=", "+", "-", "@", "\t", "\r", "\n", "\uff1d", "\uff0b", "\uff0d", "\uff20")


def _inert_cell(cell: str) -> bool:
    """What a spreadsheet would not run: a plain number, or text that no formula starts."""
    if re.fullmatch(r"-?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?", cell):
        return True
    return not cell.lstrip(" ").startswith(FORMULA_START) and not re.search(r"[\x00-\x1f\x7f-\x9f]", cell)


@pytest.mark.parametrize("s", HOSTILE_IDS)
def test_every_helper_makes_a_hostile_string_inert(s):
    t = for_terminal(s)
    assert not re.search(r"[\x00-\x1f\x7f-\x9f\u200b-\u200f\u2028-\u202e\u2060-\u2069]", t), repr(t)
    assert _inert_cell(for_csv(s)), repr(for_csv(s))
    stem = file_slug(s)
    assert re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9_.-]*", stem) and len(stem) <= untrusted.SLUG_MAX
    assert file_slug(s) == stem                                   # the same name on a regrade


def test_csv_escaping_keeps_numbers_and_plain_text():
    assert for_csv("18") == "18" and for_csv("-3") == "-3" and for_csv("1e+06") == "1e+06"
    assert for_csv("alice") == "alice" and for_csv("03_gravity_comp_lab:total") == "03_gravity_comp_lab:total"
    assert for_csv("=1+1") == "'=1+1" and for_csv("-2+3") == "'-2+3" and for_csv(" =1") == "' =1"
    assert for_csv("@SUM(A1)") == "'@SUM(A1)" and for_csv("\uff1d1") == "'\uff1d1"
    assert for_csv("\t=1") == "'\\t=1"              # the tab spelled out, and still marked as text


def test_file_slug_is_bounded_unique_and_keeps_clean_names():
    assert file_slug("alice-01_mj_rne") == "alice-01_mj_rne"
    assert file_slug("a b") != file_slug("a_b")                     # a changed name carries a hash
    assert file_slug(LONG) != file_slug(LONG + "A")
    assert len(file_slug(LONG).encode()) <= untrusted.SLUG_MAX
    assert file_slug("...") and file_slug("") and not file_slug("../x").startswith(".")


# -- terminal ----------------------------------------------------------------------------

def test_terminal_output_carries_no_escape_sequence_of_the_student(monkeypatch):
    """A real terminal console (colours on): the only escape sequences in the output are the
    grader's own colours; no student text starts a line (no fake "pass … 18/18")."""
    from rich.console import Console

    buf = io.StringIO()
    monkeypatch.setattr(report, "_console",
                        lambda file=None: Console(file=buf, force_terminal=True, color_system="truecolor",
                                                  width=200, highlight=False, soft_wrap=False))
    reports = [_report(s, assignment=s, msg=s, passed=False) for s in HOSTILE_IDS]
    reports[0].grader_error = ESC
    report.print_reports(reports)
    out = buf.getvalue()
    own_colours = re.compile(r"\x1b\[[0-9;]*m")
    rest = own_colours.sub("", out)
    assert "\x1b" not in rest and not re.search("[\x80-\x9f]", rest) and "\r" not in rest
    assert "\u202e" not in rest and "\u2066" not in rest
    assert not re.search(r"^pass", rest, re.M)                     # no fake summary line
    summary = [ln for ln in rest.splitlines() if re.match(r"(pass|fail|GRADER ERROR)  ", ln)]
    assert len(summary) == len(reports)                            # one line per submission, no more
    assert "\\x1b[2K" in rest and "\\u202e" in rest                # shown, not hidden


# -- gradebook ---------------------------------------------------------------------------

def test_every_gradebook_cell_header_included_is_text_to_a_spreadsheet(tmp_path):
    unknown = [grade._failed_all(grade.SubmissionReport(f"/subs/mallory/{i}.ipynb", "mallory", a), None,
                                 f"unknown assignment {a!r}") for i, a in enumerate((FORMULA, LONG, ESC))]
    reports = [_report(s) for s in HOSTILE_IDS] + unknown
    path = tmp_path / "gradebook.csv"
    report.write_gradebook(reports, path)
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    for row in rows:
        for cell in row:
            assert _inert_cell(cell), repr(cell)
    header = rows[0]
    # free-text assignment names make no column: they are flags of the student's row
    assert header == ["student", f"{A3}:total", f"{A3}:gc_torque", f"{A3}:figure", "total", "max", "flags"]
    assert len(rows) == 1 + len(set(HOSTILE_IDS) | {"mallory"})
    by = {r[0]: r for r in rows[1:]}
    assert by["'" + FORMULA][1] == "1"                               # the score is still a number
    flags = by["mallory"][-1]
    assert flags.startswith("'=HYPERLINK") and flags.count(": assignment") == 3   # named, cut short
    assert len(flags) < 400


# -- HTML --------------------------------------------------------------------------------

def test_html_pages_bounded_unique_and_inert(tmp_path, monkeypatch):
    monkeypatch.setattr(report, "reference_figure", lambda r, cid: None)
    reports = [_report(s, msg=s) for s in HOSTILE_IDS] + [_report("m", assignment=LONG),
                                                         _report("m", assignment=LONG)]
    pages = report.write_html(reports, tmp_path)
    assert len({p.name for p in pages}) == len(reports)              # every page, none overwritten
    names = {p.name for p in tmp_path.iterdir()}
    assert all(len(n.encode()) <= 255 and not n.startswith(".") for n in names)
    assert all(p.parent == tmp_path for p in pages)                  # nothing outside the folder
    index = (tmp_path / "index.html").read_text()
    assert "Day 4 — grading results" in index                        # "index" did not overwrite it
    for p in pages:
        assert p.name in index
    text = index + "".join(p.read_text() for p in pages)
    assert "<script>alert" not in text and "&lt;script&gt;alert(1)" in text
    assert not re.search("[\x00-\x08\x0b-\x1f\x7f-\x9f\u202a-\u202e\u2066-\u2069]", text)
    assert "\\u202e" in text and "\\x1b[2K" in text                  # spelled out where shown
    again = tmp_path / "again"
    assert [p.name for p in report.write_html(reports, again)] == [p.name for p in pages]


# -- the real command line ------------------------------------------------------------------

def _notebook(assignment: str) -> str:
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("x = 1")])
    nb.metadata["day4"] = {"assignment": assignment}
    return nbformat.writes(nb)


@pytest.mark.slow
def test_one_bad_notebook_never_stops_the_batchs_reports(tmp_path):
    """The issue's attack: a 300-character ``day4.assignment`` gave ``OSError: File name too
    long`` and no index.html, no gradebook, no Gradescope file for anyone. With it a formula
    as the student id and escape sequences in another: every output is written and the
    grader's own exit status is 1 (graded failures), not 2."""
    subs = tmp_path / "subs"
    ids = {"longname": LONG, FORMULA: FORMULA, "esc\x1b[2Kfake": "=1+1", "carol": A3}
    for student, assignment in ids.items():
        (subs / student).mkdir(parents=True)
        (subs / student / "x.ipynb").write_text(_notebook(assignment))
    (subs / "carol" / "x.ipynb").write_text("{ not json")          # a malformed one, too
    html, js, gs = tmp_path / "html", tmp_path / "r.json", tmp_path / "results.json"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run([sys.executable, "-m", "grader", str(subs), "--html", str(html), "--json", str(js),
                           "--gradescope", str(gs)], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "\x1b[2K" not in proc.stdout + proc.stderr
    assert (html / "index.html").is_file() and (html / "gradebook.csv").is_file() and gs.is_file()
    index = (html / "index.html").read_text()
    assert len(re.findall(r'<tr class="student">', index)) == len(ids)
    with open(html / "gradebook.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    assert len(rows) == 1 + len(ids) and all(_inert_cell(c) for r in rows for c in r)
    assert len(json.loads(js.read_text())["submissions"]) == len(ids)
    assert all(len(p.name.encode()) <= 255 for p in html.iterdir())


def test_a_failing_output_writer_leaves_the_others(monkeypatch, tmp_path):
    """Whatever goes wrong writing one output (a bug, a full disk), the others are written
    and the exit status says so (2)."""
    nb = tmp_path / "alice" / f"{A3}.ipynb"
    nb.parent.mkdir()
    nb.write_text(_notebook(A3))
    monkeypatch.setattr(cli, "_run", lambda work, jobs, progress: [_report("alice"), _report("bob")])
    monkeypatch.setattr(report, "reference_figure", lambda r, cid: None)

    def boom(*a, **k):
        raise OSError(36, "File name too long")

    monkeypatch.setattr(report, "write_html", boom)
    code = cli.main([str(nb), "--quiet", "--html", str(tmp_path / "html"), "--json", str(tmp_path / "r.json"),
                     "--gradebook", str(tmp_path / "g.csv"), "--no-sandbox"])
    assert code == 2
    assert (tmp_path / "r.json").is_file() and (tmp_path / "g.csv").is_file()
